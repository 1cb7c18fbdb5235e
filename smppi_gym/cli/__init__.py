"""The ``smppi-gym`` command line: the parser of every subcommand and :func:`main`, which runs
one and turns its outcome into an exit status. Each subcommand's flags and handler live in the
module of its group; a handler imports what it runs only when called, so ``--help`` stays fast."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from contextlib import nullcontext

from smppi_gym.cli.arguments import HelpFormatter, Parser, check_args
from smppi_gym.cli.compare import add_compare
from smppi_gym.cli.rl_training import add_train_rl
from smppi_gym.cli.studies import add_kart_study, add_pendulum_study
from smppi_gym.cli.vehicle_model import (
    add_collect_data,
    add_dagger,
    add_model_errors,
    add_train_model,
)

RESUMABLE = ("compare", "pendulum-study", "kart-study")
"""Subcommands that keep each finished episode on disk, so a rerun resumes."""


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="smppi-gym",
        description="MPPI, smoothing baselines and SMPPI on gymnasium envs.",
        formatter_class=HelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True)
    add_pendulum_study(sub)
    add_kart_study(sub)
    add_train_rl(sub)
    add_compare(sub)
    add_collect_data(sub)
    add_train_model(sub)
    add_dagger(sub)
    add_model_errors(sub)
    for command in sub.choices.values():  # add_parser does not pass the formatter on
        command.formatter_class = HelpFormatter
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Exit status: 0 done; 1 episodes (or a training run) failed, the outputs describe what
    finished; 2 bad input, nothing ran (a bad argument or preset, ``--out`` in use by another
    run or holding another run's episodes); 130 interrupted."""
    from smppi_gym.runner.outputs import EpisodesFailed, locked

    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        check_args(parser, args)
    except SystemExit as stop:  # a bad argument (2, one line) or --help (0)
        return stop.code if isinstance(stop.code, int) else 2
    out = getattr(args, "out", None)
    try:
        with locked(out) if out is not None else nullcontext():  # one run per --out
            return int(args.func(args))
    except (ValueError, TypeError) as err:  # bad input: the message names the file and the key
        print(f"smppi-gym: error: {err}", file=sys.stderr)
        return 2
    except EpisodesFailed as err:
        print(f"smppi-gym: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        # Runner episodes are on disk as each finishes (one file each): a rerun resumes.
        kept = f"; finished episodes are kept in {args.out}" if args.command in RESUMABLE else ""
        print(f"smppi-gym: interrupted{kept}", file=sys.stderr)
        return 130
