"""``scripts/friction_trace.py``: a recorded estimated-friction episode replays through a fresh
estimator to the recorded estimate bit for bit, and other settings are scored on the same drive."""

import importlib.util
import json
import sys
from pathlib import Path

import pytest

from smppi_gym.runner.episodes import run_spec, save_episode
from smppi_gym.studies import kart as study

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location(
    "friction_trace", ROOT / "scripts" / "friction_trace.py"
)
assert _spec and _spec.loader
trace = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(trace)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Estimated SMPPI, small, 200 steps of the tuning friction from a standing start (into C1)."""
    size = study.StudySize(laps=1, num_samples=32, horizon=8, tuning_steps=200)
    tuning = study.study_preset("validation", size, tuning=True)
    (spec,) = [
        s
        for s in study.make_specs(tuning, ["smppi_estimated"], ["learned"], "validation", size)
        if s.seed == tuning.seeds[0]
    ]
    return save_episode(tmp_path_factory.mktemp("episodes"), run_spec(spec))


def run(monkeypatch, capsys, *args):
    monkeypatch.setattr(sys, "argv", ["friction_trace.py", *map(str, args)])
    trace.main()
    return [json.loads(line) for line in capsys.readouterr().out.splitlines()]


def test_the_replay_reproduces_the_recorded_estimate(recorded, monkeypatch, capsys):
    lines = run(monkeypatch, capsys, recorded, "--steps", 0, 199)
    summary = lines[-1]
    assert summary["event"] == "summary" and summary["steps"] == 200
    assert summary["same_as_recorded"] and summary["first_difference_step"] is None
    assert summary["misses_replayed"] == summary["misses_recorded"]
    windows = [line for line in lines if line["event"] == "window"]
    assert windows, "no window had informative transitions in 200 steps"
    # (a lower end capped by little used grip may lie below the bank: it refutes nothing)
    bad = [w for w in windows if not (w["lo"] <= w["best"] <= w["hi"] <= 1.0 and w["best"] >= 0.3)]
    assert not bad, json.dumps(bad)


def test_other_settings_give_another_estimate_on_the_same_drive(recorded, monkeypatch, capsys):
    (summary,) = [
        line
        for line in run(monkeypatch, capsys, recorded, "--config", '{"prior": 0.5}')
        if line["event"] == "summary"
    ]
    assert summary["config"] == {"prior": 0.5}
    assert not summary["same_as_recorded"]
    assert summary["first_difference_step"] == 0  # the prior is what the map reads at the start


def test_an_unknown_setting_is_refused_by_name(recorded, monkeypatch, capsys):
    with pytest.raises(SystemExit, match="unknown fields \\['priro'\\]"):
        run(monkeypatch, capsys, recorded, "--config", '{"priro": 0.5}')
