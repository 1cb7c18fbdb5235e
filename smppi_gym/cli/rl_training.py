"""``smppi-gym train-rl``: a stable-baselines3 agent trained from an agent preset."""

from __future__ import annotations

import argparse
from typing import Any

from smppi_gym.cli.arguments import nonneg_int, positive_int, shipped

TRAIN_RL_ENV_PRESET = "pendulum_swingup"


def _train_rl(args: argparse.Namespace) -> int:
    import torch

    from smppi_gym.rl import train_from_preset

    torch.set_num_threads(args.threads)
    from smppi_gym.presets import load_env_preset

    env_id = args.env or load_env_preset(TRAIN_RL_ENV_PRESET).env_id
    result = train_from_preset(
        env_id,
        args.preset or args.algo,
        timesteps=args.timesteps,
        seed=args.seed,
        out=args.out,
        progress=not args.no_progress,
    )
    meta = result.metadata
    print(
        f"wrote {result.policy_path} ({result.policy_path.stat().st_size / 1024:.0f} KiB) and "
        f"{result.policy_path.with_suffix('.json')}: {meta['algo']} {meta['timesteps']} steps in "
        f"{meta['train_wall_time_s']:.0f} s, evaluation return {meta['eval']['mean_reward']:.1f} "
        f"± {meta['eval']['std_reward']:.1f} over {len(meta['eval']['returns'])} episodes"
    )
    return 0


def add_train_rl(sub: Any) -> None:
    t = sub.add_parser(
        "train-rl",
        help="train a stable-baselines3 agent (SAC, TD3, PPO) from an agent preset",
        description="Train an SB3 agent; saves the policy (no optimizer state) and JSON metadata.",
    )
    t.add_argument(
        "--env", help=f"env id (default: the env of the env preset {TRAIN_RL_ENV_PRESET!r})"
    )
    t.add_argument("--algo", default="sac", choices=["sac", "td3", "ppo"], help="SB3 algorithm")
    t.add_argument(
        "--preset",
        help=f"agent preset name or .toml path (default: the algo's; {shipped('agents')})",
    )
    t.add_argument(
        "--timesteps", type=positive_int, help="override the preset's training timesteps"
    )
    t.add_argument("--seed", type=nonneg_int, default=0, help="seed of the training run")
    t.add_argument("--out", help="policy file (.pt); metadata goes beside it as .json")
    t.add_argument("--threads", type=positive_int, default=1, help="torch threads")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.set_defaults(func=_train_rl)
