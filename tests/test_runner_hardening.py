"""The comparison runner under failing agents, bad presets and killed runs (#11 items 2, 3, 5)."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from smppi_gym.cli import main
from smppi_gym.compare import NonFiniteCommandsWarning, run_comparison

ENV = """env_id = "smppi_gym/PendulumSwingUp-v0"
steps = {steps}
seeds = [0]
reset_options = [{{ theta_dot = 0.5 }}]
"""
NAN_MPC = """[default]
kind = "python"
label = "NaN model"
entry_point = "compare_helpers:make_nan_mpc"
"""
MPPI = """[default]
controller = "mppi"
label = "MPPI"
model = "analytic"
[default.config]
num_samples = 16
horizon = 5
action_low = -2.0
action_high = 2.0
"""


@pytest.fixture
def nan_setup(tmp_path: Path) -> tuple[Path, str, list[str]]:
    (tmp_path / "env.toml").write_text(ENV.format(steps=12))
    (tmp_path / "nan_mpc.toml").write_text(NAN_MPC)
    (tmp_path / "mppi_s.toml").write_text(MPPI)
    return (
        tmp_path,
        str(tmp_path / "env.toml"),
        [str(tmp_path / n) for n in ("nan_mpc.toml", "mppi_s.toml")],
    )


def test_a_model_that_returns_nan_is_counted_shown_and_warned_about(nan_setup):
    tmp, env, agents = nan_setup
    with pytest.warns(NonFiniteCommandsWarning, match="'nan_mpc': 12 of 12 commands"):
        res = run_comparison(env, agents, tmp / "out", workers=1, progress=False, figures=False)
    assert len(res.warnings) == 1 and "nan_mpc" in res.warnings[0]
    assert res.summary["warnings"] == res.warnings
    # what made it look perfect: zero actions throughout
    np.testing.assert_array_equal(
        np.load(tmp / "out" / "actions.npz")["nan_mpc__s0__o0/actions"], 0.0
    )
    rows = {r["agent"]: r for r in csv.DictReader((tmp / "out" / "episodes.csv").open())}
    assert rows["nan_mpc"]["nonfinite_commands"] == "12"
    assert rows["mppi_s"]["nonfinite_commands"] == "0"
    header, _, *lines = [
        [c.strip() for c in line.strip("|").split("|")] for line in res.table.splitlines()
    ]
    col = header.index("non-finite cmds")
    cells = {row[0]: row[col] for row in lines}
    assert cells == {"NaN model": "12", "MPPI": "0"}
    summary = json.loads((tmp / "out" / "summary.json").read_text())
    assert summary["per_agent"]["nan_mpc"]["nonfinite_commands"]["mean"] == 12.0
    # the count survives the episode file (a resumed run reads it back)
    with pytest.warns(NonFiniteCommandsWarning):
        again = run_comparison(env, agents, tmp / "out", workers=1, progress=False, figures=False)
    assert again.ran == 0 and again.warnings == res.warnings


def test_cli_prints_the_nan_warning_and_no_figures_claim_under_no_figures(nan_setup, capsys):
    tmp, env, agents = nan_setup
    argv = ["compare", "--env-preset", env, "--agents", *agents, "--out", str(tmp / "o")]
    assert main([*argv, "--workers", "1", "--no-figures"]) == 0
    out, err = capsys.readouterr()
    assert "figures" not in out.splitlines()[-1]
    assert [line for line in err.splitlines() if line.startswith("WARNING: agent 'nan_mpc'")]
    assert "mppi_s" not in err
