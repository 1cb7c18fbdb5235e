"""The columns that say which run a results row comes from, read from the episode's spec.

Every study CSV row carries them, so that a row read on its own (or a table generated from it)
names its scenario, the model weights it planned or acted with, the kart cost's track margin and
the tuning it ran under, whatever the file is called:

- ``scenario``: the env preset the episode ran (``envs/<scenario>.toml``, e.g. ``kart_study``
  for the validation friction, ``kart_study_appendix``, ``kart_tuning``, ``pendulum_swingup``);
- ``weights``: the shipped weights' stem (a learned vehicle model, e.g. ``vehicle_mlp_mu``, or an
  RL policy, e.g. ``kart_track_sac``); ``none`` for a model without weights (the oracle twin, an
  analytic model, the MLP learned online from scratch) or an agent without one;
- ``track_margin_m``: the kart cost's ``track_margin`` in m (0 is the paper's binary edge);
  empty where no kart cost plans (the pendulum, SAC, the reference driver);
- ``tuning``: ``preset`` (the agent presets' settings), ``grid`` (a tuning-grid episode) or the
  tuning file whose chosen settings the run applied, as it was given to ``--tuned``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from smppi_gym.runner.specs import EpisodeSpec, agent_table

PROVENANCE_COLUMNS = ("scenario", "weights", "track_margin_m", "tuning")
PRESET_TUNING = "preset"
GRID_TUNING = "grid"
KART_DEFAULT_WEIGHTS = "vehicle_mlp"
"""The stem of the learned vehicle model an MPC agent plans with when no weights are named."""


def tuning_label(tuned: str | Path | None) -> str:
    """The ``tuning`` column of a run given ``tuned`` (a tuning file, or ``None`` for the
    presets' settings)."""
    return PRESET_TUNING if tuned is None else str(tuned)


def _weights(table: Mapping[str, Any]) -> str:
    if "policy" in table:
        return Path(str(table["policy"])).stem
    if table.get("model") == "learned":
        weights = dict(table.get("model_options", {})).get("weights")
        return Path(str(weights)).stem if weights else KART_DEFAULT_WEIGHTS
    return "none"


def _track_margin(table: Mapping[str, Any], env_id: str) -> float | str:
    if not env_id.endswith("KartTrack-v0") or table.get("model") not in ("learned", "oracle"):
        return ""
    return float(dict(table.get("cost", {})).get("track_margin", 0.0))


def provenance(spec: EpisodeSpec, scenario: str, tuning: str) -> dict[str, Any]:
    """The :data:`PROVENANCE_COLUMNS` of one episode: ``scenario`` (the env preset's name) and
    ``tuning`` (:func:`tuning_label`) as the study ran them; weights and track margin from the
    resolved agent table the episode ran (its preset plus the spec's ``table_updates``)."""
    table = agent_table(spec)
    return {
        "scenario": scenario,
        "weights": _weights(table),
        "track_margin_m": _track_margin(table, spec.env_id),
        "tuning": tuning,
    }


def load_tuned(path: str | Path, command: str) -> dict[str, dict[str, Any]]:
    """The ``method (or model/method) -> config overrides`` of the ``tuning.json`` that
    ``command --tune`` wrote (``{"chosen": {key: {"overrides": {...}}}}``); ``ValueError``
    naming ``--tuned``, the file and what is wrong for a missing or malformed file."""
    try:
        chosen = json.loads(Path(path).read_text())["chosen"]
        return {key: dict(c["overrides"]) for key, c in chosen.items()}
    except (OSError, KeyError, TypeError, AttributeError, ValueError) as err:
        raise ValueError(f"--tuned {path}: not a {command} tuning.json ({err!r})") from err
