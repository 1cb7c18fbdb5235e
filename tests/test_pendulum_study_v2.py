"""The pendulum study's second edition: tuning protocol v2, failure classes, quick end to end."""

import csv
import json
import math

import numpy as np
import pytest

from smppi_gym.cli import main
from smppi_gym.presets import load_agent_preset, load_env_preset
from smppi_gym.studies import pendulum_failures as failures
from smppi_gym.studies import pendulum_tuning as tuning
from smppi_gym.studies.pendulum import DEFAULT_METHODS

ENV_ID = "smppi_gym/PendulumSwingUp-v0"


def score(point, successes, mean_steps, total_cost, method="m"):
    return tuning.GridScore(method, point, point, 21, successes, mean_steps, total_cost)


def test_choose_follows_the_declared_order_successes_then_steps_then_cost():
    table = [
        score("cheap_but_fails", 3, 400.0, 10.0),
        score("most_successes_slow", 5, 900.0, 9000.0),
        score("most_successes_fast", 5, 500.0, 9500.0),
        score("most_successes_fast_cheaper", 5, 500.0, 9400.0),
        score("none", 0, math.inf, 1.0),
    ]
    assert tuning.choose(table)["m"].point == "most_successes_fast_cheaper"
    assert tuning.choose(table[:3])["m"].point == "most_successes_fast"
    assert tuning.choose([table[4], score("one", 1, 999.0, 1e9)])["m"].point == "one"


def test_grid_markdown_puts_each_point_in_grid_order_and_bolds_the_chosen_one(tmp_path):
    _, table = load_agent_preset("smppi", ENV_ID)
    points = tuning.method_grid(table)
    scores = [
        tuning.GridScore(
            "smppi",
            json.dumps(p, sort_keys=True),
            "{}",
            21,
            k,
            math.inf if k == 0 else 100.0 + k,
            1.0,
        )
        for k, p in enumerate(reversed(points))  # stored out of grid order
    ]
    tuning.write_grid(tmp_path, scores)
    lines = (tmp_path / "tuning_grid.md").read_text().splitlines()
    assert lines[0].count("|") == 2 + 8 + 1 and len(lines) == 3
    cells = [c.strip() for c in lines[2].split("|")[1:-1]]
    assert cells[:2] == ["smppi", "derivative_scale (1, 2)"]
    # Grid order is the reverse of the storage order; the most successes (7) wins.
    assert cells[2:] == [
        "**7/21 (107)**",
        *(f"{k}/21 ({100 + k})" for k in range(6, 0, -1)),
        "0/21",
    ]


def test_every_method_gets_an_eight_point_grid_over_its_own_knobs():
    for method in DEFAULT_METHODS:
        _, table = load_agent_preset(method, ENV_ID)
        grid = tuning.method_grid(table)
        assert len(grid) == 8 and len({json.dumps(p, sort_keys=True) for p in grid}) == 8
        assert {"noise_scale", "temperature"} <= set(grid[0])
    _, smppi = load_agent_preset("smppi", ENV_ID)
    over = tuning.grid_overrides(
        smppi, {"noise_scale": 2.0, "temperature": 3.0, "derivative_scale": 2.0}
    )
    assert over == {
        "noise_sigma": 1600.0,
        "temperature": 3.0,
        "derivative_low": -320.0,
        "derivative_high": 320.0,
    }
    _, sgf = load_agent_preset("mppi_sgf_control", ENV_ID)
    assert tuning.own_knob(sgf)[0] == "sgf_window"


def test_tuning_seeds_must_be_three_and_disjoint_from_the_reported_ones():
    preset = load_env_preset("pendulum_swingup")
    tuning.check_tuning_seeds(preset)
    assert len(preset.seeds) == 5
    with pytest.raises(ValueError, match="at least 3"):
        tuning.check_tuning_seeds(preset.__class__(**{**preset.__dict__, "tuning_seeds": (100,)}))
    with pytest.raises(ValueError, match="disjoint"):
        bad = preset.__class__(**{**preset.__dict__, "tuning_seeds": (0, 100, 101)})
        tuning.check_tuning_seeds(bad)


def traces(theta):
    theta = np.asarray(theta, dtype=np.float64)
    theta_dot = np.gradient(theta) / 0.05
    wrapped = (theta + np.pi) % (2 * np.pi) - np.pi
    return theta, theta_dot, wrapped**2 + 0.1 * theta_dot**2


def test_failure_classes_from_synthetic_traces():
    t = np.arange(1000)
    up = np.where(t < 200, np.pi * (1 - t / 200), 0.0)  # swings up, then stays
    assert failures.classify(*traces(up)) == "success"
    late = np.where(t < 900, np.pi, 0.0)  # upright only for the last 100 steps
    assert failures.classify(*traces(late)) == "late"
    stuck = np.pi + 0.3 * np.sin(t / 10)  # rocks about the bottom
    assert failures.classify(*traces(stuck)) == "stuck"
    spinning = 0.3 * t  # goes over the top again and again
    assert failures.classify(*traces(spinning)) == "limit_cycle"
    hover = np.full(1000, 0.8)  # upper half, never settled
    assert failures.classify(*traces(hover)) == "other"


def test_exploratory_prior_replaces_online_data(tmp_path):
    from smppi_gym.agents.factory import make_mpc_agent

    _, table = load_agent_preset("smppi", ENV_ID)
    table = dict(table, training={"exploration_transitions": 120, "learn_online": False})
    agent = make_mpc_agent(ENV_ID, table)
    agent.reset(0)
    learner = agent.learner
    assert len(learner.inputs) == 120 and learner.num_trainings == 1
    assert not learner.add(np.zeros(2), np.zeros(1), np.ones(2))
    assert len(learner.inputs) == 120


def test_quick_v2_tuning_study_and_failure_replays_end_to_end(tmp_path):
    env = tmp_path / "tiny.toml"
    env.write_text(
        f'env_id = "{ENV_ID}"\nkwargs = {{}}\nsteps = 12\nseeds = [0]\ntuning_seeds = [100]\n'
        "reset_options = [{ theta_dot = -1.0 }, { theta_dot = 2.0 }]\n"
    )
    out = tmp_path / "out"
    args = ["pendulum-study", "--env-preset", str(env), "--quick", "--tune", "--failures"]
    args += ["--methods", "mppi", "smppi", "--steps", "12", "--workers", "2", "--out", str(out)]
    assert main(args) == 0
    for name in (
        "tuning_episodes.csv",
        "tuning_grid.csv",
        "tuning_grid.json",
        "tuning_grid.md",
        "tuning.json",
        "episodes.csv",
        "table.md",
        "costs.npz",
        "failures.csv",
        "failures.md",
    ):
        assert (out / name).is_file(), name
    with (out / "episodes.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert {(r["scenario"], r["weights"], r["tuning"]) for r in rows} == {
        ("tiny", "none", str(out / "tuning.json"))
    }
    with (out / "tuning_episodes.csv").open() as f:
        assert {r["tuning"] for r in csv.DictReader(f)} == {"grid"}
    grid = json.loads((out / "tuning_grid.json").read_text())
    chosen = json.loads((out / "tuning.json").read_text())["chosen"]
    for method in ("mppi", "smppi"):
        points = [g for g in grid if g["method"] == method]
        assert len(points) == 8 and all(g["episodes"] == 2 for g in points)
        best = min(
            points,
            key=lambda g: (-g["successes"], g["mean_steps"] or math.inf, g["total_cost"]),
        )
        assert chosen[method]["point"] == best["point"]
    # 12-step runs never succeed: each one is classified and replayed twice.
    assert len((out / "failures.csv").read_text().strip().splitlines()) == 1 + 4
    assert len(list((out / "replay_episodes").glob("*.npz"))) == 8
    table = (out / "table.md").read_text()
    assert "0/2" in table and "per seed" in table
    # No SMPPI run succeeds in 12 steps, in the study or its tuning: no figure; the note says so.
    note = (out / "failures.md").read_text().strip().splitlines()[-1]
    assert note.startswith("No `pendulum_smppi_fail_vs_success.png`")
    assert not (out / "pendulum_smppi_fail_vs_success.png").exists()


def test_fail_vs_success_pairs_runs_of_one_seed_and_one_grid_point():
    from types import SimpleNamespace

    def run(episode_id):
        return SimpleNamespace(
            spec=SimpleNamespace(agent=episode_id.split("__")[0], episode_id=episode_id)
        )

    ids = [
        "smppi__online_mlp__v2grid0__s100__o0",  # the only failure of grid point 0 ...
        "smppi__online_mlp__v2grid1__s100__o1",  # ... has no success at its own point and seed
        "smppi__online_mlp__v2grid2__s101__o0",
        "smppi__online_mlp__v2grid2__s101__o3",
        "mppi__online_mlp__v2grid2__s101__o4",  # another method
    ]
    kinds = dict(zip(ids, ["stuck", "success", "late", "success", "success"], strict=True))
    pair = failures.fail_vs_success_pair([run(i) for i in ids], kinds)
    assert pair is not None
    assert [ep.spec.episode_id for ep in pair] == [ids[2], ids[3]]
    assert failures.fail_vs_success_pair([run(i) for i in ids[:2]], kinds) is None
