"""A vector env of N KartTrack-v0 cars stepped together in numba, for fast RL training.

``gymnasium.make_vec("smppi_gym/KartTrack-v0", num_envs=N)`` builds it through the registered
``vector_entry_point`` (the keyword arguments are those of
:class:`~smppi_gym.envs.kart.env.KartTrackEnv`, less ``render_mode``; the id's 5000-step limit
arrives as ``max_episode_steps``). The cars share one course, friction and observation mode and
do not interact. Each step is one ``vehicle.step_batch`` call plus one batched exact projection,
then a few vectorised numpy operations, so the physics, observations, rewards, off-track resets
and lap counting are those of the single env (a test checks N = 1 against it step by step).

Autoreset: ``AutoresetMode.NEXT_STEP`` (gymnasium's default). When car i terminates (``n_laps``
laps, or leaving the track with ``off_track="terminate"``) or is truncated (``max_episode_steps``),
the *next* ``step`` resets it, ignores its action and returns its first observation with reward 0
and ``terminated = truncated = False``. Off-track resets under the default ``off_track="reset"``
are not episode ends: they happen inside the step, as in the single env.

``infos`` is a dict of arrays with one entry per car (no ``_key`` masks, as every key is present
for every car): ``s``, ``lateral``, ``mu``, ``slip_angle``, ``gear``, ``road_wheel_angle``,
``lap``, ``corner``, ``off_track``, ``resets``, ``progress``, ``time`` and ``state`` ``(N, 10)``.
Corner timing and the episode summary are the single env's only; rendering is not offered.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from smppi_gym.envs.kart import vehicle as V
from smppi_gym.envs.kart.env import (
    LOOKAHEAD,
    OFF_TRACK_PENALTY,
    RESET_OPTIONS,
    TrackGeometry,
    action_space,
    advance_batch,
    check_episode_options,
    features_batch,
    observation_space,
    start_state,
    zone_batch,
)
from smppi_gym.envs.kart.scenario import make_course
from smppi_gym.envs.kart.vehicle import VehicleParams

_TWO_PI = 2.0 * math.pi


class KartTrackVectorEnv(VectorEnv):
    """N independent cars on the kart circuit; see the module docstring."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}  # noqa: RUF012

    def __init__(
        self,
        num_envs: int = 1,
        scenario: str = "validation",
        *,
        mu: float | None = None,
        corner_mu: Sequence[float] | None = None,
        base_mu: float | None = None,
        direction: Literal["ccw", "cw"] = "ccw",
        observation: Literal["paper", "track", "full"] = "paper",
        normalize_actions: bool = False,
        n_laps: int = 5,
        off_track: Literal["reset", "terminate"] = "reset",
        open_area: bool = False,
        params: VehicleParams | None = None,
        start_noise: float = 0.0,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
    ) -> None:
        if not (isinstance(num_envs, int | np.integer) and num_envs >= 1):
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        check_episode_options(observation, off_track, n_laps, start_noise)
        if render_mode is not None:
            raise ValueError(f"the vector env does not render; got render_mode={render_mode!r}")
        if max_episode_steps is not None and max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be >= 1 or None, got {max_episode_steps}")
        self.num_envs = int(num_envs)
        self.params = params if params is not None else VehicleParams()
        self.course, self.friction = make_course(
            scenario, mu, corner_mu, base_mu, direction, open_area
        )
        self.geometry = TrackGeometry(self.course, self.friction)
        self.observation_mode = observation
        self.normalize_actions = bool(normalize_actions)
        self.n_laps = int(n_laps)
        self.off_track_mode = off_track
        self.max_episode_steps = max_episode_steps
        self.start_noise = float(start_noise)
        self.render_mode = None
        self.single_action_space = action_space(self.params, self.normalize_actions)
        self.single_observation_space = observation_space(
            observation, self.params, self.geometry, self.normalize_actions
        )
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._packed = self.params.pack()
        self._low = self.params.action_low
        self._high = self.params.action_high
        self._lookahead = np.array(LOOKAHEAD)
        self._half_width = self.course.half_width
        n = self.num_envs
        self._set_start(0.0, np.zeros(n), 0.0, 0.0)
        self.states = np.zeros((n, V.N_STATE))
        self._proj = np.zeros((n, 4))
        self._zone = np.zeros(n, dtype=np.int64)
        self._lap_progress = np.zeros(n)
        self.laps = np.zeros(n, dtype=np.int64)
        self.resets = np.zeros(n, dtype=np.int64)
        self.steps = np.zeros(n, dtype=np.int64)
        self._prev_action = np.zeros((n, 2))
        self._off = np.zeros(n, dtype=bool)
        self._autoreset = np.zeros(n, dtype=bool)
        self._reset_cars(np.ones(n, dtype=bool))

    # ---- resets -----------------------------------------------------------------------------

    def _set_start(self, s0: float, lateral: np.ndarray, heading: float, speed: float) -> None:
        """Compute each car's start state, its projection and zone once (reused at resets)."""
        g = self.geometry
        self._start = (s0, lateral, heading, speed)
        rows = [
            start_state(self.course, self.params, s0, float(lat), heading, speed) for lat in lateral
        ]
        self._start_states = np.array(rows).reshape(-1, V.N_STATE)
        # The off-track rule puts a car back in a standing start at the same place.
        self._start_standing = self._start_states.copy()
        standing = start_state(self.course, self.params, s0, 0.0, heading, 0.0)
        self._start_standing[:, V.IVX :] = standing[V.IVX :]
        self._start_proj = np.array([g.project(r[0], r[1]) for r in rows]).reshape(-1, 4)
        self._start_zone = np.zeros(self.num_envs, dtype=np.int64)
        if not g.open_area:
            self._start_zone = zone_batch(self._start_proj[:, 0].copy(), g.zones, g.length)

    def _place(self, mask: np.ndarray, standing: bool) -> None:
        """Put the cars of ``mask`` at their start states (standing: the off-track rule)."""
        if not mask.any():
            return
        self.states[mask] = (self._start_standing if standing else self._start_states)[mask]
        self._proj[mask] = self._start_proj[mask]
        self._zone[mask] = self._start_zone[mask]
        self._lap_progress[mask] = 0.0
        self._prev_action[mask] = 0.0

    def _reset_cars(self, mask: np.ndarray) -> None:
        self._place(mask, standing=False)
        self.laps[mask] = 0
        self.resets[mask] = 0
        self.steps[mask] = 0
        self._off[mask] = False
        self._autoreset[mask] = False

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every car. ``options`` as the single env's (``s``, ``lateral``, ``heading``,
        ``speed``; one value for all cars); ``start_noise`` draws per-car lateral offsets."""
        if seed is not None:
            self._np_random, self._np_random_seed = seeding.np_random(seed)
        options = dict(options or {})
        unknown = set(options) - set(RESET_OPTIONS[:4])
        if unknown:
            raise ValueError(
                f"unknown reset option(s) {sorted(unknown)}; valid: {RESET_OPTIONS[:4]}"
            )
        values = {k: float(options.get(k, 0.0)) for k in ("s", "lateral", "heading", "speed")}
        if not all(math.isfinite(v) for v in values.values()):
            raise ValueError(f"reset options must be finite, got {values}")
        lateral = np.full(self.num_envs, values["lateral"])
        if self.start_noise > 0.0 and "lateral" not in options:
            noise = self.np_random.normal(0.0, self.start_noise, size=self.num_envs)
            lateral = np.clip(noise, -2.0, 2.0)
        if np.any(np.abs(lateral) >= self._half_width):
            raise ValueError(f"lateral {values['lateral']} m lies off the track (|.| >= 4)")
        if not 0.0 <= values["speed"] <= self.params.speed_command_max:
            raise ValueError(f"speed must lie in [0, {self.params.speed_command_max}] m/s")
        self._set_start(values["s"], lateral, values["heading"], values["speed"])
        self._reset_cars(np.ones(self.num_envs, dtype=bool))
        return self._obs(), self._infos()

    # ---- stepping ---------------------------------------------------------------------------

    def physical_actions(self, actions: Any) -> np.ndarray:
        """Validate ``actions`` ``(N, 2)`` and return them clipped, in physical units (float64).

        Raises ``ValueError`` for a wrong shape or any non-finite entry (nothing is stepped).
        """
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != (self.num_envs, 2):
            raise ValueError(f"actions must have shape ({self.num_envs}, 2), got {a.shape}")
        if not np.all(np.isfinite(a)):
            bad = np.flatnonzero(~np.all(np.isfinite(a), axis=1)).tolist()
            raise ValueError(f"actions must be finite (cars {bad}); the state was not changed")
        low, high = self._low, self._high
        if self.normalize_actions:
            a = np.clip(a, -1.0, 1.0)
            return low + 0.5 * (a + 1.0) * (high - low)
        return np.clip(a, low, high)

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        phys = self.physical_actions(actions)
        g = self.geometry
        n = self.num_envs
        done_before = self._autoreset.copy()
        s_prev = self._proj[:, 0].copy()
        mu = g.zone_mu[self._zone]
        new = advance_batch(
            self.states, phys, mu, self._packed, s_prev, g.table, g.length, self._proj
        )
        self.states = new
        s = self._proj[:, 0]
        delta = s - s_prev
        if not g.open_area:
            half = 0.5 * g.length
            delta = half - np.mod(half - delta, g.length)
        if self.normalize_actions:
            self._prev_action = 2.0 * (phys - self._low) / (self._high - self._low) - 1.0
        else:
            self._prev_action = phys
        off = self._proj[:, 3] > self._half_width
        reward = delta - OFF_TRACK_PENALTY * off
        self.resets += off
        terminated = np.zeros(n, dtype=bool)
        if self.off_track_mode == "terminate":
            terminated |= off
        else:
            self._place(off, standing=True)
        on = ~off
        self._lap_progress[on] += delta[on]
        lapped = on & (self._lap_progress >= g.length)
        self._lap_progress[lapped] -= g.length
        self.laps += lapped
        terminated |= self.laps >= self.n_laps
        if not g.open_area:
            self._zone = zone_batch(self._proj[:, 0], g.zones, g.length)
        self.steps += 1
        self._off = off
        if self.max_episode_steps is not None:
            truncated = (self.steps >= self.max_episode_steps) & ~terminated
        else:
            truncated = np.zeros(n, dtype=bool)
        if done_before.any():
            # NEXT_STEP autoreset: these cars ended last step; this step only resets them.
            self._reset_cars(done_before)
            reward[done_before] = 0.0
            terminated[done_before] = False
            truncated[done_before] = False
        self._autoreset = terminated | truncated
        return self._obs(), reward.astype(np.float64), terminated, truncated, self._infos()

    # ---- observations -----------------------------------------------------------------------

    def _obs(self) -> np.ndarray:
        x = self.states
        psi = np.mod(x[:, 2] + math.pi, _TWO_PI) - math.pi
        mode = self.observation_mode
        if mode == "paper":
            out = np.empty((self.num_envs, 6), dtype=np.float32)
            out[:, 0:3] = x[:, 3:6]
            out[:, 3:5] = x[:, 0:2]
            out[:, 5] = psi
            return out
        if mode == "full":
            out = x.astype(np.float32)
            out[:, 2] = psi
            return out
        g = self.geometry
        m = len(LOOKAHEAD)
        feats = np.empty((self.num_envs, 2 * m))
        features_batch(
            self._proj[:, 0].copy(), g.table, g.zones, g.zone_mu, g.length, self._lookahead, feats
        )
        head_err = np.mod(psi - self._proj[:, 2] + math.pi, _TWO_PI) - math.pi
        out = np.empty((self.num_envs, 5 + 2 * m + 2), dtype=np.float32)
        out[:, 0] = self._proj[:, 1]
        out[:, 1] = head_err
        out[:, 2:5] = x[:, 3:6]
        out[:, 5 : 5 + 2 * m] = feats
        out[:, 5 + 2 * m :] = self._prev_action
        return out

    def _infos(self) -> dict[str, Any]:
        x = self.states
        g = self.geometry
        return {
            "state": x.copy(),
            "s": self._proj[:, 0].copy(),
            "lateral": self._proj[:, 1].copy(),
            "mu": g.zone_mu[self._zone],
            "slip_angle": -np.arctan2(x[:, 4], np.abs(x[:, 3])),
            "gear": x[:, 8].astype(np.int64),
            "road_wheel_angle": x[:, 6].copy(),
            "lap": self.laps.copy(),
            "corner": self._zone.copy(),
            "off_track": self._off.copy(),
            "resets": self.resets.copy(),
            "progress": self.laps * g.length + self._lap_progress,
            "time": self.steps * self.params.control_dt,
        }
