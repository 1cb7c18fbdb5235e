"""Argument checks of the kart envs: each names its field and the value it expects.

Wrong types raise ``TypeError`` (a string where a bool or a number is meant, a bool where a number
is meant); right types with bad values raise ``ValueError``.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from typing import Any

import numpy as np

OBSERVATION_MODES = ("paper", "track", "full", "paper_mu", "track_history")
OFF_TRACK_MODES = ("reset", "terminate")


def check_choice(name: str, value: Any, valid: Sequence[str]) -> None:
    """``ValueError`` naming the valid choices unless ``value`` is one of them (``TypeError``
    if it is not a string)."""
    if not isinstance(value, str):
        raise TypeError(
            f"{name} must be a string, one of {', '.join(map(repr, valid))}; got {value!r}"
        )
    if value not in valid:
        raise ValueError(f"{name} must be one of {', '.join(map(repr, valid))}; got {value!r}")


def check_bool(name: str, value: Any) -> bool:
    """``value`` as a bool; ``TypeError`` unless it is a ``bool`` or ``np.bool_`` (so that the
    string ``"false"`` is not read as True)."""
    if not isinstance(value, bool | np.bool_):
        raise TypeError(f"{name} must be a bool (True or False), got {value!r}")
    return bool(value)


def check_real(name: str, value: Any) -> float:
    """``value`` as a float; ``TypeError`` unless it is a real number (not a bool or string),
    ``ValueError`` unless it is finite."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise ValueError(f"{name} must be finite, got {out}")
    return out


def check_count(name: str, value: Any, minimum: int = 1) -> int:
    """``value`` as an int; ``TypeError`` unless it is an integer (not a bool), ``ValueError``
    below ``minimum``."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        raise TypeError(f"{name} must be an integer >= {minimum}, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def check_episode_options(
    observation: Any, off_track: Any, n_laps: Any, start_noise: Any, normalize_actions: Any
) -> None:
    """The constructor checks the single and the vector env share, each naming its field."""
    check_choice("observation", observation, OBSERVATION_MODES)
    check_choice("off_track", off_track, OFF_TRACK_MODES)
    check_count("n_laps", n_laps)
    if check_real("start_noise", start_noise) < 0.0:
        raise ValueError(f"start_noise must be finite and >= 0, got {start_noise}")
    check_bool("normalize_actions", normalize_actions)
