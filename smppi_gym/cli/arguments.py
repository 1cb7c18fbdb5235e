"""What every ``smppi-gym`` subcommand's parser shares: the one-line error, the argparse types,
the help formatter, the shipped-preset listing, ``--trusted`` and the checks after parsing."""

from __future__ import annotations

import argparse
import functools
import sys
from collections.abc import Mapping, Sequence
from typing import Any, NoReturn

DISTINCT = ("seeds", "tuning_seeds", "history")
"""List options whose values must be distinct (a repeated seed would run one episode twice)."""
FILE_OUT = ("train-rl",)
"""Subcommands whose ``--out`` is a file (the others' is a folder)."""


class Parser(argparse.ArgumentParser):
    """Bad arguments: one line naming the flag and what it accepts, exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


def _number(text: str, kind: type, low: float, strict: bool) -> Any:
    """``text`` as ``kind`` (int or float), finite, >= ``low`` (> with ``strict``)."""
    import math

    wanted = f"{'an integer' if kind is int else 'a number'} {'>' if strict else '>='} {low:g}"
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be {wanted}, got {text!r}") from None
    if not math.isfinite(value) or value < low or (strict and value == low):
        raise argparse.ArgumentTypeError(f"must be {wanted}, got {text!r}")
    return value


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    return int(_number(text, int, 1, False))


def nonneg_int(text: str) -> int:
    """argparse type: an integer >= 0 (seeds)."""
    return int(_number(text, int, 0, False))


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    return float(_number(text, float, 0, True))


def nonneg_float(text: str) -> float:
    """argparse type: a finite number >= 0."""
    return float(_number(text, float, 0, False))


def check_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """What argparse's types cannot see: repeated values of :data:`DISTINCT`, and an ``--out``
    that cannot be created or written (under a file, read-only); exits 2 naming the flag."""
    from smppi_gym.runner.outputs import check_output_path

    for dest in DISTINCT:
        values = getattr(args, dest, None)
        if not isinstance(values, list):  # unset, or a single value (dagger's --history)
            continue
        repeated = sorted({v for v in values if values.count(v) > 1})
        if repeated:
            flag = "--" + dest.replace("_", "-")
            parser.error(f"argument {flag}: each value at most once, got {repeated[0]} twice")
    if getattr(args, "out", None) is not None:
        try:
            check_output_path(args.out, is_file=args.command in FILE_OUT)
        except ValueError as err:
            parser.error(f"argument {err}")


def failed_status(failures: Sequence[Mapping[str, str]]) -> int:
    """Print one ``FAILED episode`` line per failure (stderr); the exit status: 1 if any."""
    for failure in failures:
        print(f"FAILED episode {failure['episode_id']}: {failure['error']}", file=sys.stderr)
    return 1 if failures else 0


BACKEND_HELP = "where episodes run: local worker processes, or ray (Ray tasks)"


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """``--help`` gives each option's default, except where there is none (``None``, a flag's
    ``False``) or the help text names it already."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if action.default is None or action.default is False or "default" in text:
            return text
        return super()._get_help_string(action)


@functools.cache
def shipped(kind: str) -> str:
    """The shipped presets of ``kind`` (``"envs"``, ``"agents"``) for help texts, read from the
    preset folders when the parser is built."""
    from smppi_gym.presets import preset_names

    return "shipped: " + ", ".join(preset_names(kind))


def add_trusted_flag(parser: Any) -> None:
    """``--trusted``, for the commands that build agents from presets."""
    parser.add_argument(
        "--trusted",
        action="store_true",
        help="allow agents that run code from their files: kind = 'python' presets and full "
        "stable-baselines3 model zips (see docs/security.md); only for files you trust",
    )
