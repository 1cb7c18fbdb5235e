"""The friction estimator on the plant's own data: the reference driver laps KartTrack near its
grip limit and the estimator, fed what the car measures (the paper observation, the applied
action, s from the centre line), builds its map; printed per corner: the true friction and the
map over the corner's arc after each lap (the script reads the true friction; the estimator
never does). No MPC runs, so a lap takes seconds.

    python scripts/friction_replay.py                      # envs/kart_tuning.toml's friction
    python scripts/friction_replay.py --random 1 --laps 2  # corners drawn from {0.4, ..., 1.0}
    python scripts/friction_replay.py --laps 3 --wet-from-lap 2 --wet-scale 0.75  # a drop

Each lap is driven from a standing start (the estimator keeps its map, as after an off-track
reset), so a lap can run on another friction: ``--wet-from-lap N`` scales every friction by
``--wet-scale`` from lap N on, and the driver plans from the friction in force.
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
from smppi_gym.models.vehicle_mlp_files import load_model
from smppi_gym.models.vehicle_training import WEIGHTS_DIR

KART_ID = "smppi_gym/KartTrack-v0"
TUNING = {"corner_mu": [0.7, 0.9, 0.6, 1.0, 0.8, 0.5], "base_mu": 0.85}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--random", type=int, default=None, help="seed of a random friction")
    parser.add_argument("--laps", type=int, default=1)
    parser.add_argument("--grip-margin", type=float, default=1.05, help="the driver's")
    parser.add_argument("--weights", default="vehicle_mlp_mu_low")
    parser.add_argument("--config", default="{}", help="FrictionEstimatorConfig fields, JSON")
    parser.add_argument("--wet-from-lap", type=int, default=None)
    parser.add_argument("--wet-scale", type=float, default=0.75)
    args = parser.parse_args()
    torch.set_num_threads(1)
    friction = dict(TUNING)
    if args.random is not None:
        draw = np.random.default_rng(args.random).choice(np.arange(4, 11) / 10, size=7)
        friction = {"corner_mu": draw[:6].tolist(), "base_mu": float(draw[6])}
    net, _ = load_model(WEIGHTS_DIR / f"{args.weights}.pt", friction_input=True)
    config = FrictionEstimatorConfig(**json.loads(args.config))
    estimator, rows, resets = None, [], 0
    for lap in range(1, args.laps + 1):
        wet = args.wet_from_lap is not None and lap >= args.wet_from_lap
        scale = args.wet_scale if wet else 1.0
        lap_friction = {k: np.round(np.multiply(v, scale), 4).tolist() for k, v in friction.items()}
        kwargs = {"scenario": "custom", **lap_friction, "n_laps": 1}
        world = scenario_from_env_kwargs(kwargs)
        geometry = TrackGeometry(world.course, world.friction)
        driver = ReferenceDriver(
            world.course, world.friction, params=world.params, grip_margin=args.grip_margin
        )
        if estimator is None:
            estimator = FrictionEstimator(net.double(), world.course.length, config)
        estimator.restart()
        env = gym.make(KART_ID, **kwargs, max_episode_steps=1100)
        obs, info = env.reset(seed=0)
        action, hint = None, None
        while True:
            if info["off_track"]:
                estimator.restart()
                action, hint = None, None
            s = float(world.course.project(obs[3], obs[4], hint)[0])
            hint = s
            estimator.observe(s, obs[:3], action)
            action = driver.act(obs, info)
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
        resets += env.unwrapped.episode_summary()["resets"]  # type: ignore[attr-defined]
        for zone in world.course.corner_zones:
            arc = np.arange(zone.arc_start, zone.arc_end, 1.0)
            values = np.array([estimator.value_at(x) for x in arc])
            true = geometry.mu(0.5 * (zone.arc_start + zone.arc_end))
            measured = estimator.measured()[[estimator.bin_of(x) for x in arc]]
            rows.append(
                {
                    "lap": lap,
                    "corner": zone.corner_id,
                    "true": round(true, 3),
                    "map_mean": round(float(values.mean()), 3),
                    "error": round(float(values.mean()) - true, 3),
                    "measured": round(float(measured.mean()), 2),
                }
            )
    print(json.dumps({"friction": friction, "laps": args.laps, "resets": resets}))
    for row in rows:
        print(json.dumps(row))


if __name__ == "__main__":
    main()
