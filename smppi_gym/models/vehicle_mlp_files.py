"""Files of the learned vehicle model: ``<name>.pt`` holds the ``state_dict`` (loaded with
``weights_only=True``) and ``<name>.json`` the metadata (h, sizes, normalisation, data and plant
hashes, error table, and ``weights_sha256``, the sha256 of the ``.pt`` file's bytes: see
:mod:`smppi_gym.weight_files`).
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import torch

from smppi_gym.models.vehicle_mlp import ACTION_DIM, STATE_DIM, VehicleMLP
from smppi_gym.weight_files import (
    check_finite_tensors,
    file_sha256,
    read_json_object,
    verify_sha256,
)

FORMAT_VERSION = 1
NORMALISATION_BUFFERS = ("input_mean", "input_std", "output_mean", "output_std")
_COUNT_FIELDS = ("history", "state_dim", "action_dim")
_STD_BUFFERS = ("input_std", "output_std")


@dataclass(frozen=True)
class ModelMetadata:
    """What travels with the weights.

    ``weights_sha256`` is the sha256 of the ``.pt`` file's bytes; :func:`save_model` fills it in
    and :func:`load_model` checks it (``None``: an older save, loaded with a warning).
    ``friction_input``: the net reads the step's road friction (the friction-aware variant; files
    without the key are friction-blind). Bad field values raise ``ValueError``/``TypeError``
    naming the field.
    """

    history: int
    state_dim: int
    action_dim: int
    dt: float
    plant_hash: str
    data_hash: str
    errors: dict[str, Any]
    training: dict[str, Any]
    format_version: int = FORMAT_VERSION
    weights_sha256: str | None = None
    friction_input: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.friction_input, bool):
            raise TypeError(f"friction_input must be true or false, got {self.friction_input!r}")
        for key in _COUNT_FIELDS:
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int):
                raise TypeError(f"{key} must be an integer >= 1, got {value!r}")
            if value < 1:
                raise ValueError(f"{key} must be an integer >= 1, got {value!r}")
        if isinstance(self.dt, bool) or not isinstance(self.dt, (int, float)):
            raise TypeError(f"dt must be a number > 0 (s), got {self.dt!r}")
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be finite and > 0 (s), got {self.dt!r}")
        if self.format_version != FORMAT_VERSION:
            raise ValueError(
                f"format_version must be {FORMAT_VERSION}, got {self.format_version!r}"
            )
        for key in ("plant_hash", "data_hash"):
            if not isinstance(getattr(self, key), str):
                raise TypeError(f"{key} must be a string, got {getattr(self, key)!r}")
        for key in ("errors", "training"):
            if not isinstance(getattr(self, key), dict):
                raise TypeError(f"{key} must be a JSON object, got {getattr(self, key)!r}")
        if self.weights_sha256 is not None and not isinstance(self.weights_sha256, str):
            raise TypeError(f"weights_sha256 must be a string, got {self.weights_sha256!r}")


def check_weights(state: dict[str, torch.Tensor], path: Path) -> None:
    """``ValueError`` naming ``path`` and the tensor for non-finite weights or normalisation, or
    a normalisation std that is not > 0 (the inputs are divided by it)."""
    check_finite_tensors(state, path)
    for key in _STD_BUFFERS:
        std = state.get(key)
        if std is not None and not bool((std > 0).all()):
            index = int(torch.nonzero(std <= 0)[0, 0])
            raise ValueError(
                f"{path}: normalisation {key} must be > 0, got {float(std[index])} at index {index}"
            )


def save_model(net: VehicleMLP, path: str | Path, metadata: ModelMetadata) -> tuple[Path, Path]:
    """Write ``path`` (.pt weights, normalisation included) and its ``.json`` metadata, with the
    sha256 of the written ``.pt`` as ``weights_sha256``; weights that :func:`load_model` would
    refuse (non-finite, std <= 0) raise ``ValueError`` and nothing is written."""
    path = Path(path).with_suffix(".pt")
    if metadata.friction_input != net.friction:
        raise ValueError(
            f"{path}: metadata friction_input={metadata.friction_input} but the net has "
            f"friction={net.friction}"
        )
    state = {k: v.detach().cpu() for k, v in net.state_dict().items()}
    check_weights(state, path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(state, path)
    meta_path = path.with_suffix(".json")
    meta = asdict(replace(metadata, weights_sha256=file_sha256(path)))
    meta["normalisation"] = {k: state[k].tolist() for k in NORMALISATION_BUFFERS}
    meta_path.write_text(json.dumps(meta, indent=2))
    return path, meta_path


def read_metadata(meta_path: Path) -> ModelMetadata:
    """The :class:`ModelMetadata` in ``meta_path``; ``ValueError`` naming the file and the key."""
    raw = read_json_object(meta_path, "model metadata")
    raw.pop("normalisation", None)  # a copy of the .pt's buffers, for readers of the JSON
    try:
        return ModelMetadata(**raw)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{meta_path}: corrupt model metadata ({err})") from err


def load_model(
    path: str | Path,
    *,
    history: int | None = None,
    state_dim: int = STATE_DIM,
    action_dim: int = ACTION_DIM,
    plant_hash: str | None = None,
    friction_input: bool | None = None,
) -> tuple[VehicleMLP, ModelMetadata]:
    """Load weights and metadata, checking them against what the caller expects.

    Raises ValueError naming the file for a missing, corrupt or mismatched file: metadata that is
    not a JSON object of valid fields, weights whose sha256 differs from the metadata's
    ``weights_sha256``, non-finite weights, a normalisation std <= 0. Warns (naming the file)
    when the metadata has no ``weights_sha256`` (an older save: loaded, not checked) and when
    ``plant_hash`` differs from the one the model was trained on. ``friction_input``: ``None``
    takes either kind, a bool requires that one. Weights whose first layer takes another number
    of inputs than the metadata's h and friction input imply are refused, naming both sizes.
    """
    path = Path(path).with_suffix(".pt")
    meta_path = path.with_suffix(".json")
    for p in (path, meta_path):
        if not p.is_file():
            raise ValueError(f"{p}: model file not found")
    meta = read_metadata(meta_path)
    expected = {
        "history": history,
        "state_dim": state_dim,
        "action_dim": action_dim,
        "friction_input": friction_input,
    }
    for key, want in expected.items():
        if want is not None and getattr(meta, key) != want:
            raise ValueError(f"{path}: model has {key}={getattr(meta, key)}, expected {key}={want}")
    verify_sha256(path, asdict(meta), meta_path)
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises several types for a damaged archive
        raise ValueError(f"{path}: corrupt model weights ({type(err).__name__}: {err})") from err
    if not isinstance(state, dict):
        raise ValueError(f"{path}: corrupt model weights (not a state_dict)")
    net = VehicleMLP(meta.history, meta.state_dim, meta.action_dim, meta.friction_input)
    first = state.get("net.0.weight")
    if isinstance(first, torch.Tensor) and first.ndim == 2 and first.shape[1] != net.input_size:
        raise ValueError(
            f"{path}: the weights take {first.shape[1]} inputs, but the metadata "
            f"(h={meta.history}, friction_input={meta.friction_input}) means "
            f"{net.input_size} ({meta.state_dim + meta.action_dim} per pair"
            f"{' + mu' if meta.friction_input else ''})"
        )
    try:
        net.load_state_dict(state)
    except (RuntimeError, TypeError, AttributeError) as err:
        raise ValueError(f"{path}: weights do not match h={meta.history} ({err})") from err
    check_weights(state, path)
    if plant_hash is not None and plant_hash != meta.plant_hash:
        warnings.warn(
            f"{path}: trained on plant {meta.plant_hash}, this plant is {plant_hash}",
            stacklevel=2,
        )
    net.eval()
    return net, meta
