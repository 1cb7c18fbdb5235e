"""The columns that say which run a results row comes from, read from the episode's spec.

Every study CSV row carries them, so that a row read on its own (or a table generated from it)
names its scenario, the model weights it planned or acted with, the cost's track margin (where
the env's cost has one) and the tuning it ran under, whatever the file is called:

- ``scenario``: the env preset the episode ran (``envs/<scenario>.toml``);
- ``weights``: the shipped weights' stem (a learned vehicle model, e.g. ``vehicle_mlp_mu``, or an
  RL policy); ``none`` for a model without weights (the oracle twin, an
  analytic model, the MLP learned online from scratch) or an agent without one;
- ``track_margin_m``: the cost's track margin in m, as the env's suite reads it; empty where
  no such cost plans;
- ``tuning``: ``preset`` (the agent presets' settings), ``grid`` (a tuning-grid episode) or the
  tuning file whose chosen settings the run applied, as it was given to ``--tuned``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from smppi_gym.runner.specs import EpisodeSpec, agent_table
from smppi_gym.suites import find_suite

PROVENANCE_COLUMNS = ("scenario", "weights", "track_margin_m", "tuning")
PRESET_TUNING = "preset"
GRID_TUNING = "grid"


def tuning_label(tuned: str | Path | None) -> str:
    """The ``tuning`` column of a run given ``tuned`` (a tuning file, or ``None`` for the
    presets' settings)."""
    return PRESET_TUNING if tuned is None else str(tuned)


def _weights(table: Mapping[str, Any]) -> str:
    if "policy" in table:
        return Path(str(table["policy"])).stem
    weights = dict(table.get("model_options", {})).get("weights")
    return Path(str(weights)).stem if weights else "none"


def provenance(spec: EpisodeSpec, scenario: str, tuning: str) -> dict[str, Any]:
    """The :data:`PROVENANCE_COLUMNS` of one episode: ``scenario`` (the env preset's name) and
    ``tuning`` (:func:`tuning_label`) as the run had them; weights and track margin from the
    resolved agent table the episode ran (its preset plus the spec's ``table_updates``), as the
    env's suite reads them (:attr:`smppi_gym.suites.base.Suite.provenance`)."""
    table = agent_table(spec)
    columns: dict[str, Any] = {
        "scenario": scenario,
        "weights": _weights(table),
        "track_margin_m": "",
        "tuning": tuning,
    }
    suite = find_suite(spec.env_id)
    if suite is not None and suite.provenance is not None:
        columns.update(suite.provenance(table))
    return columns


def load_tuned(path: str | Path, command: str) -> dict[str, dict[str, Any]]:
    """The ``method (or model/method) -> config overrides`` of the ``tuning.json`` that
    ``command --tune`` wrote (``{"chosen": {key: {"overrides": {...}}}}``); ``ValueError``
    naming ``--tuned``, the file and what is wrong for a missing or malformed file."""
    try:
        chosen = json.loads(Path(path).read_text())["chosen"]
        return {key: dict(c["overrides"]) for key, c in chosen.items()}
    except (OSError, KeyError, TypeError, AttributeError, ValueError) as err:
        raise ValueError(f"--tuned {path}: not a {command} tuning.json ({err!r})") from err
