"""The closed-loop aggregation pipeline (system-identification DAgger) and the trajectory-error
report, on tiny data: few steps, small K, few epochs."""

import json

import numpy as np
import pytest

from smppi_gym.cli import main
from smppi_gym.envs.kart.env import KartTrackEnv
from smppi_gym.models.vehicle_data import Segment, load_segments, save_segments
from smppi_gym.models.vehicle_mlp import TrainingConfig, VehicleMLP
from smppi_gym.models.vehicle_mlp_files import load_model
from smppi_gym.models.vehicle_training import (
    GRAVITY,
    grip_usage,
    held_out_segments,
    load_vehicle_variant,
    one_step_errors,
    rollout_errors,
    split_windows,
    trajectory_error_table,
    trajectory_errors,
)
from smppi_gym.studies.vehicle_dagger import (
    DaggerConfig,
    closed_loop,
    run_dagger,
    training_friction,
    tuning_score,
)
from smppi_gym.studies.vehicle_data import collect, collect_validation, drive


def _segment(v_x, r, mu, **meta):
    n = len(v_x)
    states = np.stack([v_x, np.zeros(n), r], axis=1)
    return Segment(states, np.zeros((n - 1, 2)), np.zeros((n, 3)), {"mu": mu, **meta})


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    folder = tmp_path_factory.mktemp("data")
    train = collect(mu_values=[0.8], manoeuvres=[("zigzag", "ccw")], duration=16.0, progress=False)
    save_segments(folder / "vehicle_train.npz", train, plant_hash="x")
    save_segments(folder / "vehicle_validation.npz", collect_validation(duration=6.0))
    return folder


def test_drive_records_the_friction_under_the_car_and_stops_when_the_episode_ends():
    env = KartTrackEnv("custom", corner_mu=[0.5] * 6, base_mu=0.9, n_laps=1)
    segs = list(drive(env, lambda *_: np.array([0.0, 5.0]), 40, {}, 0, until_done=True))
    assert len(segs) == 1 and len(segs[0].meta["mu_trace"]) == len(segs[0].states)
    assert set(segs[0].meta["mu_trace"]) <= {0.5, 0.9}
    assert segs[0].meta["mu_trace"][0] == env.reset(seed=0)[1]["mu"]
    steps = []

    class Stop(KartTrackEnv):
        def step(self, action):
            obs, reward, _, truncated, info = super().step(action)
            steps.append(1)
            return obs, reward, len(steps) == 3, truncated, info

    stop = Stop("uniform", mu=0.7)
    segs = list(drive(stop, lambda *_: np.array([0.0, 5.0]), 50, {}, 0, until_done=True))
    assert len(steps) == 3 and len(segs) == 1 and len(segs[0].actions) == 2


def test_grip_usage_is_lateral_acceleration_over_mu_g_from_either_friction_field():
    seg = _segment(np.array([10.0, 10.0, 5.0]), np.array([0.0, 0.4, -0.8]), 0.5)
    np.testing.assert_allclose(grip_usage(seg), [0.0, 4.0 / (0.5 * GRAVITY), 4.0 / (0.5 * GRAVITY)])
    seg.meta["mu_trace"] = [1.0, 0.5, 0.25]
    np.testing.assert_allclose(
        grip_usage(seg), [0.0, 4.0 / (0.5 * GRAVITY), 4.0 / (0.25 * GRAVITY)]
    )
    with pytest.raises(ValueError, match="mu_trace"):
        grip_usage(_segment(np.ones(3), np.ones(3), "validation"))


def test_errors_near_the_limit_use_only_windows_from_states_above_the_threshold():
    # r ramps up, so only the late states are at the limit; the constant-velocity baseline's
    # one-step error is then the change of r over those windows alone.
    r = np.linspace(0.0, 1.2, 30)
    seg = _segment(np.full(30, 8.0), r, 0.8)
    usage = grip_usage(seg)
    near = one_step_errors(None, [seg], 1, min_grip=0.9)
    changes = np.diff(r)[usage[:-1] >= 0.9]
    assert near["r"]["rms"] == pytest.approx(np.sqrt(np.mean(changes**2)))
    assert rollout_errors(None, [seg], 1, steps=3, stride=1, min_grip=0.9)["v_x"]["rms"] == 0.0
    with pytest.raises(ValueError, match="grip usage"):
        one_step_errors(None, [seg], 1, min_grip=5.0)


def test_aggregated_segments_train_whole_and_stay_out_of_the_test_split():
    base = _segment(np.full(21, 8.0), np.zeros(21), 0.8)
    closed = _segment(np.full(11, 8.0), np.zeros(11), 0.8, train_all=True)
    (train_x, _), (test_x, _) = split_windows([base, closed], history=1)
    assert len(train_x) == int(0.7 * 20) + 10 and len(test_x) == 20 - int(0.7 * 20)
    assert [len(s.actions) for s in held_out_segments([base, closed])] == [20 - 14]


@pytest.mark.parametrize(
    "field, value",
    [("history", 0), ("rounds", -1), ("runs_per_round", 0), ("num_samples", 1.5), ("mu_low", 0.0)],
)
def test_bad_dagger_config_is_rejected_by_name(field, value):
    with pytest.raises(ValueError, match=field):
        DaggerConfig(**{field: value})
    with pytest.raises(ValueError, match="validation"):
        DaggerConfig(tuning={"scenario": "validation"})


def test_training_frictions_are_seeded_in_range_and_never_the_validation_profile():
    config = DaggerConfig(mu_low=0.5, mu_high=0.7, base_low=0.6, base_high=0.65)
    draws = [training_friction(np.random.default_rng([0, r]), config) for r in range(5)]
    again = training_friction(np.random.default_rng([0, 0]), config)
    assert draws[0] == again and draws[0] != draws[1]
    for d in draws:
        assert all(0.5 <= m <= 0.7 for m in d["corner_mu"]) and 0.6 <= d["base_mu"] <= 0.65
        KartTrackEnv(**d)  # a valid env friction


def test_tuning_score_ranks_resets_then_corners_then_lap_time():
    def summary(resets, done, lap):
        corners = {c: (5.0 if c <= done else None) for c in range(1, 7)}
        return {"resets": resets, "corner_times": corners, "mean_lap_time": lap}

    ranked = sorted(
        [summary(1, 6, None), summary(0, 6, 99.0), summary(0, 6, 95.0), summary(1, 2, None)],
        key=tuning_score,
    )
    assert [(s["resets"], s["mean_lap_time"]) for s in ranked][:2] == [(0, 95.0), (0, 99.0)]
    assert ranked[-1]["corner_times"][3] is None


def test_closed_loop_runs_the_mpc_on_the_given_net_and_marks_its_data_train_all():
    net = VehicleMLP(2)
    segs, summary = closed_loop(
        net, "mppi", {"scenario": "uniform", "mu": 0.7}, steps=6, seed=0, num_samples=8
    )
    assert sum(len(s.actions) for s in segs) == 6 - summary["resets"]
    assert all(s.meta["train_all"] and s.meta["manoeuvre"] == "mpc_mppi" for s in segs)


def test_closed_loop_plans_a_friction_aware_net_from_the_friction_ahead():
    net = VehicleMLP(2, friction=True)
    segs, summary = closed_loop(
        net, "smppi", {"scenario": "uniform", "mu": 0.35}, steps=6, seed=0, num_samples=8
    )
    assert sum(len(s.actions) for s in segs) == 6 - summary["resets"]
    assert all(s.meta["mu_trace"] == [0.35] * len(s.states) for s in segs)


def test_model_errors_sets_the_low_grip_model_beside_the_old_one_near_the_limit(tmp_path):
    """model-errors on data holding mu = 0.3 adds the test split's low-grip rows, each state
    set giving one row per model, friction-aware models included."""
    from smppi_gym.models.vehicle_training import FRICTION_LOW_WEIGHTS, FRICTION_WEIGHTS
    from smppi_gym.studies.vehicle_dagger import model_error_report

    data = tmp_path / "data"
    limit = [("limit", "open")]
    train = collect(mu_values=[0.8, 0.3], manoeuvres=limit, duration=12.0, progress=False)
    save_segments(data / "vehicle_train.npz", train, plant_hash="x")
    save_segments(data / "vehicle_validation.npz", collect_validation(duration=4.0))
    table = model_error_report(
        {"mu": FRICTION_WEIGHTS, "mu_low": FRICTION_LOW_WEIGHTS},
        data,
        tmp_path / "out",
        agents=["smppi"],
        steps=20,  # 10-step windows need 10 + h - 1 steps
        num_samples=8,
        min_grip=0.5,
    )
    lines = table.splitlines()
    for label in ("test split", "test split, mu < 0.4", "test split, mu < 0.4, grip >= 0.5"):
        rows = [i for i, line in enumerate(lines) if line.startswith(f"| mu | {label} |")]
        assert len(rows) == 1, label
        assert lines[rows[0] + 1].startswith(f"| mu_low | {label} |")  # side by side
    net, meta = load_vehicle_variant("friction_low")  # the shipped file, by name
    assert net.friction and meta.history == 2
    low = [s for s in held_out_segments(train) if s.meta["mu"] == 0.3]
    one = trajectory_errors(net, low)["one_step"]
    cells = " / ".join(f"{one[n]['rms']:.4f}" for n in ("v_x", "v_y", "r"))
    assert f"| mu_low | test split, mu < 0.4 | {cells} |" in table


def test_dagger_rounds_aggregate_closed_loop_data_and_keep_the_best_round(tiny_data, tmp_path):
    config = DaggerConfig(
        rounds=1,
        runs_per_round=2,
        num_samples=8,
        steps=12,
        training=TrainingConfig(epochs=2),
    )
    result = run_dagger(
        tiny_data / "vehicle_train.npz",
        tiny_data / "vehicle_validation.npz",
        tmp_path,
        config,
        log=lambda _: None,
    )
    rounds = result["rounds"]
    assert [r["round"] for r in rounds] == list(range(len(rounds)))
    aggregate, _ = load_segments(tmp_path / "aggregate.npz")
    assert all(s.meta["train_all"] for s in aggregate)
    assert {s.meta["direction"] for s in aggregate} == {"ccw", "cw"}
    if len(rounds) == 2:  # round 0 did not lap the tuning scenario: round 1 trained on more
        assert rounds[1]["report"]["train_windows"] > rounds[0]["report"]["train_windows"]
    _, meta = load_model(tmp_path / "vehicle_mlp")
    assert meta.training["dagger"]["round"] == result["chosen_round"]
    assert (
        json.loads((tmp_path / "dagger.json").read_text())["chosen_round"] == result["chosen_round"]
    )


def test_trajectory_error_table_lists_each_model_and_the_paper(tiny_data):
    net, _ = load_vehicle_variant("paper")
    validation, _ = load_segments(tiny_data / "vehicle_validation.npz")
    table = trajectory_error_table([("paper", "validation", trajectory_errors(net, validation))])
    assert "| paper | validation |" in table and "paper (CarMaker) | test | 0.0311" in table
    with pytest.raises(ValueError, match="variant"):
        load_vehicle_variant("nope")


def test_cli_dagger_and_model_errors(tiny_data, tmp_path, capsys):
    args = ["--data", str(tiny_data), "--num-samples", "8", "--steps", "12", "--epochs", "2"]
    assert main(["dagger", *args, "--out", str(tmp_path / "d"), "--rounds", "0"]) == 0
    assert "chose round 0" in capsys.readouterr().out
    weights = str(tmp_path / "d" / "vehicle_mlp.pt")
    out = str(tmp_path / "e")
    argv = ["model-errors", "--data", str(tiny_data), "--out", out, "--steps", "12"]
    assert main([*argv, "--num-samples", "8", "--model", f"tiny={weights}", "--min-grip", "0"]) == 0
    assert "| tiny | MPC runs, all |" in capsys.readouterr().out
    assert main([*argv, "--model", "no-path"]) == 2
    assert "NAME=PATH" in capsys.readouterr().err
