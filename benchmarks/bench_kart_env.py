"""KartTrack-v0 throughput: env steps/s in one process, vector car-steps/s, Pendulum-v1 beside.

Run: ``PYTHONPATH=. python benchmarks/bench_kart_env.py [--seconds 2] [--repeats 3]``.

Each figure is the best of ``--repeats`` timed runs of about ``--seconds`` each, after a warm-up
(numba's compiled code is cached on disk, so the first import compiles once). Targets: >= 3000 env
steps/s in one process, >= 50 000 vector car-steps/s at N = 64.
"""

from __future__ import annotations

import argparse
import importlib.util
import platform
import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

import smppi_gym  # noqa: F401  (registers the env ids)
from smppi_gym.agents.reference_driver import ReferenceDriver
from smppi_gym.envs.kart.env import KartTrackEnv

ENV_ID = "smppi_gym/KartTrack-v0"


def rate(run: Callable[[int], int], seconds: float, repeats: int) -> float:
    """Best items/s of ``run(n_steps) -> items`` over ``repeats`` runs of about ``seconds``."""
    run(200)  # warm-up
    t0 = time.perf_counter()
    run(500)
    per_step = (time.perf_counter() - t0) / 500
    n = max(int(seconds / max(per_step, 1e-9)), 100)
    best = 0.0
    for _ in range(repeats):
        t0 = time.perf_counter()
        items = run(n)
        best = max(best, items / (time.perf_counter() - t0))
    return best


def env_random(env: gym.Env, seed: int = 0) -> Callable[[int], int]:
    env.reset(seed=seed)
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(1024)]

    def run(n: int) -> int:
        for k in range(n):
            _, _, terminated, truncated, _ = env.step(actions[k % 1024])
            if terminated or truncated:
                env.reset()
        return n

    return run


def env_driver(env: gym.Env) -> Callable[[int], int]:
    base = env.unwrapped
    driver = ReferenceDriver(base.course, base.friction)  # type: ignore[attr-defined]
    state = {"obs_info": env.reset(seed=0)}

    def run(n: int) -> int:
        obs, info = state["obs_info"]
        for _ in range(n):
            obs, _, terminated, truncated, info = env.step(driver.act(obs, info))
            if terminated or truncated:
                obs, info = env.reset()
                driver.reset()
        state["obs_info"] = (obs, info)
        return n

    return run


def vector_random(num_envs: int, **kwargs: Any) -> Callable[[int], int]:
    vec = gym.make_vec(ENV_ID, num_envs=num_envs, **kwargs)
    vec.reset(seed=0)
    rng = np.random.default_rng(0)
    space = vec.single_action_space
    assert isinstance(space, gym.spaces.Box)
    actions = rng.uniform(space.low, space.high, size=(64, num_envs, 2))

    def run(n: int) -> int:
        for k in range(n):
            vec.step(actions[k % 64])
        return n * num_envs

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    sec, rep = args.seconds, args.repeats
    print(
        f"python {platform.python_version()}, gymnasium {gym.__version__}, numpy {np.__version__}"
    )
    rows: list[tuple[str, float, str]] = []
    rows.append(
        (
            "KartTrackEnv, random actions (raw env)",
            rate(env_random(KartTrackEnv()), sec, rep),
            "steps/s",
        )
    )
    rows.append(
        (
            "gym.make KartTrack-v0, random actions (+ TimeLimit, checker wrappers)",
            rate(env_random(gym.make(ENV_ID)), sec, rep),
            "steps/s",
        )
    )
    rows.append(
        (
            "KartTrackEnv observation='track', random actions",
            rate(env_random(KartTrackEnv(observation="track")), sec, rep),
            "steps/s",
        )
    )
    rows.append(
        (
            "gym.make KartTrack-v0 + ReferenceDriver.act",
            rate(env_driver(gym.make(ENV_ID)), sec, rep),
            "steps/s",
        )
    )
    for n in (1, 64, 256):
        rows.append(
            (f"vector env N={n}, random actions", rate(vector_random(n), sec, rep), "car-steps/s")
        )
    rows.append(
        (
            "vector env N=64, observation='track'",
            rate(vector_random(64, observation="track"), sec, rep),
            "car-steps/s",
        )
    )
    rows.append(
        (
            "gymnasium Pendulum-v1 (gym.make), random",
            rate(env_random(gym.make("Pendulum-v1")), sec, rep),
            "steps/s",
        )
    )
    width = max(len(r[0]) for r in rows)
    for label, value, unit in rows:
        print(f"{label:<{width}}  {value:>12,.0f} {unit}")
    if importlib.util.find_spec("highway_env") is None:
        print("highway-env racetrack-v0: not run (highway-env is not installed here)")
    else:
        import highway_env  # noqa: F401

        value = rate(env_random(gym.make("racetrack-v0")), sec, 1)
        print(f"{'highway-env racetrack-v0, random':<{width}}  {value:>12,.0f} steps/s")


if __name__ == "__main__":
    main()
