"""The friction estimator on the plant's own data: the reference driver laps KartTrack near its
grip limit and the estimator, fed what the car measures (the paper observation, the applied
action, s from the centre line), builds its map; printed per corner: the true friction and the
map over the corner's arc after each lap (the script reads the true friction; the estimator
never does). No MPC runs, so a lap takes seconds.

    python scripts/friction_replay.py                      # envs/kart_tuning.toml's friction
    python scripts/friction_replay.py --random 1 --laps 2  # corners drawn from {0.4, ..., 1.0}
"""

from __future__ import annotations

import argparse
import json

import gymnasium as gym
import numpy as np
import torch

import smppi_gym  # noqa: F401  (registers the envs)
from smppi_gym.agents.reference_driver import ReferenceDriver
from smppi_gym.envs.kart.geometry import TrackGeometry
from smppi_gym.envs.kart.scenario import scenario_from_env_kwargs
from smppi_gym.models.friction_estimator import FrictionEstimator, FrictionEstimatorConfig
from smppi_gym.models.vehicle_mlp import load_model
from smppi_gym.models.vehicle_training import WEIGHTS_DIR

KART_ID = "smppi_gym/KartTrack-v0"
TUNING = {"corner_mu": [0.7, 0.9, 0.6, 1.0, 0.8, 0.5], "base_mu": 0.85}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--random", type=int, default=None, help="seed of a random friction")
    parser.add_argument("--laps", type=int, default=1)
    parser.add_argument("--grip-margin", type=float, default=1.05, help="the driver's")
    parser.add_argument("--weights", default="vehicle_mlp_mu")
    parser.add_argument("--config", default="{}", help="FrictionEstimatorConfig fields, JSON")
    args = parser.parse_args()
    torch.set_num_threads(1)
    friction = dict(TUNING)
    if args.random is not None:
        draw = np.random.default_rng(args.random).choice(np.arange(4, 11) / 10, size=7)
        friction = {"corner_mu": draw[:6].tolist(), "base_mu": float(draw[6])}
    kwargs = {"scenario": "custom", **friction, "n_laps": args.laps}
    world = scenario_from_env_kwargs(kwargs)
    geometry = TrackGeometry(world.course, world.friction)
    driver = ReferenceDriver(
        world.course, world.friction, params=world.params, grip_margin=args.grip_margin
    )
    net, _ = load_model(WEIGHTS_DIR / f"{args.weights}.pt", friction_input=True)
    config = FrictionEstimatorConfig(**json.loads(args.config))
    estimator = FrictionEstimator(net.double(), world.course.length, config)
    env = gym.make(KART_ID, **kwargs, max_episode_steps=1100 * args.laps)
    obs, info = env.reset(seed=0)
    action, hint, lap, rows = None, None, 0, []
    while True:
        if info["off_track"]:
            estimator.restart()
            action, hint = None, None
        s = float(world.course.project(obs[3], obs[4], hint)[0])
        hint = s
        estimator.observe(s, obs[:3], action)
        action = driver.act(obs, info)
        obs, _, terminated, truncated, info = env.step(action)
        if int(info["lap"]) > lap or terminated or truncated:
            lap += 1
            for zone in world.course.corner_zones:
                arc = np.arange(zone.arc_start, zone.arc_end, 1.0)
                values = np.array([estimator.value_at(x) for x in arc])
                true = geometry.mu(0.5 * (zone.arc_start + zone.arc_end))
                rows.append(
                    {
                        "lap": lap,
                        "corner": zone.corner_id,
                        "true": round(true, 3),
                        "map_mean": round(float(values.mean()), 3),
                        "error": round(float(values.mean()) - true, 3),
                        "measured": round(
                            float(
                                np.mean([estimator.measured()[estimator.bin_of(x)] for x in arc])
                            ),
                            2,
                        ),
                    }
                )
        if terminated or truncated:
            break
    summary = env.unwrapped.episode_summary()  # type: ignore[attr-defined]
    print(json.dumps({"friction": friction, "laps": summary["laps"], "resets": summary["resets"]}))
    for row in rows:
        print(json.dumps(row))


if __name__ == "__main__":
    main()
