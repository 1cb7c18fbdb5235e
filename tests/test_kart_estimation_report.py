"""The estimate-against-truth report of the kart study (per corner pass and lap) and the
per-step trace it is made from."""

import json
from types import SimpleNamespace

import numpy as np
import pytest

from smppi_gym.envs.kart.geometry import TrackGeometry
from smppi_gym.envs.kart.scenario import scenario_from_env_kwargs
from smppi_gym.envs.kart.vehicle import IR, IVX, IX
from smppi_gym.runner.episodes import load_episode, run_spec, save_episode
from smppi_gym.studies import kart as study
from smppi_gym.studies.kart_estimation import corner_passes, worst_excited_error, write_estimates


def synthetic_episode(yaw_rates, corner, lap, mu, estimate, jump_at=None):
    """A car at 10 m/s turning at ``yaw_rates`` (rad/s per step): |a| = 10 r."""
    n = len(corner)
    states = np.zeros((n + 1, 10))
    states[:, IVX] = 10.0
    states[:, IX] = np.arange(n + 1, dtype=float)  # 1 m per 0.1 s step
    states[1:, IR] = yaw_rates
    states[0, IR] = yaw_rates[0]
    if jump_at is not None:  # put back at the start, standing
        states[jump_at + 1 :, IX] -= 100.0
        states[jump_at + 1 :, IVX] = 0.0
    trace = {
        "friction_estimate": np.asarray(estimate, float),
        "info:mu": np.asarray(mu, float),
        "info:corner": np.asarray(corner, float),
        "info:lap": np.asarray(lap, float),
        "info:s": states[:-1, IX],
    }
    spec = SimpleNamespace(agent="smppi_estimated", label="SMPPI (estimated)", seed=0)
    return SimpleNamespace(trace=trace, states=states, sample_rate=10.0, spec=spec)


def test_corner_passes_score_each_lap_and_mark_only_passes_that_reach_the_grip():
    corner = [0] * 5 + [1] * 10 + [0] * 5 + [1] * 10
    lap = [0] * 20 + [1] * 10
    mu = [0.85] * 5 + [0.9] * 10 + [0.85] * 5 + [0.9] * 10
    estimate = [0.8] * 15 + [0.85] * 5 + [0.88] * 10
    # first pass: 10 * 0.5 = 5 m/s^2 = 0.57 of 0.9 g; second: 8 m/s^2 = 0.91 of it
    yaw = [0.5] * 20 + [0.8] * 10
    rows = corner_passes(synthetic_episode(yaw, corner, lap, mu, estimate))
    assert [(r["lap"], r["corner"], r["steps"]) for r in rows] == [(1, 1, 10), (2, 1, 10)]
    first, second = rows
    assert first["error_mean"] == pytest.approx(-0.1) and not first["excited"]
    assert first["peak_accel_share"] == pytest.approx(5.0 / (9.81 * 0.9), rel=1e-6)
    assert second["error_mean"] == pytest.approx(-0.02) and second["excited"]
    assert second["estimate_last"] == pytest.approx(0.88)
    assert worst_excited_error(rows) == pytest.approx(0.02)
    assert np.isnan(worst_excited_error(rows, from_lap=3))


def test_a_reset_inside_a_corner_is_not_taken_for_grip():
    corner, lap, mu, estimate = [1] * 10, [0] * 10, [0.5] * 10, [0.5] * 10
    quiet = synthetic_episode([0.1] * 10, corner, lap, mu, estimate, jump_at=4)
    (row,) = corner_passes(quiet)
    assert row["peak_accel_share"] == pytest.approx(1.0 / (9.81 * 0.5), rel=1e-6)
    assert not row["excited"]


def test_agents_without_an_estimate_have_no_passes():
    episode = synthetic_episode([0.5] * 3, [1] * 3, [0] * 3, [0.9] * 3, [0.9] * 3)
    del episode.trace["friction_estimate"]
    assert corner_passes(episode) == []


def test_an_estimated_episode_traces_the_estimate_beside_the_truth(tmp_path):
    size = study.StudySize(laps=1, num_samples=32, horizon=8, tuning_steps=120)
    tuning = study.study_preset("validation", size, tuning=True)
    (spec,) = [
        s
        for s in study.make_specs(tuning, ["smppi_estimated"], ["learned"], "validation", size)
        if s.seed == tuning.seeds[0]
    ]
    episode = run_spec(spec)
    n = len(episode.actions)
    assert set(episode.trace) == {
        "friction_estimate",
        "info:s",
        "info:mu",
        "info:corner",
        "info:lap",
    }
    assert all(len(v) == n for v in episode.trace.values())
    assert np.all(
        (episode.trace["friction_estimate"] >= 0.3) & (episode.trace["friction_estimate"] <= 1.0)
    )
    # each step's traced friction is the road's at that step's traced position
    truth = scenario_from_env_kwargs(spec.env_kwargs)
    geometry = TrackGeometry(truth.course, truth.friction)
    road = [geometry.mu(s) for s in episode.trace["info:s"]]
    np.testing.assert_allclose(episode.trace["info:mu"], road)
    assert len(set(road)) > 1  # it crossed from one friction into another
    assert 1.0 in episode.trace["info:corner"], "the car never reached C1 in 12 s"
    loaded = load_episode(save_episode(tmp_path / "episodes", episode))
    assert loaded.trace.keys() == episode.trace.keys()
    for key, values in episode.trace.items():
        np.testing.assert_array_equal(loaded.trace[key], values)
    written = write_estimates([loaded], tmp_path)
    assert [p.name for p in written] == [
        "estimate_corners.csv",
        "friction_estimate_smppi_estimated.png",
    ]
    header = (tmp_path / "estimate_corners.csv").read_text().splitlines()[0]
    assert header.startswith("method,label,seed,lap,corner,steps,true_mu,estimate_mean")


class _Still:
    """An agent that stands still and reports one value per step."""

    def reset(self, seed=None):
        self.steps = 0

    def act(self, obs, info=None):
        self.steps += 1
        return np.zeros(2)

    def trace(self):
        return {"steps_seen": float(self.steps)}


def test_run_episode_traces_info_and_agent_values_and_refuses_unknown_info_keys():
    import gymnasium as gym

    from smppi_gym.evaluation import run_episode

    env = gym.make("smppi_gym/KartTrack-v0")
    rec = run_episode(env, _Still(), seed=0, max_steps=5, info_keys=("s", "lap"))
    assert set(rec.trace) == {"info:s", "info:lap", "steps_seen"}
    np.testing.assert_array_equal(rec.trace["steps_seen"], [1, 2, 3, 4, 5])
    assert len(rec.trace["info:s"]) == len(rec.actions) == 5
    with pytest.raises(ValueError, match=r"info_keys \['grip'\] are not in the env's info"):
        run_episode(env, _Still(), seed=0, max_steps=5, info_keys=("s", "grip"))
    env.close()


def test_a_csv_of_no_rows_is_refused_and_nothing_is_written(tmp_path):
    from smppi_gym.runner.outputs import write_csv

    with pytest.raises(ValueError, match="no rows to write"):
        write_csv(tmp_path / "empty.csv", [])
    assert not (tmp_path / "empty.csv").exists()


def test_the_estimation_summary_pools_laps_and_scores_only_excited_passes_from_its_lap():
    from smppi_gym.studies.kart_estimation import estimation_summary, pooled_lap_time

    def row(method, laps, resets=(), seed=0):
        return {
            "method": method,
            "label": method.upper(),
            "seed": seed,
            "laps": len(laps),
            "resets": len(resets),
            "lap_times_s": json.dumps(laps),
            "reset_corners": json.dumps(list(resets)),
        }

    rows = [
        row("smppi_estimated", [100.0, 96.0]),
        row("smppi_estimated", [98.0], resets=[6, 0, 6, 6], seed=1),
        row("smppi_mu_low", [95.0, 95.0, 98.0]),
        row("reference_driver", []),
    ]
    assert pooled_lap_time(rows[:2]) == pytest.approx(98.0)
    assert np.isnan(pooled_lap_time(rows[3:]))

    def p(lap, error, excited=True):
        return {"method": "smppi_estimated", "lap": lap, "error_mean": error, "excited": excited}

    passes = [p(1, 0.3), p(2, -0.02), p(2, 0.2, excited=False), p(3, -0.07), p(3, 0.01)]
    lines = estimation_summary(rows, passes, from_lap=2).splitlines()
    assert "excited corner-laps from lap 2" in lines[0]
    # 98 s pooled against 96 s: +2.1 %; three excited passes from lap 2, one above 0.05
    # each place of a reset once, in first-seen order, with its count
    assert lines[2] == "| SMPPI_ESTIMATED | 2 | 3 | 4 (C6 × 3, 0) | 98.00 | +2.1% | 3 | 1 | 0.070 |"
    assert lines[3] == "| SMPPI_MU_LOW | 1 | 3 | 0 | 96.00 | - | - | - | - |"
    assert lines[4] == "| REFERENCE_DRIVER | 1 | 0 | 0 | N/A | - | - | - | - |"
    later = estimation_summary(rows, passes, from_lap=3).splitlines()[2]
    assert later.endswith("| 2 | 1 | 0.070 |")
