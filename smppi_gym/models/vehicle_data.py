"""The vehicle-model dataset format: trajectory segments and their compressed files.

Each trajectory is a *segment*: states ``(N + 1, 3)`` [v_x, v_y, r], actions ``(N, 2)``
[steering-wheel angle, desired speed] and poses ``(N + 1, 3)`` [X, Y, psi]. A dataset file is a
compressed numpy archive with the segments concatenated, their boundaries, and per-segment
metadata (mu, manoeuvre, direction, seed), plus file metadata (the plant hash, the collection
seed). :mod:`smppi_gym.studies.vehicle_data` collects them on the plant.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np


@dataclass
class Segment:
    """One uninterrupted trajectory (see the module docstring for the shapes)."""

    states: np.ndarray
    actions: np.ndarray
    poses: np.ndarray
    meta: dict[str, Any]


def save_segments(path: str | Path, segments: Sequence[Segment], **metadata: Any) -> Path:
    """Write segments to a compressed ``.npz`` (atomically); ``metadata`` is stored as JSON."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lengths = np.array([len(s.actions) for s in segments])
    payload = {
        "states": np.concatenate([s.states for s in segments]),
        "poses": np.concatenate([s.poses for s in segments]),
        "actions": np.concatenate([s.actions for s in segments]),
        "lengths": lengths,
        "segment_meta": np.array(json.dumps([s.meta for s in segments])),
        "metadata": np.array(json.dumps(metadata)),
    }
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(tmp, **payload)  # type: ignore[arg-type]
    tmp.replace(path)
    return path


def load_segments(path: str | Path) -> tuple[list[Segment], dict[str, Any]]:
    """Read a file written by :func:`save_segments`; returns the segments and the metadata."""
    path = Path(path)
    try:
        with np.load(path) as data:
            lengths = data["lengths"]
            states, poses, actions = data["states"], data["poses"], data["actions"]
            metas = json.loads(str(data["segment_meta"]))
            metadata = json.loads(str(data["metadata"]))
    except (OSError, KeyError, ValueError) as err:
        raise ValueError(f"{path}: not a vehicle dataset ({err})") from err
    segments, a, s = [], 0, 0
    for n, meta in zip(lengths, metas, strict=True):
        segments.append(
            Segment(states[s : s + n + 1], actions[a : a + n], poses[s : s + n + 1], meta)
        )
        a += n
        s += n + 1
    return segments, metadata
