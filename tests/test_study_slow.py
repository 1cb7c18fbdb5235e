"""Long runs of the pendulum study; ``pytest -m slow`` runs them."""

import csv

import pytest

from smppi_gym.presets import load_env_preset
from smppi_gym.runner.backends import Execution
from smppi_gym.studies.pendulum import REQUIRED_METHODS, run_study


@pytest.mark.slow
def test_full_length_episodes_with_the_analytic_model_swing_up(tmp_path):
    """Control run: with the true dynamics every required method stabilises from rest."""
    preset = load_env_preset("pendulum_swingup")
    preset = type(preset)(**{**preset.__dict__, "reset_options": ({"theta_dot": 0.0},)})
    run_study(
        preset,
        tmp_path,
        methods=REQUIRED_METHODS,
        models=["analytic"],
        seeds=[0],
        execution=Execution(workers=2),
    )
    rows = list(csv.DictReader((tmp_path / "episodes.csv").open()))
    assert len(rows) == len(REQUIRED_METHODS)
    assert all(r["success"] == "True" for r in rows), [(r["method"], r["success"]) for r in rows]


@pytest.mark.slow
def test_quick_study_produces_every_output(tmp_path):
    preset = load_env_preset("pendulum_swingup")
    # 700 steps: success needs 300 upright steps, so a run must be up by step 400 (the untuned
    # SMPPI of the preset takes ~230-290 steps since the wind-up fix, ~180 before it).
    results = run_study(preset, tmp_path, methods=["mppi", "smppi"], seeds=[0], steps=700)
    assert len(results) == 14
    assert (tmp_path / "pendulum_costs_online_mlp.png").stat().st_size > 10_000
    assert any(r.success for r in results if r.method == "smppi")
