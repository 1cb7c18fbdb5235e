"""The kart study (`smppi-gym kart-study`): its specs, tuning score, table, replay, the SAC
training friction and a --quick run end to end."""

import json
import math
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import smppi_gym
from smppi_gym.cli import main
from smppi_gym.envs.kart.friction import friction_profile
from smppi_gym.runner.episodes import run_spec
from smppi_gym.runner.provenance import load_tuned
from smppi_gym.studies import kart as study
from smppi_gym.studies.kart_report import PAPER_CORNER_TIMES, cell, markdown_table
from smppi_gym.suites.kart_friction import RandomCornerFriction, draw_friction, held_out_profiles
from smppi_gym.suites.kart_study_figures import replay, reset_steps

KART_ID = "smppi_gym/KartTrack-v0"


def _full_specs(scenario="validation"):
    preset = study.study_preset(scenario, study.StudySize())
    return preset, study.make_specs(
        preset, study.METHODS, study.MODELS, scenario, study.StudySize()
    )


def test_study_specs_cover_every_method_model_and_seed_at_5_laps():
    preset, specs = _full_specs()
    assert preset.seeds == (0, 1, 2)
    # 6 MPC methods x 2 models x 3 seeds + SAC and the driver once (deterministic)
    assert len(specs) == 6 * 2 * 3 + 2
    assert len({s.episode_id for s in specs}) == len(specs)
    assert {s.seed for s in specs if s.agent in study.BASELINES} == {0}
    for s in specs:
        assert s.env_kwargs["n_laps"] == 5 and s.env_kwargs["scenario"] == "validation"
        assert s.env_kwargs["max_episode_steps"] == s.steps == 6000
        assert s.env_kwargs.get("off_track", "reset") == "reset"
    oracle = [s for s in specs if s.table_updates.get("model") == "oracle"]
    assert len(oracle) == 18
    assert all(s.env_kwargs["observation"] == "full" for s in oracle)
    assert all(s.table_updates["config"]["num_samples"] == study.ORACLE_SAMPLES for s in oracle)
    learned = [s for s in specs if s.table_updates.get("model") == "learned"]
    assert all("num_samples" not in s.table_updates["config"] for s in learned)
    assert {s.agent for s in specs if "model" not in s.table_updates} == set(study.BASELINES)


def test_tuning_runs_another_friction_on_disjoint_seeds():
    size = study.StudySize()
    tuning = study.study_preset("validation", size, tuning=True)
    _, report = _full_specs()
    assert set(tuning.seeds).isdisjoint({s.seed for s in report})
    assert tuning.kwargs["scenario"] == "custom"
    tuned = friction_profile("custom", corner_mu=tuning.kwargs["corner_mu"], base_mu=0.85)
    assert tuned.corner_mu != friction_profile("validation").corner_mu
    grid_specs = study.make_specs(tuning, ["mppi"], ["learned"], "validation", size)
    assert all(s.env_kwargs["n_laps"] == 1 for s in grid_specs)


def test_the_grid_is_the_same_for_every_method_and_scales_noise_and_temperature():
    assert len(study.TUNING_GRID) == 6
    config = {"noise_sigma": [4.0, 3.0], "temperature": 15.0}
    over = study.grid_overrides(config, {"noise_scale": 2.0, "temperature_scale": 10.0})
    assert over == {"noise_sigma": [16.0, 12.0], "temperature": 150.0}


def test_appendix_sets_v_ref_on_cost_initial_action_and_driver():
    v = 60.0 / 3.6
    mppi = study.agent_updates("mppi", "learned", "appendix", study.StudySize())
    assert mppi["cost"]["v_ref"] == pytest.approx(v)
    assert mppi["config"]["prior_mean"] == [0.0, pytest.approx(v)]
    smppi = study.agent_updates("smppi", "learned", "appendix", study.StudySize())
    assert smppi["config"]["initial_action"] == [0.0, pytest.approx(v)]
    assert study.agent_updates("reference_driver", "none", "appendix", study.StudySize()) == {
        "v_max": pytest.approx(v)
    }
    _, specs = _full_specs("appendix")
    assert {s.env_kwargs["scenario"] for s in specs} == {"appendix"}
    with pytest.raises(ValueError, match="scenario must be one of"):
        study.study_preset("uniform", study.StudySize())
    with pytest.raises(ValueError, match="model must be one of"):
        study.agent_updates("mppi", "analytic", "validation", study.StudySize())


def test_rain_and_low_scenarios_run_their_presets_at_the_validation_speed():
    for scenario, preset in (("rain", "kart_rain"), ("low", "kart_low")):
        _, specs = _full_specs(scenario)
        kwargs = study.load_env_preset(preset).kwargs
        for s in specs:
            assert s.env_kwargs["n_laps"] == 5 and s.env_kwargs["scenario"] == kwargs["scenario"]
            assert s.env_kwargs.get("friction_change") == kwargs.get("friction_change")
        driver = study.agent_updates("reference_driver", "none", scenario, study.StudySize())
        assert driver == {"v_max": pytest.approx(40.0 / 3.6)}
    assert _full_specs("rain")[1][0].env_kwargs["friction_change"]["lap"] == 3


def test_compile_oracle_compiles_the_oracle_rows_twin_and_nothing_else():
    from smppi_gym.agents.factory import make_agent_from_table
    from smppi_gym.runner.specs import agent_table

    size = study.StudySize(compile_oracle=True)
    preset = study.study_preset("validation", size)
    specs = study.make_specs(preset, ["smppi", "sac"], ["learned", "oracle"], "validation", size)
    plain = study.make_specs(preset, ["smppi"], ["oracle"], "validation", study.StudySize())
    oracle = [s for s in specs if s.table_updates.get("model") == "oracle"]
    learned = [s for s in specs if s.table_updates.get("model") == "learned"]
    assert oracle and learned
    assert all(s.table_updates["model_options"] == {"compile": True} for s in oracle)
    assert all("model_options" not in s.table_updates for s in learned + plain)
    # The compiled rows are other episodes to the runner: a plain run's files are not reused.
    assert {s.fingerprint for s in oracle}.isdisjoint({s.fingerprint for s in plain})
    for spec, compiled in ((oracle[0], True), (plain[0], False)):
        agent = make_agent_from_table(spec.env_id, agent_table(spec), env_kwargs=spec.env_kwargs)
        twin = agent.controller.dynamics.__self__.twin  # type: ignore[attr-defined]
        # != rather than "is not": a bound method is a new object at every access.
        assert (twin._substep != twin._substep_eager) is compiled


def test_track_margin_reaches_every_mpc_cost_and_keeps_its_episodes_apart():
    size = study.StudySize(track_margin=1.0)
    preset = study.study_preset("validation", size)
    plain = study.make_specs(preset, ["smppi", "sac"], ["learned"], "validation", study.StudySize())
    margin = study.make_specs(preset, ["smppi", "sac"], ["learned"], "validation", size)
    assert {s.episode_id for s in plain}.isdisjoint({s.episode_id for s in margin})
    smppi = [s for s in margin if s.agent == "smppi"]
    assert smppi and all(s.table_updates["cost"]["track_margin"] == 1.0 for s in smppi)
    assert all("track_margin" not in s.table_updates.get("cost", {}) for s in plain)
    assert all(s.table_updates == {} for s in margin if s.agent == "sac")
    for bad in (-1.0, float("nan")):
        with pytest.raises(ValueError, match="track_margin"):
            study.study_preset("validation", study.StudySize(track_margin=bad))


def test_weights_reach_the_learned_rows_with_their_observation():
    size = study.StudySize(weights="vehicle_mlp_mu")
    preset = study.study_preset("validation", size)
    specs = study.make_specs(preset, ["smppi"], ["learned", "oracle"], "validation", size)
    learned = [s for s in specs if s.table_updates["model"] == "learned"]
    oracle = [s for s in specs if s.table_updates["model"] == "oracle"]
    assert all(s.table_updates["model_options"] == {"weights": "vehicle_mlp_mu"} for s in learned)
    assert all(s.env_kwargs["observation"] == "paper_mu" for s in learned)
    assert all("model_options" not in s.table_updates for s in oracle)
    assert all("vehicle_mlp_mu" in s.episode_id for s in specs)
    assert study.learned_observation("vehicle_mlp_paper") == "paper"
    with pytest.raises(ValueError, match="shipped vehicle model"):
        study.learned_observation("no_such_model")


def _row(laps=0, resets=0, lap_time=math.nan, progress=0.0):
    return {"laps": laps, "resets": resets, "lap_time_mean_s": lap_time, "progress_m": progress}


def test_tuning_score_orders_laps_then_resets_then_lap_time_then_progress():
    ranked = [
        [_row(laps=1, resets=3, lap_time=120.0)],
        [_row(laps=0, resets=0, progress=900.0)],
        [_row(laps=0, resets=1, progress=990.0)],
        [_row(laps=0, resets=1, progress=500.0)],
    ]
    scores = [study.tuning_score(r) for r in ranked]
    assert scores == sorted(scores)
    faster = study.tuning_score([_row(laps=1, lap_time=100.0)])
    assert faster < study.tuning_score([_row(laps=1, lap_time=110.0)])
    with pytest.raises(ValueError, match="at least one row"):
        study.tuning_score([])


def _lap(lap_time, steer=0.0, speed=0.0, resets=0):
    return {
        **_row(laps=1, resets=resets, lap_time=lap_time),
        "da_steer_rad": steer,
        "da_speed_mps": speed,
    }


def test_smoothness_is_the_mean_step_change_over_each_action_range():
    assert study.smoothness([_lap(90.0)]) == 0.0
    # steering bang-bang over its 16 rad, speed still: 1; halved by a still second seed
    assert study.smoothness([_lap(90.0, steer=16.0)]) == pytest.approx(1.0)
    assert study.smoothness([_lap(90.0, steer=16.0), _lap(90.0)]) == pytest.approx(0.5)
    assert study.smoothness([_lap(90.0, steer=1.6, speed=3.0)]) == pytest.approx(0.2)
    with pytest.raises(ValueError, match="at least one row"):
        study.smoothness([])


def test_smooth_rule_takes_the_smoothest_point_within_two_percent_of_the_fastest():
    fastest, near, far, rough = 100.0, 101.9, 102.1, 100.5
    points = {
        0: [_lap(fastest, steer=4.0)],
        1: [_lap(near, steer=1.0)],  # within 2 %: smoother, so the smooth rule takes it
        2: [_lap(far, steer=0.1)],  # smoother still, but 2.1 % slower
        3: [_lap(rough, steer=8.0)],
        4: [_lap(fastest - 5.0, steer=0.0, resets=1)],  # fastest and smoothest, with a reset
    }
    assert study.choose_point(points) == 0  # the lap-time rule
    assert study.choose_point(points, "smooth") == 1
    # a smoothness tie falls back to the lap-time score
    tie = {0: [_lap(101.0, steer=1.0)], 1: [_lap(100.5, steer=1.0)]}
    assert study.choose_point(tie, "smooth") == 1
    # no point laps: nothing to compare lap times with, so the lap-time rule decides
    stuck = {0: [_row(progress=500.0)], 1: [_row(progress=900.0)]}
    assert study.choose_point(stuck, "smooth") == study.choose_point(stuck) == 1
    with pytest.raises(ValueError, match="tuning rule must be one of"):
        study.choose_point(points, "fastest")
    with pytest.raises(ValueError, match="at least one grid point"):
        study.choose_point({}, "smooth")


def test_cli_tuning_rules_are_the_studys():
    from smppi_gym import cli
    from smppi_gym.cli.studies import KART_TUNING_RULES

    assert tuple(study.TUNING_RULES) == KART_TUNING_RULES
    args = cli.build_parser().parse_args(["kart-study", "--tune", "--tuning-rule", "smooth"])
    assert args.tuning_rule == "smooth"
    # without --tune it would pick nothing: refused, not silently ignored
    assert cli.main(["kart-study", "--tuning-rule", "smooth", "--out", "unused"]) == 2


def test_table_has_our_rows_and_the_papers():
    base = {
        "method": "smppi",
        "label": "SMPPI",
        "model": "learned",
        **{k: 1.0 for _, k, _ in study_columns()},
        **{f"C{c}_min_speed_kmh": 20.0 for c in range(1, 7)},
        **{f"C{c}_max_slip_deg": 5.0 for c in range(1, 7)},
    }
    rows = [base, {**base, "C3_s": math.nan}]
    table = markdown_table(rows, "test")
    for label in PAPER_CORNER_TIMES:
        assert f"| paper: {label} | CarMaker |" in table
    assert "| SMPPI | learned | 2 |" in table
    assert "1.00 (1/2)" in table  # C3 completed on one seed of two
    assert "24.71 / 5.34" in table  # the paper's SMPPI w/ Omega C1 min speed / max slip
    assert cell([math.nan, math.nan], 2) == "N/A"


def study_columns():
    from smppi_gym.studies.kart_report import MAIN_COLUMNS

    return MAIN_COLUMNS


@pytest.fixture(scope="module")
def quick_mpc_episode():
    preset = study.study_preset("validation", study.QUICK, [3])
    (spec,) = study.make_specs(preset, ["smppi"], ["learned"], "validation", study.QUICK)
    return run_spec(spec)


def test_replaying_the_recorded_actions_reproduces_the_trajectory(quick_mpc_episode):
    states, frames = replay(quick_mpc_episode, render=True, frame_every=50)
    np.testing.assert_array_equal(states, quick_mpc_episode.states)
    assert len(frames) == 3 and frames[0].ndim == 3 and frames[0].shape[2] == 3
    jumps = reset_steps(quick_mpc_episode.states)
    assert len(jumps) == quick_mpc_episode.scores["resets"]


def test_row_reports_physical_smoothness_and_plan_change(quick_mpc_episode):
    row = study.episode_row(quick_mpc_episode)
    a = quick_mpc_episode.actions
    assert row["da_steer_rad"] == pytest.approx(np.abs(np.diff(a[:, 0])).mean())
    assert row["plan_change_steer"] > 0 and row["act_ms_median"] > 0
    assert row["model"] == "learned" and row["steps"] == 150
    assert row["lap_times_s"] == "[]"  # 15 s: no lap finished
    provenance = (row["scenario"], row["weights"], row["track_margin_m"], row["tuning"])
    assert provenance == ("kart_study", "vehicle_mlp", 0.0, "preset")


class ScriptedDraws:
    """A generator stand-in for :func:`draw_friction`: each try's uniform draws are the next
    given row ``[corners (6), base]``, so a test picks which draws the rejection must catch."""

    def __init__(self, rows):
        self.rows, self.used = [np.asarray(r, dtype=np.float64) for r in rows], 0

    def uniform(self, low, high, size=None):
        if size is not None:  # the corners open each try
            self.used += 1
            return self.rows[self.used - 1][:size].copy()
        return float(self.rows[self.used - 1][-1])


def test_a_draw_near_the_validation_friction_is_drawn_again():
    held = held_out_profiles()
    assert held.shape == (1, 7)
    validation = held[0]
    near = validation + 0.099 * np.array([1, -1, 1, -1, 1, -1, 1])  # max-norm 0.099 < 0.1
    far = validation.copy()
    far[2] += 0.15  # one value 0.15 away: max-norm 0.15 >= 0.1
    draws = ScriptedDraws([validation, near, far])
    corners, base = draw_friction(draws, (0.4, 1.0), (0.6, 1.0), held, 0.1)
    assert draws.used == 3 and np.append(corners, base).tolist() == far.tolist()
    # with no held-out profile nothing is rejected: the first draw stands
    first = ScriptedDraws([validation])
    assert draw_friction(first, (0.4, 1.0), (0.6, 1.0), np.zeros((0, 7)), 0.1)[1] == 0.8
    # a range that only holds the validation profile cannot be drawn from
    with pytest.raises(ValueError, match="widen the ranges"):
        draw_friction(ScriptedDraws([validation] * 1000), (0.45, 0.95), (0.8, 0.8), held, 1.0)


def test_friction_draws_are_seeded():
    held = held_out_profiles()
    draws = [
        draw_friction(np.random.default_rng(7), (0.4, 1.0), (0.6, 1.0), held, 0.1) for _ in range(2)
    ]
    assert draws[0] == draws[1]
    assert draws[0] != draw_friction(np.random.default_rng(8), (0.4, 1.0), (0.6, 1.0), held, 0.1)


def test_random_friction_wrapper_rebuilds_the_env_at_each_reset():
    env = RandomCornerFriction(
        gym.make(KART_ID, observation="track", normalize_actions=True, max_episode_steps=7)
    )
    env.reset(seed=3)
    first = env.unwrapped.friction
    assert first.name == "custom" and env.spec.max_episode_steps == 7
    env.reset()
    assert env.unwrapped.friction != first
    again = RandomCornerFriction(gym.make(KART_ID, observation="track", normalize_actions=True))
    again.reset(seed=3)
    assert again.unwrapped.friction == first
    with pytest.raises(ValueError, match="corner_mu must be"):
        RandomCornerFriction(gym.make(KART_ID), corner_mu=(1.0, 0.5))


def test_training_wrapper_hook_and_its_errors():
    from smppi_gym.rl import TrainingConfig, load_wrapper, make_training_env

    cfg = TrainingConfig(
        episode_steps=5,
        wrapper="smppi_gym.suites.kart_friction:RandomCornerFriction",
        wrapper_kwargs={"corner_mu": [0.5, 0.6]},
    )
    env = make_training_env(KART_ID, {"observation": "track", "normalize_actions": True}, cfg, 1)
    assert max(env.unwrapped.friction.corner_mu) <= 0.6
    with pytest.raises(ValueError, match=r"training\.wrapper"):
        load_wrapper("smppi_gym.suites.kart_friction:Nope")


def test_grid_draws_stay_on_the_grid_and_off_the_validation_corners():
    held = held_out_profiles()
    grid = [0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]
    rng = np.random.default_rng(0)
    drawn = [draw_friction(rng, (0.3, 1.0), (0.3, 1.0), held, 0.1, 0.1) for _ in range(200)]
    values = [mu for corners, base in drawn for mu in (*corners, base)]
    assert set(values) == set(grid)  # exactly the grid's values (0.3 + 0.1 is 0.4), all of them
    assert not set(values) & set(held[0, :6].tolist())
    with pytest.raises(ValueError, match=r"grid_step 0\.3 must divide corner_mu's range"):
        draw_friction(rng, (0.3, 1.0), (0.3, 1.0), held, 0.1, 0.3)


def test_a_grid_through_a_validation_corner_value_is_refused():
    # 0.35 + k * 0.1 passes 0.45 ... 0.95: every validation corner would be trained on
    with pytest.raises(ValueError, match=r"held-out corner friction \[0\.45, 0\.55"):
        RandomCornerFriction(gym.make(KART_ID), corner_mu=(0.35, 0.95), grid_step=0.1)
    with pytest.raises(ValueError, match="grid_step must be a number > 0"):
        RandomCornerFriction(gym.make(KART_ID), corner_mu=(0.3, 1.0), grid_step=0.0)
    with pytest.raises(ValueError, match=r"must divide base_mu's range"):
        RandomCornerFriction(gym.make(KART_ID), base_mu=(0.6, 1.0), grid_step=0.3)


@pytest.mark.parametrize("preset", ["sac", "sac_heldout", "sac_blind"])
def test_the_held_out_sac_never_trains_or_selects_on_the_validation_friction(preset):
    """The frictions the SAC preset's training env really drives on (reset after reset, as
    `train-rl` builds it) and its selection env's: none within 0.1 (max-norm over the six corners
    and the base) of the validation profile, and the wrapper that draws them holds it out;
    sac_heldout's draw every value from {0.3, 0.4, ..., 1.0}, so no corner ever takes a
    validation corner's value."""
    pytest.importorskip("stable_baselines3")
    from smppi_gym.control.config import config_from_dict
    from smppi_gym.presets import load_agent_preset
    from smppi_gym.rl import TrainingConfig, make_training_env

    _, table = load_agent_preset(preset, KART_ID)
    assert "scenario" not in table["env_kwargs"]  # the env preset sets the reported friction
    cfg = config_from_dict(TrainingConfig, dict(table["training"]), source="training")
    validation = held_out_profiles(("validation",))[0]

    def distance(env):
        f = env.unwrapped.friction
        return float(np.abs(np.append(f.corner_mu, f.base_mu) - validation).max())

    env = make_training_env(KART_ID, dict(table["env_kwargs"]), cfg, seed=0)
    chain, inner = [], env
    while isinstance(inner, gym.Wrapper):
        chain.append(inner)
        inner = inner.env
    (wrapper,) = [w for w in chain if isinstance(w, RandomCornerFriction)]
    assert wrapper.min_distance >= 0.1 and validation.tolist() in wrapper.held_out.tolist()
    driven = []
    for _ in range(20):
        env.reset()
        env.step(env.action_space.sample())
        driven.append((env.unwrapped.friction, distance(env)))
    assert len({f for f, _ in driven}) == 20  # a fresh draw at every reset
    assert min(d for _, d in driven) >= 0.1
    if preset in ("sac_heldout", "sac_blind"):
        grid = {0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0}
        values = {mu for f, _ in driven for mu in (*f.corner_mu, f.base_mu)}
        assert values <= grid and len(values) == len(grid)
        assert not values & set(validation[:6].tolist())
    evaluation = gym.make(KART_ID, **{**table["env_kwargs"], **cfg.eval_env_kwargs})
    assert distance(evaluation) >= 0.1


def test_the_table_title_says_what_was_run_and_a_smoke_run_says_so():
    full = study.study_title(
        "validation",
        study.StudySize(),
        study.study_preset("validation", study.StudySize()),
        tuned=True,
    )
    assert full == (
        "KartTrack validation friction, 5 laps requested, 6000 steps (600 s), seeds [0, 1, 2] "
        "(tuned)"
    )
    quick = study.study_title(
        "validation", study.QUICK, study.study_preset("validation", study.QUICK, [0]), tuned=False
    )
    assert quick == (
        "Smoke run (--quick, not a result): KartTrack validation friction, 5 laps requested, "
        "150 steps (15 s), K = 64, T = 10, seeds [0] (preset settings)"
    )


def test_quick_study_end_to_end(tmp_path, capsys):
    out = tmp_path / "study"
    args = ["kart-study", "--quick", "--models", "learned", "--out", str(out)]
    args += ["--methods", "mppi", "smppi", "reference_driver", "--workers", "1", "--no-progress"]
    assert main(args) == 0
    folder = out / "validation"
    table = (folder / "table.md").read_text()
    assert "| MPPI | learned | 1 |" in table and "| reference driver | none | 1 |" in table
    assert (
        table.startswith("### Smoke run (--quick, not a result): ")
        and "cannot finish a lap" in table
    )
    for name in ("kart_paths_learned.png", "kart_commands_learned.png", "kart_corners_learned.png"):
        assert (folder / name).stat().st_size > 10_000
    from PIL import Image

    gif = Image.open(folder / "kart_mppi_smppi.gif")
    assert gif.n_frames > 10
    assert "wrote" in capsys.readouterr().out


ONE_LAP = study.StudySize(
    laps=1, steps=1100, num_samples=128, horizon=20, track_margin=1.0, weights="vehicle_mlp_mu"
)
"""A cheap study configuration that laps: SMPPI through the friction-aware model with a 1 m
track margin at K = 128, T = 20 (the study's: 10000, 40), one lap of the validation friction.
K = 64 laps too (97.1 s), K = 32 leaves the track; 128 keeps a margin over that edge."""


def _one_lap_terminating(size):
    """The SMPPI row of ``size`` (seed 0), ending at the first exit from the track."""
    preset = study.study_preset("validation", size, [0])
    preset = replace(preset, kwargs={**preset.kwargs, "off_track": "terminate"})
    (spec,) = study.make_specs(preset, ["smppi"], ["learned"], "validation", size)
    return run_spec(spec)


@pytest.mark.slow
def test_a_cheap_configuration_laps_and_a_controller_blind_to_its_costs_does_not(monkeypatch):
    """SMPPI must finish the lap without leaving the track (the episode would end there); with
    uniform sample weights (the controller ignores the costs) the same run leaves the track."""
    from smppi_gym.control.controllers import _Sampler

    lap = _one_lap_terminating(ONE_LAP)
    assert lap.scores["laps"] == 1 and lap.scores["resets"] == 0
    assert 91.4 < lap.scores["lap_time_mean_s"] < 110.0  # 91.4 s: the lap at the 40 km/h cap
    # the CSV row lists that lap's time (the per-lap column the pooled lap means come from)
    (lap_time,) = json.loads(study.episode_row(lap)["lap_times_s"])
    assert lap_time == pytest.approx(lap.scores["lap_time_mean_s"], abs=1e-3)

    def uniform(self, costs):
        return torch.full_like(costs, 1.0 / costs.numel()), False

    monkeypatch.setattr(_Sampler, "_weights", uniform)
    blind = _one_lap_terminating(ONE_LAP)
    # no lap, and the episode ended before the lap's step count: it left the track
    assert blind.scores["laps"] == 0 and len(blind.actions) < len(lap.actions)


def test_quick_tuning_writes_grid_and_chosen_points(tmp_path):
    size = study.StudySize(laps=1, num_samples=32, horizon=8, tuning_steps=15)
    result = study.tune(
        tmp_path, methods=["mppi"], size=size, seeds=[100], workers=1, progress=False
    )
    chosen = result["chosen"]["learned/mppi"]
    assert chosen["point"] in study.TUNING_GRID and len(chosen["scores"]) == 6
    best = min(chosen["scores"].values())
    assert chosen["score"] == best
    csv_text = (tmp_path / "validation" / "tuning.csv").read_text().splitlines()
    assert csv_text[0].startswith("grid,") and len(csv_text) == 7
    assert csv_text[0].endswith(",scenario,weights,track_margin_m,tuning")
    assert csv_text[1].endswith(",kart_tuning,vehicle_mlp,0.0,grid")
    tuned = load_tuned(tmp_path / "validation" / "tuning.json", "kart-study")
    assert tuned["learned/mppi"] == chosen["overrides"]
    assert json.loads((tmp_path / "validation" / "tuning.json").read_text())["seeds"] == [100]
    with pytest.raises(ValueError, match=r"not a kart-study tuning\.json"):
        load_tuned(Path(tmp_path / "missing.json"), "kart-study")
    # the smooth rule rescores the same grid (no episode reruns) into its own file
    episodes = sorted((tmp_path / "validation" / "tuning_episodes").glob("*.npz"))
    stamps = [f.stat().st_mtime_ns for f in episodes]
    smooth = study.tune(
        tmp_path, methods=["mppi"], size=size, seeds=[100], workers=1, progress=False, rule="smooth"
    )
    written = json.loads((tmp_path / "validation" / "tuning_smooth.json").read_text())
    assert written["rule"] == "smooth" and written["chosen"] == smooth["chosen"]
    assert set(smooth["chosen"]["learned/mppi"]["smoothness"]) == set(chosen["scores"])
    assert json.loads((tmp_path / "validation" / "tuning.json").read_text())["rule"] == "lap-time"
    assert [f.stat().st_mtime_ns for f in episodes] == stamps
    with pytest.raises(ValueError, match="tuning rule must be one of"):
        study.tune(tmp_path, methods=["mppi"], size=size, seeds=[100], workers=1, rule="x")


def test_eval_env_kwargs_may_not_change_the_policy_spaces(tmp_path):
    pytest.importorskip("stable_baselines3")
    from smppi_gym.rl import train

    with pytest.raises(ValueError, match="change the observation or action space"):
        train(
            KART_ID,
            "sac",
            training={"timesteps": 10, "eval_env_kwargs": {"observation": "paper"}},
            env_kwargs={"observation": "track", "normalize_actions": True},
            out=tmp_path / "p.pt",
            progress=False,
            verbose=False,
        )
    assert not (tmp_path / "p.pt").exists()


def test_the_study_env_ignores_the_seed_so_one_baseline_run_stands_for_all():
    """The premise of running SAC and the driver on one seed: the same actions from resets
    with different seeds give the same observations, rewards and resets."""
    import gymnasium as gym
    import numpy as np

    preset = study.study_preset("validation", study.StudySize())
    actions = np.random.default_rng(0).uniform([-8.0, 0.0], [8.0, 20.0], size=(120, 2))
    traces = []
    for seed in (0, 1):
        env = gym.make(study.STUDY_ENV_ID, **preset.kwargs)
        obs, _ = env.reset(seed=seed)
        trace = [obs]
        for a in actions:
            obs, reward, *_, info = env.step(a.astype(np.float32))
            trace += [obs, np.array([reward, info["resets"]])]
        env.close()
        traces.append(np.concatenate([np.ravel(x) for x in trace]))
    np.testing.assert_array_equal(traces[0], traces[1])


@pytest.mark.parametrize(
    ("preset", "policy"),
    [
        ("sac", "kart_track_sac"),
        ("sac_heldout", "kart_track_sac_heldout"),
        ("sac_blind", "kart_track_sac_blind"),
    ],
)
def test_a_shipped_kart_sac_was_trained_as_its_preset_says(preset, policy):
    """The shipped policy's metadata is its preset's recipe, key by key (friction draw included),
    and names the file's own sha256: retraining the preset retrains that policy."""
    from smppi_gym.presets import load_agent_preset
    from smppi_gym.weight_files import file_sha256

    _, table = load_agent_preset(preset, KART_ID)
    assert table["policy"] == policy
    folder = Path(smppi_gym.__file__).parent / "policies"
    meta = json.loads((folder / f"{policy}.json").read_text())
    assert meta["weights_sha256"] == file_sha256(folder / f"{policy}.pt")
    assert meta["env_kwargs"] == table["env_kwargs"] and meta["algo"] == table["algo"]
    assert {k: meta["hyperparams"][k] for k in table["hyperparams"]} == table["hyperparams"]
    assert {k: meta["training"][k] for k in table["training"]} == table["training"]


def test_the_sac_not_told_the_friction_cannot_see_it_ahead():
    """On two roads that differ only in C1 (from s = 30 m; 0.95 against 0.5), sac_blind acts
    bit-identically while the car is short of C1; sac_heldout, told the friction 40 m ahead,
    does not (so the test would fail for a policy that reads it)."""
    pytest.importorskip("stable_baselines3")
    from smppi_gym.agents import agent_env_kwargs, make_agent

    roads = [
        {"scenario": "validation"},
        {"corner_mu": [0.5, 0.85, 0.75, 0.65, 0.55, 0.45], "base_mu": 0.8, "scenario": "custom"},
    ]
    parted = {}
    for preset in ("sac_blind", "sac_heldout"):
        runs = []
        for road in roads:
            kwargs = agent_env_kwargs(KART_ID, preset, road)
            env, agent = gym.make(KART_ID, **kwargs), make_agent(KART_ID, preset, env_kwargs=kwargs)
            obs, info = env.reset(seed=0)
            agent.reset(seed=0)
            actions = []
            while info["s"] < 25.0:  # C1 starts at 30 m
                action = agent.act(obs, info)
                actions.append(action)
                obs, _, _, _, info = env.step(action)
            assert len(actions) >= 20
            runs.append(np.array(actions[:20]))
        parted[preset] = not np.array_equal(*runs)
    assert parted == {"sac_blind": False, "sac_heldout": True}
