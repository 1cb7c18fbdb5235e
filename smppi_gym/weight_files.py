"""Checks shared by the loaders of weight files: the learned vehicle model and the SB3 policies.

Each weight file ``<name>.pt`` has a JSON metadata file ``<name>.json`` beside it. The metadata
stores ``weights_sha256``, the sha256 of the weight file's bytes, written when the file is saved
and checked before the file is unpickled. The hash is of the file bytes, not of the tensors,
because (a) it can be checked before anything is unpickled, which matters for SB3 policy files
whose pickle also holds constructor arguments, (b) it covers every byte of the file (the
constructor arguments and the zip records too, not only the tensors), and (c) anyone can check it
with ``sha256sum``. The price: re-saving the same tensors (another torch version) changes the
hash, so a re-saved file needs its metadata rewritten too, which the savers do.

A metadata file without ``weights_sha256`` (saved before hashes were stored) still loads, with a
``UserWarning`` naming the file: corruption cannot be detected there, only non-finite values.

What a file holds is read from its zip members, never from its name (:func:`archive_kind`): a
``torch.save`` file (every shipped weights and policy file) holds ``<name>/data.pkl``; a full
stable-baselines3 model (``model.save``) holds ``data`` and ``policy.pth``, and SB3 unpickles its
``data`` with cloudpickle, which runs any code in it, whatever the file is called. A matching
hash says the bytes are the ones the metadata names, not that they are safe.
"""

from __future__ import annotations

import hashlib
import json
import re
import warnings
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

HASH_KEY = "weights_sha256"
_SHA256_HEX = re.compile(r"[0-9a-f]{64}")
TORCH_ARCHIVE = "torch"
SB3_MODEL_ARCHIVE = "sb3-model"
SB3_MODEL_MEMBERS = frozenset({"data", "policy.pth"})
"""The members that make a zip a full stable-baselines3 model archive (``model.save``)."""


def archive_kind(path: str | Path) -> str:
    """What the zip ``path`` holds, from its members: :data:`SB3_MODEL_ARCHIVE` (``data`` and
    ``policy.pth``: SB3's loader unpickles it with cloudpickle, so it is code) or
    :data:`TORCH_ARCHIVE` (``<name>/data.pkl``: ``torch.load(weights_only=True)`` reads it
    without running code). ``ValueError`` naming the file for anything else."""
    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
    except (zipfile.BadZipFile, OSError) as err:
        raise ValueError(f"{path}: not a zip archive ({err})") from err
    if SB3_MODEL_MEMBERS <= names:
        return SB3_MODEL_ARCHIVE
    if any(n.rpartition("/")[2] == "data.pkl" for n in names):
        return TORCH_ARCHIVE
    raise ValueError(
        f"{path}: neither a torch file (a zip holding <name>/data.pkl) nor a stable-baselines3 "
        "model archive (a zip holding data and policy.pth)"
    )


def file_sha256(path: str | Path) -> str:
    """The sha256 of the file's bytes, as 64 lower-case hex digits."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def read_json_object(path: Path, what: str) -> dict[str, Any]:
    """The JSON object in ``path``; ``ValueError`` naming the file for non-UTF-8 bytes, invalid
    JSON or a JSON value that is not an object. ``what`` names the file's role in messages."""
    try:
        raw = json.loads(path.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as err:
        raise ValueError(f"{path}: corrupt {what}: not UTF-8 text ({err})") from err
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: corrupt {what}: not valid JSON ({err})") from err
    if not isinstance(raw, dict):
        raise ValueError(f"{path}: corrupt {what}: must be a JSON object, got {type(raw).__name__}")
    return raw


def verify_sha256(weights_path: Path, meta: Mapping[str, Any], meta_path: Path) -> None:
    """Check ``weights_path`` against ``meta[HASH_KEY]``: ``ValueError`` naming the file when the
    bytes differ; a ``UserWarning`` when the metadata has no hash (an older save)."""
    expected = meta.get(HASH_KEY)
    if expected is None:
        warnings.warn(
            f"{meta_path}: no {HASH_KEY}, so {weights_path} cannot be checked for corruption "
            "(saved before hashes were stored); save it again to add one",
            UserWarning,
            stacklevel=3,
        )
        return
    if not isinstance(expected, str) or not _SHA256_HEX.fullmatch(expected):
        raise ValueError(
            f"{meta_path}: {HASH_KEY} must be 64 lower-case hex digits, got {expected!r}"
        )
    actual = file_sha256(weights_path)
    if actual != expected:
        raise ValueError(
            f"{weights_path}: corrupt or changed weights: its sha256 {actual} differs from "
            f"{HASH_KEY} {expected} in {meta_path}"
        )


def check_finite_tensors(tensors: Mapping[str, Any], path: Path) -> None:
    """``ValueError`` naming the file and the tensor when a floating tensor in ``tensors`` has a
    NaN or an infinity (a model with one predicts non-finite values everywhere)."""
    for name, value in tensors.items():
        if isinstance(value, torch.Tensor) and value.is_floating_point():
            if not bool(torch.isfinite(value).all()):
                bad = int((~torch.isfinite(value)).sum())
                raise ValueError(
                    f"{path}: tensor {name!r} has {bad} non-finite value(s) of {value.numel()}"
                )
