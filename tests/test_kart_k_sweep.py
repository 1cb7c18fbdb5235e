"""The K sweep's episode runner (benchmarks/kart_k_sweep.py) and its generated tables."""

from __future__ import annotations

import importlib.util
import json
import math
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _load(name: str, path: Path):  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def sweep():  # type: ignore[no-untyped-def]
    return _load("kart_k_sweep", ROOT / "benchmarks" / "kart_k_sweep.py")


def test_an_episode_row_is_complete_and_reproducible(sweep, tmp_path):  # type: ignore[no-untyped-def]
    kwargs = {"laps": 1, "steps": 12, "margin": 1.0}
    first = sweep.run_episode("smppi", 16, 5, 3, **kwargs)
    again = sweep.run_episode("smppi", 16, 5, 3, **kwargs)
    assert set(first) == set(sweep.COLUMNS)
    assert (first["num_samples"], first["horizon"], first["steps"]) == (16, 5, 12)
    assert first["laps"] == 0 and first["resets"] == 0  # 1.2 s from a standing start
    assert first["lap_time_mean_s"] is None and json.loads(first["lap_times_s"]) == []
    assert 0.0 < first["act_p50_ms"] <= first["act_p99_ms"] <= first["act_max_ms"]
    # The same seed drives the same actions, whatever the act times were.
    assert (again["da_steer_rad"], again["da_speed_mps"]) == (
        first["da_steer_rad"],
        first["da_speed_mps"],
    )
    assert first["da_steer_rad"] > 0.0
    other = sweep.run_episode("smppi", 16, 5, 4, **kwargs)
    assert other["da_steer_rad"] != first["da_steer_rad"]
    path = tmp_path / "sweep.csv"
    sweep.write_csv([first], path)
    header, line = path.read_text().splitlines()
    assert header.split(",") == list(sweep.COLUMNS)
    assert "nan" in line.split(",")  # no lap: the lap time is NaN, not "None"


def test_the_sentence_names_the_smallest_clean_k(monkeypatch):  # type: ignore[no-untyped-def]
    tables = _load("make_tables", ROOT / "scripts" / "make_tables.py")

    def row(method: str, k: int, seed: int, resets: int, laps: int = 2) -> dict[str, str]:
        return {
            "method": method,
            "num_samples": str(k),
            "horizon": "40",
            "seed": str(seed),
            "resets": str(resets),
            "laps": str(laps),
            "laps_asked": "2",
            "act_p50_ms": str(k / 100),
            "act_p99_ms": str(k / 50),
            "lap_times_s": "[95.0, 93.0]" if laps == 2 else "[]",
            "da_steer_rad": "0.1",
            "da_speed_mps": "0.2",
        }

    rows = [
        row("mppi", 500, 0, 0),
        row("mppi", 500, 1, 1),  # one seed resets: not clean
        row("mppi", 2000, 0, 0),
        row("mppi", 2000, 1, 0),
        row("smppi", 500, 0, 0, laps=1),  # no reset but not both laps: not clean
        row("smppi", 500, 1, 0),
    ]
    monkeypatch.setattr(tables, "read_csv", lambda path: rows)
    sentence = tables.kart_k_sweep_sentence()
    assert "MPPI from K = 2000 (20.0 ms per act, p50)" in sentence
    assert "SMPPI at no K tried" in sentence
    assert "2 seeds" in sentence
    table = tables.kart_k_sweep()
    assert "| MPPI | 2000 | 40 | 2 / 2 | 0 / 0 | 94.0 |" in table
    assert not math.isnan(float(table.splitlines()[2].split("|")[6]))


def test_the_estimated_sweep_runs_the_estimated_presets_on_the_tuning_road(sweep):  # type: ignore[no-untyped-def]
    row = sweep.run_episode("mppi", 16, 5, 0, laps=1, steps=8, margin=1.0, friction="estimated")
    assert (row["preset"], row["scenario"], row["steps"]) == ("mppi_estimated", "tuning", 8)
    presets, road = sweep.FRICTION["true"]
    assert road == "validation" and set(presets.values()) == {"mppi_mu", "smppi_mu"}
