"""``smppi-gym compare``: agents on the same seeded episodes of an env preset."""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from typing import Any

from smppi_gym.cli.arguments import (
    BACKEND_HELP,
    add_trusted_flag,
    failed_status,
    nonneg_int,
    positive_int,
    shipped,
)


def _compare(args: argparse.Namespace) -> int:
    from smppi_gym import compare

    start = time.perf_counter()
    with warnings.catch_warnings():  # printed below as WARNING lines instead
        warnings.simplefilter("ignore", compare.NonFiniteCommandsWarning)
        result = compare.run_comparison(
            args.env_preset,
            args.agents,
            args.out,
            workers=args.workers,
            backend=args.backend,
            address=args.address,
            steps=args.steps,
            seeds=args.seeds,
            figures=not args.no_figures,
            trusted=args.trusted,
        )
    print(result.table)
    wrote = [*result.outputs, "summary.json", "table.md"]
    print(
        f"wrote {', '.join(f'{args.out}/{n}' for n in wrote)} in "
        f"{time.perf_counter() - start:.0f} s ({result.ran} episodes run, {result.skipped} "
        f"already on disk, {len(result.failures)} failed)"
        + (f"; removed the earlier run's {', '.join(result.removed)}" if result.removed else "")
    )
    for line in result.warnings:
        print(f"WARNING: {line}", file=sys.stderr)
    return failed_status(result.failures)


def add_compare(sub: Any) -> None:
    c = sub.add_parser(
        "compare",
        help="every agent on the same seeded episodes of an env preset: table, CSV, figures",
        description=(
            "Compare agents on the same seeded episodes. With no arguments: the short pendulum "
            "comparison (MPPI, SMPPI, SAC; 3 initial velocities, 1 seed, 1000 steps). Finished "
            "episodes are kept in OUT/episodes/ and skipped when the command is rerun."
        ),
    )
    c.add_argument(
        "--env-preset",
        default="pendulum_compare",
        help=f"env preset or .toml path ({shipped('envs')})",
    )
    c.add_argument(
        "--agents",
        nargs="+",
        help=f"agent presets or paths (default: the env suite's agents; {shipped('agents')})",
    )
    c.add_argument("--out", default="runs/compare", help="output folder")
    c.add_argument(
        "--workers", type=positive_int, default=2, help="parallel workers (one torch thread)"
    )
    c.add_argument("--backend", default="local", choices=["local", "ray"], help=BACKEND_HELP)
    c.add_argument("--address", help="Ray cluster address (default: start a local instance)")
    c.add_argument("--steps", type=positive_int, help="override the preset's steps per episode")
    c.add_argument("--seeds", nargs="+", type=nonneg_int, help="override the preset's seeds")
    c.add_argument("--no-figures", action="store_true", help="skip the figures")
    add_trusted_flag(c)
    c.set_defaults(func=_compare)
