"""A scripted reference driver for KartTrack-v0: curvature feed-forward, Stanley steering and a
friction-aware speed plan.

It proves the env is drivable and that it discriminates friction-aware from friction-blind
control, and it collects data for the learned model.

- **Steering** (road-wheel angle, then times the steering ratio): the kinematic feed-forward
  ``atan(L kappa) + K_us v^2 kappa`` on the centre-line curvature ``preview`` s ahead (to cover
  the servo's lag), plus a Stanley term ``-k_heading e_psi - atan(k_lateral e_y / (v + v_soft))``
  on the heading error and lateral offset, and a yaw-rate damping term.
- **Speed plan**: a corner-speed limit ``v_lim(s) = grip_margin sqrt(mu(s) g / |kappa(s)|)``
  capped at ``v_max``, then a backward pass round the loop so that the car can brake down to it,
  ``v(s)^2 <= v(s + ds)^2 + 2 a_plan(s) ds`` with ``a_plan = brake_fraction mu(s) g``. The
  command is the plan ``speed_preview`` s ahead (the PI loop lags).
- **Friction-blind** (``friction_aware=False``): the same driver planning with one friction
  (``blind_mu``, default 1.0) everywhere.
- **A change of friction** (the scenario's ``friction_change``): the friction-aware driver plans
  once per profile and drives on the plan of the friction in force, ``info["friction_profile"]``
  (the env's truth: it is the friction-aware baseline, an oracle of the road).

It works from the default ``paper`` observation ``[v_x, v_y, r, X, Y, psi]`` and the track's
exact projection (the env's numba copy), keeping its own s hint; ``act(obs, info)`` drops the hint
when ``info["off_track"]`` says the env put the car back at the start.

Run ``python -m smppi_gym.agents.reference_driver --out docs/figures/reference_driver.png`` for
the validation-scenario table and trajectory figure of docs/kart_env.md.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from smppi_gym.agents.base import EnvInterface, check_observation
from smppi_gym.envs.kart.env import TrackGeometry
from smppi_gym.envs.kart.friction import FrictionProfile, friction_profile
from smppi_gym.envs.kart.scenario import FrictionChange
from smppi_gym.envs.kart.skidpad import Course
from smppi_gym.envs.kart.vehicle import VehicleParams

FloatArray = NDArray[np.float64]


class ReferenceDriver:
    """Stanley + feed-forward steering and a braking-distance speed plan (see module docstring).

    Args:
        track: the course the env drives on (``env.unwrapped.course``).
        friction: the road friction the env uses (default validation); with
            ``friction_aware=False`` it is ignored in favour of ``blind_mu`` everywhere.
        friction_aware: plan with the true friction zones (True) or with ``blind_mu`` (False).
        v_max: speed cap (m/s), default 40 km/h.
        params: vehicle parameters (wheelbase, steering ratio and lock, understeer gradient).
        grip_margin: fraction of the grip-limited corner speed the plan uses.
        brake_fraction: plan deceleration as a fraction of mu g.
        blind_mu: the friction the blind driver assumes.
        k_heading, k_lateral, v_soft, k_yaw: Stanley gains (1, 1/s... see module docstring).
        preview: s (time) ahead for the curvature feed-forward.
        speed_preview: s ahead for the speed command.
        resolution: m, the speed plan's table step.
        friction_change: the scenario's change of friction (``None``: none); the driver follows
            ``info["friction_profile"]`` between the plans of ``friction`` and of the change.
    """

    def __init__(
        self,
        track: Course,
        friction: FrictionProfile | None = None,
        friction_aware: bool = True,
        v_max: float = 40.0 / 3.6,
        *,
        params: VehicleParams | None = None,
        grip_margin: float = 0.9,
        brake_fraction: float = 0.5,
        blind_mu: float = 1.0,
        k_heading: float = 1.0,
        k_lateral: float = 1.5,
        v_soft: float = 1.0,
        k_yaw: float = 0.05,
        preview: float = 0.3,
        speed_preview: float = 0.6,
        resolution: float = 0.5,
        friction_change: FrictionChange | None = None,
    ) -> None:
        if not (math.isfinite(v_max) and v_max > 0.0):
            raise ValueError(f"v_max must be finite and > 0, got {v_max}")
        self.track = track
        self.friction = friction if friction is not None else friction_profile("validation")
        self.friction_aware = bool(friction_aware)
        self.v_max = float(v_max)
        self.params = params if params is not None else VehicleParams()
        self.grip_margin = grip_margin
        self.brake_fraction = brake_fraction
        self.blind_mu = blind_mu
        self.k_heading, self.k_lateral, self.v_soft, self.k_yaw = (
            k_heading,
            k_lateral,
            v_soft,
            k_yaw,
        )
        self.preview, self.speed_preview = preview, speed_preview
        self.name = "reference_driver" if friction_aware else "reference_driver_blind"
        self.interface: EnvInterface | None = None  # named when an observation does not fit
        if friction_change is not None and not isinstance(friction_change, FrictionChange):
            raise TypeError(
                f"friction_change must be a FrictionChange or None, got {friction_change!r}"
            )
        self.friction_change = friction_change
        profiles = [self.friction]
        if friction_change is not None:
            profiles.append(friction_change.friction)
        if not friction_aware:
            blind = FrictionProfile((blind_mu,) * 6, blind_mu, f"blind mu={blind_mu}")
            profiles = [blind] * len(profiles)
        self.geometry = TrackGeometry(track, self.friction)
        p = self.params
        self._wheelbase = p.wheelbase
        # Understeer gradient of the linear single-track model (rad per m/s^2 of lateral accel).
        self._k_us = (
            p.mass
            / p.wheelbase
            * (p.l_r / p.cornering_stiffness_front - p.l_f / p.cornering_stiffness_rear)
        )
        self.resolution = resolution
        # One (s, v) speed plan per friction profile, indexed as info["friction_profile"].
        self.plans = tuple(self._speed_plan(TrackGeometry(track, p)) for p in profiles)
        self.profile = 0
        self._s_hint: float | None = None

    @property
    def plan_s(self) -> FloatArray:
        """s (m) of the speed plan in force."""
        return self.plans[self.profile][0]

    @property
    def plan_v(self) -> FloatArray:
        """The speed plan in force (m/s) at :attr:`plan_s`."""
        return self.plans[self.profile][1]

    def _speed_plan(self, g: TrackGeometry) -> tuple[FloatArray, FloatArray]:
        gravity = self.params.gravity
        if g.open_area:
            return np.zeros(1), np.full(1, self.v_max)
        n = math.ceil(g.length / self.resolution)
        ds = g.length / n
        s: FloatArray = ds * np.arange(n, dtype=np.float64)
        kappa = np.array([abs(g.curvature(v)) for v in s])
        mu = np.array([g.mu(v) for v in s])
        v_lim = np.minimum(
            self.v_max, self.grip_margin * np.sqrt(mu * gravity / np.maximum(kappa, 1e-9))
        )
        v: FloatArray = np.array(v_lim, dtype=np.float64)
        decel = self.brake_fraction * mu * gravity
        for _ in range(2):  # round the loop twice so the plan wraps across s = 0
            for i in range(n - 1, -1, -1):
                nxt = v[(i + 1) % n]
                v[i] = min(v[i], math.sqrt(nxt * nxt + 2.0 * decel[i] * ds))
        return s, v

    def planned_speed(self, s: float) -> float:
        """The speed plan (m/s) at ``s`` (m), linearly interpolated on the loop."""
        if self.geometry.open_area:
            return self.v_max
        length = self.geometry.length
        x = (s % length) / (length / self.plan_v.size)
        i = int(x)
        frac = x - i
        return float(
            (1.0 - frac) * self.plan_v[i % self.plan_v.size]
            + frac * self.plan_v[(i + 1) % self.plan_v.size]
        )

    def reset(self, seed: int | None = None) -> None:
        """Forget the s hint and go back to the first friction's plan (the driver is
        deterministic; ``seed`` is unused)."""
        self._s_hint = None
        self.profile = 0

    def act(self, obs: np.ndarray, info: dict[str, Any] | None = None) -> np.ndarray:
        """``[steering-wheel angle (rad), desired speed (m/s)]`` for a ``paper`` observation."""
        v_x, _, r, x, y, psi = check_observation(obs, (6,), self.name, self.interface)
        if info is not None and info.get("off_track"):
            self._s_hint = None
        if info is not None and "friction_profile" in info:
            profile = int(info["friction_profile"])
            if not 0 <= profile < len(self.plans):
                raise ValueError(
                    f"{self.name}: info['friction_profile'] must lie in [0, "
                    f"{len(self.plans) - 1}] (the profiles it was built with), got {profile}"
                )
            self.profile = profile
        if info is not None and "s" in info:
            hint: float | None = float(info["s"])
        else:
            hint = self._s_hint
        g = self.geometry
        s, lateral, heading, _ = g.project(x, y, hint)
        self._s_hint = s
        v = max(v_x, 0.0)
        kappa = g.curvature(s + v * self.preview)
        e_psi = math.remainder(psi - heading, 2.0 * math.pi)
        delta = (
            math.atan(self._wheelbase * kappa)
            + self._k_us * v * v * kappa
            - self.k_heading * e_psi
            - math.atan(self.k_lateral * lateral / (v + self.v_soft))
            - self.k_yaw * (r - v * kappa)
        )
        p = self.params
        delta = min(max(delta, -p.road_wheel_lock), p.road_wheel_lock)
        v_des = self.planned_speed(s + v * self.speed_preview)
        return np.array([delta * p.steering_ratio, v_des])


# --------------------------------------------------------------------------------------------
# The validation-scenario demonstration (table + figure of docs/kart_env.md).
# --------------------------------------------------------------------------------------------


def run_episode(
    driver: ReferenceDriver,
    env: Any,
    seed: int = 0,
    max_steps: int = 5000,
) -> tuple[dict[str, Any], FloatArray]:
    """Drive one episode; returns the episode summary and the (N, 2) xy path (NaN at resets)."""
    obs, info = env.reset(seed=seed)
    driver.reset(seed)
    path = [info["state"][:2].copy()]
    for _ in range(max_steps):
        obs, _, terminated, truncated, info = env.step(driver.act(obs, info))
        if info["off_track"]:
            path.append(np.full(2, np.nan))
        path.append(info["state"][:2].copy())
        if terminated or truncated:
            break
    return env.unwrapped.episode_summary(), np.array(path)


def format_table(rows: Sequence[tuple[str, dict[str, Any]]]) -> str:
    """A markdown table of episode summaries: laps, lap time, resets, corners, speeds, slip."""
    head = (
        "| driver | laps | mean lap time s | resets | "
        + " | ".join(f"C{c} s" for c in range(1, 7))
        + " | min corner speed m/s | max slip deg |"
    )
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for label, summary in rows:
        corners = [
            "N/A" if summary["corner_times"][c] is None else f"{summary['corner_times'][c]:.2f}"
            for c in range(1, 7)
        ]
        lap = summary["mean_lap_time"]
        min_v = summary["min_speed"]
        lines.append(
            f"| {label} | {summary['laps']} | {'N/A' if lap is None else f'{lap:.2f}'} | "
            f"{summary['resets']} | " + " | ".join(corners) + f" | "
            f"{'N/A' if min_v is None else f'{min_v:.2f}'} | "
            f"{math.degrees(summary['max_slip']):.2f} |"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> None:
    """Run both drivers in the validation scenario; print the table, save the figure."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default=None, help="trajectory figure (png)")
    parser.add_argument("--v-max", type=float, default=40.0 / 3.6, help="m/s")
    parser.add_argument("--laps", type=int, default=5)
    args = parser.parse_args(argv)

    import gymnasium as gym

    import smppi_gym  # noqa: F401  (registers the env)
    from smppi_gym.envs.kart.scenario import scenario_from_env_kwargs

    rows = []
    paths = {}
    env_kwargs = {"scenario": "validation", "n_laps": args.laps}
    scenario = scenario_from_env_kwargs(env_kwargs)
    for aware in (True, False):
        env = gym.make("smppi_gym/KartTrack-v0", **env_kwargs)
        driver = ReferenceDriver(
            scenario.course,
            scenario.friction,
            friction_aware=aware,
            v_max=args.v_max,
            params=scenario.params,
        )
        summary, path = run_episode(driver, env)
        label = "friction-aware" if aware else "friction-blind (mu = 1)"
        rows.append((label, summary))
        paths[label] = path
        env.close()
    print(format_table(rows))
    for label, summary in rows:
        where = [t["corner"] for t in summary["traversals"]]
        print(
            f"{label}: lap times {[round(t, 2) for t in summary['lap_times']]}, "
            f"time {summary['time']:.1f} s, corners completed {len(where)}"
        )
    if args.out:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        from smppi_gym.envs.kart.env import plot_trajectories

        fig, ax = plt.subplots(figsize=(8, 8), layout="constrained")
        mappable = plot_trajectories(ax, scenario.course, paths, scenario.friction)
        fig.colorbar(mappable, ax=ax, label="road friction μ (validation)", shrink=0.6)
        ax.set_title(
            f"Reference driver, validation scenario, v_max = {args.v_max * 3.6:.0f} km/h\n"
            "(× = last position; the blind driver's path restarts at the start after each reset)"
        )
        fig.savefig(args.out, dpi=110)
        print(f"saved {args.out}")


if __name__ == "__main__":
    main()
