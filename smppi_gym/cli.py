"""The ``smppi-gym`` command line."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

QUICK_METHODS = ("mppi", "mppi_action_cost", "mppi_sgf_noise", "mppi_sgf_control", "smppi")


def _pendulum_study(args: argparse.Namespace) -> int:
    from smppi_gym.presets import load_env_preset
    from smppi_gym.studies import pendulum as study

    preset = load_env_preset(args.env_preset)
    out = Path(args.out)
    overrides: dict[str, dict[str, float]] = {}
    if args.tuned:
        overrides = {
            m: c["overrides"] for m, c in json.loads(Path(args.tuned).read_text())["chosen"].items()
        }
    if args.quick:
        methods = list(args.methods or QUICK_METHODS)
        seeds, steps, models = [0], args.steps or 500, ["online_mlp"]
    else:
        methods = list(args.methods or (study.REQUIRED_METHODS + study.EXTRA_METHODS))
        seeds = args.seeds or list(preset.seeds)
        steps, models = args.steps, args.models
    start = time.perf_counter()
    if args.tune:
        study.tune(preset, methods, out, args.workers, steps)
        print((out / "tuning.json").read_text())
        return 0
    study.run_study(
        preset,
        out,
        methods=methods,
        models=models,
        seeds=seeds,
        steps=steps,
        workers=args.workers,
        overrides=overrides,
    )
    print((out / "table.md").read_text())
    print(
        f"wrote {out}/episodes.csv, table.md, costs.npz and figures "
        f"in {time.perf_counter() - start:.0f} s"
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="smppi-gym", description="MPPI, smoothing baselines and SMPPI on gymnasium envs."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser(
        "pendulum-study",
        help="the paper's pendulum study (section IV): methods x initial velocities, online model",
        description="Run every method on every initial velocity with an online-learned model.",
    )
    p.add_argument("--env-preset", default="pendulum_swingup", help="env preset name or .toml path")
    p.add_argument("--methods", nargs="+", help="agent preset names or .toml paths")
    p.add_argument(
        "--models", nargs="+", default=["online_mlp"], choices=["online_mlp", "analytic"]
    )
    p.add_argument("--seeds", nargs="+", type=int, help="override the preset's seeds")
    p.add_argument("--steps", type=int, help="override the preset's steps per episode")
    p.add_argument(
        "--workers", type=int, default=2, help="worker processes (one torch thread each)"
    )
    p.add_argument("--out", default="runs/pendulum_study", help="output folder")
    p.add_argument(
        "--quick", action="store_true", help="5 methods, 7 velocities, 1 seed, 500 steps"
    )
    p.add_argument("--tune", action="store_true", help="run the tuning grid on the tuning seeds")
    p.add_argument("--tuned", help="tuning.json whose chosen settings override the presets")
    p.set_defaults(func=_pendulum_study)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except ValueError as err:
        print(f"smppi-gym: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
