import csv
import json
from pathlib import Path

import numpy as np
import pytest

from smppi_gym.compare import make_specs, run_comparison
from smppi_gym.metrics import plan_change
from smppi_gym.presets import load_env_preset
from smppi_gym.runner.outputs import OutputConflict

HERE = Path(__file__).resolve().parent

ENV = """env_id = "smppi_gym/PendulumSwingUp-v0"
steps = {steps}
seeds = [0, 1]
reset_options = [{{ theta_dot = -1.0 }}, {{ theta_dot = 2.0 }}]
"""
MPC = """[default]
controller = "{controller}"
label = "{label}"
model = "analytic"
[default.config]
num_samples = 32
horizon = 6
temperature = 10.0
noise_sigma = {sigma}
action_low = -2.0
action_high = 2.0
control_cost_weight = 0.1
"""
FLAKY = """[default]
kind = "python"
label = "flaky"
entry_point = "compare_helpers:make_flaky"
kwargs = {{ bad_seed = 1, mode = "{mode}" }}
"""


@pytest.fixture
def tiny(tmp_path):
    (tmp_path / "env.toml").write_text(ENV.format(steps=30))
    (tmp_path / "mppi_s.toml").write_text(MPC.format(controller="mppi", label="MPPI", sigma=1.0))
    smppi = MPC.format(controller="smppi", label="SMPPI", sigma=400.0)
    smppi += "dt = 0.05\nderivative_low = -160.0\nderivative_high = 160.0\n"
    (tmp_path / "smppi_s.toml").write_text(smppi)
    agents = [str(tmp_path / "mppi_s.toml"), str(tmp_path / "smppi_s.toml"), "sac"]
    return tmp_path, str(tmp_path / "env.toml"), agents


def test_runner_writes_every_output_with_the_right_shapes(tiny):
    tmp, env, agents = tiny
    out = tmp / "out"
    res = run_comparison(env, agents, out, workers=1, progress=False)
    assert res.ran == 12 and res.skipped == 0 and not res.failures
    for name in (
        "episodes.csv",
        "summary.json",
        "actions.npz",
        "table.md",
        "costs.png",
        "actions.png",
        "spectra.png",
    ):
        assert (out / name).stat().st_size > 0, name
    rows = list(csv.DictReader((out / "episodes.csv").open()))
    assert len(rows) == 12 and {r["agent"] for r in rows} == {"mppi_s", "smppi_s", "sac"}
    assert all(int(r["steps"]) == 30 for r in rows)
    # every row names the run it comes from: the env preset, the weights, the tuning
    assert {(r["scenario"], r["tuning"]) for r in rows} == {("env", "preset")}
    weights = {r["agent"]: r["weights"] for r in rows}
    assert weights == {"mppi_s": "none", "smppi_s": "none", "sac": "pendulum_swingup_sac"}
    for r in rows:
        assert np.isfinite(float(r["plan_change"])) == (r["agent"] != "sac")
        assert float(r["act_ms_mean"]) > 0 and float(r["success"]) in (0.0, 1.0)
    arrays = np.load(out / "actions.npz")
    assert len(arrays.files) == 36
    assert arrays["sac__s1__o1/actions"].shape == (30, 1)
    assert arrays["mppi_s__s0__o0/costs"].shape == (30,)
    assert arrays["smppi_s__s0__o1/act_seconds"].shape == (30,)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["episodes_finished"] == 12 and summary["per_agent"]["sac"]["episodes"] == 4
    assert set(summary["per_agent"]["mppi_s"]["total_cost"]) == {"mean", "std"}
    table = (out / "table.md").read_text().strip().splitlines()
    assert len(table) == 5 and table[2].startswith("| MPPI |")
    # every agent saw the same episodes: the same initial observations
    e0 = np.load(out / "episodes" / "sac__s1__o1.npz")
    e1 = np.load(out / "episodes" / "mppi_s__s1__o1.npz")
    np.testing.assert_array_equal(e0["states"][0], e1["states"][0])


def test_resumed_run_skips_finished_episodes_and_reruns_changed_ones(tiny):
    tmp, env, agents = tiny
    out = tmp / "out"
    first = run_comparison(env, agents[:1], out, workers=1, progress=False, figures=False)
    assert first.ran == 4
    before = np.load(out / "actions.npz")["mppi_s__s0__o1/actions"]
    again = run_comparison(env, agents[:1], out, workers=1, progress=False, figures=False)
    assert (again.ran, again.skipped) == (0, 4)
    (out / "episodes" / "mppi_s__s1__o0.npz").unlink()
    (out / "episodes" / "mppi_s__s0__o0.npz").write_bytes(b"torn write")
    third = run_comparison(env, agents[:1], out, workers=1, progress=False, figures=False)
    assert (third.ran, third.skipped) == (2, 2)
    np.testing.assert_array_equal(np.load(out / "actions.npz")["mppi_s__s0__o1/actions"], before)
    mppi = tmp / "mppi_s.toml"  # a changed agent preset reruns its episodes
    mppi.write_text(mppi.read_text().replace("num_samples = 32", "num_samples = 24"))
    fourth = run_comparison(env, agents[:1], out, workers=1, progress=False, figures=False)
    assert (fourth.ran, fourth.skipped) == (4, 0)
    (tmp / "env.toml").write_text(ENV.format(steps=20))  # other steps: another run, refused
    with pytest.raises(OutputConflict, match="steps 30 there, 20 here"):
        run_comparison(env, agents[:1], out, workers=1, progress=False, figures=False)


@pytest.mark.parametrize("mode", ["raise", "exit"])
def test_a_failing_episode_is_reported_by_id_and_loses_no_other(tiny, mode):
    tmp, env, agents = tiny
    (tmp / "flaky.toml").write_text(FLAKY.format(mode=mode))
    others = [agents[0]] if mode == "raise" else []  # a dying process: keep the test short
    res = run_comparison(
        env,
        [str(tmp / "flaky.toml"), *others],
        tmp / "out",
        workers=2,
        progress=False,
        figures=False,
        trusted=True,  # a kind = "python" preset
    )
    assert sorted(f["episode_id"] for f in res.failures) == ["flaky__s1__o0", "flaky__s1__o1"]
    expected = 2 + 4 * len(others)
    assert res.ran == expected and res.summary["episodes_finished"] == expected
    stored = sorted(p.stem for p in (tmp / "out" / "episodes").glob("*.npz"))
    assert "flaky__s0__o0" in stored and "flaky__s1__o0" not in stored
    assert len(stored) == expected


def test_parallel_workers_match_in_process_results(tiny):
    tmp, env, agents = tiny
    serial = run_comparison(env, agents[1:], tmp / "a", workers=1, progress=False, figures=False)
    parallel = run_comparison(env, agents[1:], tmp / "b", workers=2, progress=False, figures=False)
    assert serial.ran == parallel.ran == 8
    a, b = np.load(tmp / "a" / "actions.npz"), np.load(tmp / "b" / "actions.npz")
    for key in a.files:
        if not key.endswith("act_seconds"):
            np.testing.assert_array_equal(a[key], b[key])


def test_default_comparison_is_mppi_smppi_sac_on_three_velocities():
    preset = load_env_preset("pendulum_compare")
    specs = make_specs(preset, ["mppi", "smppi", "sac"])
    assert len(specs) == 9 and {s.steps for s in specs} == {1000}
    assert [s.options["theta_dot"] for s in specs[:3]] == [-2.0, 0.0, 2.0]


def test_plan_change_matches_a_hand_made_plan_sequence():
    plans = np.array([[0.0, 1.0, 2.0], [1.5, 2.0, 3.0], [2.0, 3.0, 5.0]])
    # step 1: |1.5 - 1| and |2 - 2| -> 0.25; step 2: |2 - 2| and |3 - 3| -> 0; mean 0.125
    assert plan_change(plans)[0] == pytest.approx(0.125)
    assert plan_change(plans, action_range=4.0)[0] == pytest.approx(0.03125)
    two = np.stack([plans, -2 * plans], axis=-1)
    np.testing.assert_allclose(plan_change(two, action_range=[4.0, 1.0]), [0.03125, 0.25])
    assert plan_change(plans[:1]).tolist() == [0.0]
    with pytest.raises(ValueError, match="shape"):
        plan_change(np.zeros(3))
