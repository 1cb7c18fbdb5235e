"""Manoeuvre data for the learned vehicle model (paper section V-B), collected on the plant by
the reference driver (so it sits above agents; the segment format is in
:mod:`smppi_gym.models.vehicle_data`).

For each road friction mu in {0.4, 0.5, ..., 1.0}, five manoeuvres of 2 minutes at 10 Hz:

- ``zigzag`` clockwise and counter-clockwise: the reference driver at 20-25 km/h with a weaving
  steering offset (a sine whose amplitude and period are redrawn every cycle);
- ``highspeed`` clockwise and counter-clockwise: the reference driver capped at 40 km/h, planning
  with the true (uniform) friction, so it holds 40 km/h wherever grip allows;
- ``sliding`` on the flat open area: accelerate and brake with small, medium and large steering,
  left and right, then rapidly changing random commands drawn like MPPI's samples
  (Gaussian with Sigma = diag(4.0, 3.0) around a slowly wandering mean, redrawn every step).

35 manoeuvres, 70 minutes, as in the paper. Not in the paper, added by ``collect-data --limit``
(:data:`LIMIT_MANOEUVRE`): circles on the open area held near the grip limit at 9-16 m/s, where
the MPC drives and the paper's manoeuvres rarely go (the default model's data). Also not in the
paper: the same manoeuvres at :data:`LOW_GRIP_MU` (0.3, 0.35), listed *after* the paper's set
(:data:`TRAINING_MU_LOW`), so every earlier job keeps its seed and the data is the 0.4-1.0 data
segment for segment plus the low-grip segments (``vehicle_mlp_mu_low``'s data).

When the env puts the car back at the start after it left the track, the trajectory is cut
there, so no transition spans a reset.

The validation set drives the track under the ``validation`` friction, whose corner values are not
in the training data: the friction-aware reference driver at 35 and 40 km/h in both directions.

Each trajectory is a :class:`~smppi_gym.models.vehicle_data.Segment` (states, actions, poses;
the file format is described there).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any, Literal

import numpy as np

from smppi_gym.agents.reference_driver import ReferenceDriver
from smppi_gym.envs.kart.env import KartTrackEnv
from smppi_gym.envs.kart.vehicle import VehicleParams
from smppi_gym.models.vehicle_data import Segment

TRAINING_MU = (0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)
LOW_GRIP_MU = (0.3, 0.35)
"""Not in the paper: frictions below its set, down to the wet corners of the rain scenario."""
TRAINING_MU_LOW = TRAINING_MU + LOW_GRIP_MU
"""``collect-data --mu 0.4 0.5 0.6 0.7 0.8 0.9 1.0 0.3 0.35``: the low-grip values last, so the
jobs of :data:`TRAINING_MU` keep their seeds (``seed * 1000 + job index``)."""
MANOEUVRES = (
    ("zigzag", "ccw"),
    ("zigzag", "cw"),
    ("highspeed", "ccw"),
    ("highspeed", "cw"),
    ("sliding", "open"),
)
LIMIT_MANOEUVRE = ("limit", "open")
"""Not in the paper: circles held near the grip limit at 9-16 m/s (``collect-data --limit``)."""
KMH = 1 / 3.6


def drive(
    env: KartTrackEnv,
    policy: Any,
    steps: int,
    meta: dict[str, Any],
    seed: int,
    *,
    until_done: bool = False,
) -> Iterator[Segment]:
    """Run ``policy(obs, info, step) -> action`` for ``steps`` steps, cutting at every reset.

    Each segment's ``meta["mu_trace"]`` holds the road friction under the car at each state
    (``N + 1`` values), so grip usage ``|a_y| / (mu g)`` can be computed on any friction
    profile. ``until_done``: stop when the episode ends (its laps done) instead of starting
    another, so ``env.episode_summary()`` still describes the run.
    """
    obs, info = env.reset(seed=seed)
    actions: list[np.ndarray] = []
    states, poses = [obs[:3].astype(np.float64)], [obs[3:6].astype(np.float64)]
    mus = [float(info["mu"])]

    def segment() -> Segment:
        seg_meta = dict(meta, mu_trace=[round(m, 4) for m in mus])
        return Segment(np.array(states), np.array(actions), np.array(poses), seg_meta)

    for step in range(steps):
        action = np.asarray(policy(obs, info, step), dtype=np.float64)
        action = np.clip(action, env.params.action_low, env.params.action_high)
        obs, _, terminated, truncated, info = env.step(action)
        if info["off_track"] or terminated or truncated:
            if actions:
                yield segment()
            if until_done and (terminated or truncated):
                return
            if terminated or truncated:
                obs, info = env.reset()
            actions = []
            states, poses = [obs[:3].astype(np.float64)], [obs[3:6].astype(np.float64)]
            mus = [float(info["mu"])]
            continue
        actions.append(action)
        states.append(obs[:3].astype(np.float64))
        poses.append(obs[3:6].astype(np.float64))
        mus.append(float(info["mu"]))
    if actions:
        yield segment()


def _zigzag_policy(env: KartTrackEnv, rng: np.random.Generator) -> Any:
    driver = ReferenceDriver(env.course, env.friction, v_max=25 * KMH)
    state = {"amp": 0.0, "period": 3.0, "phase_end": 0, "speed": 22.5 * KMH}

    def policy(obs: np.ndarray, info: dict[str, Any], step: int) -> np.ndarray:
        if step >= state["phase_end"]:
            state["amp"] = float(rng.uniform(0.5, 2.5))  # steering-wheel rad
            state["period"] = float(rng.uniform(2.0, 5.0))  # s
            state["phase_end"] = step + round(state["period"] / env.dt)
            state["speed"] = float(rng.uniform(20.0, 25.0)) * KMH
        base = driver.act(obs, info)
        weave = state["amp"] * np.sin(2 * np.pi * step * env.dt / state["period"])
        return np.array([base[0] + weave, min(base[1], state["speed"])])

    return policy


def _driver_policy(driver: ReferenceDriver) -> Any:
    return lambda obs, info, step: driver.act(obs, info)


def _highspeed_policy(env: KartTrackEnv, rng: np.random.Generator, aware: bool = True) -> Any:
    """The reference driver capped at 40 km/h. ``aware=False`` plans every corner for mu = 1
    whatever the road's friction, so on low grip it reaches the limit, slides and may leave the
    track (the run is cut there): data nearer the grip limit than the default's."""
    driver = ReferenceDriver(
        env.course, env.friction, friction_aware=aware, blind_mu=1.0, v_max=40 * KMH
    )
    return _driver_policy(driver)


def _sliding_policy(env: KartTrackEnv, rng: np.random.Generator, steps: int) -> Any:
    """Scripted accelerate-and-brake runs with three steering levels each way, then random."""
    steer_levels = (1.0, 3.0, 6.0)  # small, medium, large at the steering wheel (rad)
    scripted: list[tuple[float, float, int]] = []  # (steer, v_des, steps)
    for level in steer_levels:
        for side in (1.0, -1.0):
            scripted += [(side * level, 14.0, 60), (side * level, 0.0, 30)]
    scripted_steps = sum(n for *_, n in scripted)
    schedule = [(s, v) for s, v, n in scripted for _ in range(n)]
    low, high = env.params.action_low, env.params.action_high
    mean = np.array([0.0, 8.0])
    std = np.sqrt([4.0, 3.0])

    def policy(obs: np.ndarray, info: dict[str, Any], step: int) -> np.ndarray:
        nonlocal mean
        if step < min(scripted_steps, steps // 2):
            return np.array(schedule[step])
        mean = np.clip(mean + rng.normal(0.0, [0.3, 0.3]), [-4.0, 2.0], [4.0, 14.0])
        return np.clip(mean + rng.normal(0.0, std), low, high)

    return policy


def _limit_policy(env: KartTrackEnv, rng: np.random.Generator) -> Any:
    """Circles held at a drawn share of the grip limit at a drawn speed (open area): every 5 s a
    new target speed (9-16 m/s), grip usage ``k`` (0.6-1.1 of mu g) and side; the steering
    integrates the usage error ``k - |v_x r| / (mu g)``, so the car sits near the limit (or,
    for k > 1, slides at it) where the MPC drives and the other manoeuvres rarely go."""
    grip = env.friction.base_mu * env.params.gravity
    period = round(5.0 / env.dt)
    target = {"speed": 10.0, "usage": 0.8, "side": 1.0}
    steer = 0.0

    def policy(obs: np.ndarray, info: dict[str, Any], step: int) -> np.ndarray:
        nonlocal steer
        if step % period == 0:
            target["speed"] = float(rng.uniform(9.0, 16.0))
            target["usage"] = float(rng.uniform(0.6, 1.1))
            target["side"] = float(rng.choice([-1.0, 1.0]))
        side = target["side"]
        usage = side * obs[0] * obs[2] / grip
        steer = float(np.clip(steer + side * 0.6 * (target["usage"] - usage), -6.0, 6.0))
        return np.array([steer, target["speed"]])

    return policy


def collect(
    *,
    mu_values: Sequence[float] = TRAINING_MU,
    manoeuvres: Sequence[tuple[str, str]] = MANOEUVRES,
    duration: float = 120.0,
    seed: int = 0,
    params: VehicleParams | None = None,
    progress: bool = True,
    highspeed: Literal["aware", "blind"] = "aware",
) -> list[Segment]:
    """The training manoeuvres, seeded: the same arguments give the same data.

    ``highspeed="blind"`` drives the high-speed runs with the friction-blind driver (see
    :func:`_highspeed_policy`); the default, the friction-aware driver, is the paper's protocol
    as the project reads it and the data the shipped model was trained on.
    """
    _check_duration(duration)
    if highspeed not in ("aware", "blind"):
        raise ValueError(f"highspeed must be one of ['aware', 'blind'], got {highspeed!r}")
    params = params or VehicleParams()
    steps = round(duration / params.control_dt)
    jobs = [(mu, name, direction) for mu in mu_values for name, direction in manoeuvres]
    segments: list[Segment] = []
    for index, (mu, name, direction) in enumerate(_progress(jobs, progress, "collect")):
        job_seed = seed * 1000 + index
        rng = np.random.default_rng(job_seed)
        if name == "sliding":
            env = KartTrackEnv("uniform", mu=mu, open_area=True, params=params)
            policy = _sliding_policy(env, rng, steps)
        elif name == "limit":
            env = KartTrackEnv("uniform", mu=mu, open_area=True, params=params)
            policy = _limit_policy(env, rng)
        else:
            env = KartTrackEnv("uniform", mu=mu, direction=direction, params=params)
            if name == "zigzag":
                policy = _zigzag_policy(env, rng)
            else:
                policy = _highspeed_policy(env, rng, aware=highspeed == "aware")
        meta = {"mu": mu, "manoeuvre": name, "direction": direction, "seed": job_seed}
        segments += list(drive(env, policy, steps, meta, job_seed))
    return segments


def collect_validation(
    *, duration: float = 120.0, seed: int = 0, params: VehicleParams | None = None
) -> list[Segment]:
    """Validation set: validation friction, the reference driver at 35 and 40 km/h, both ways."""
    _check_duration(duration)
    params = params or VehicleParams()
    steps = round(duration / params.control_dt)
    segments: list[Segment] = []
    for index, (direction, v_max) in enumerate(
        (d, v) for d in ("ccw", "cw") for v in (35 * KMH, 40 * KMH)
    ):
        env = KartTrackEnv("validation", direction=direction, params=params)  # type: ignore[arg-type]
        driver = ReferenceDriver(env.course, env.friction, v_max=v_max)
        meta = {
            "mu": "validation",
            "manoeuvre": f"driver_{v_max / KMH:.0f}kmh",
            "direction": direction,
            "seed": seed * 1000 + index,
        }
        segments += list(drive(env, _driver_policy(driver), steps, meta, seed * 1000 + index))
    return segments


def _check_duration(duration: float) -> None:
    if not (np.isfinite(duration) and duration >= 1.0):
        raise ValueError(f"duration must be at least 1 s per manoeuvre, got {duration}")


def _progress(items: Sequence[Any], enabled: bool, desc: str) -> Iterator[Any]:
    if not enabled:
        yield from items
        return
    from tqdm import tqdm

    yield from tqdm(items, desc=desc, unit="manoeuvre")
