"""KartTrack in the comparison runner: scores, figures, the reference-driver agent kind and the
shipped SAC policy."""

import math
from pathlib import Path
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest

import smppi_gym  # noqa: F401
from smppi_gym.agents import make_agent
from smppi_gym.agents.factory import agent_env_kwargs
from smppi_gym.agents.reference_driver import ReferenceDriver
from smppi_gym.compare import make_specs, run_comparison
from smppi_gym.presets import (
    EnvPreset,
    load_agent_file,
    load_agent_preset,
    load_env_preset,
    merge_env_kwargs,
    preset_names,
    resolve_agent_table,
)
from smppi_gym.suites.kart import score as kart_score

KART_ID = "smppi_gym/KartTrack-v0"
ROOT = Path(__file__).resolve().parent.parent
SCORE_COLUMNS = [
    "laps",
    "lap_time_mean_s",
    "resets",
    *[f"C{c}_s" for c in range(1, 7)],
    "min_speed_mps",
    "max_slip_deg",
]


def test_kart_scorer_columns_on_a_tiny_truncated_run(tmp_path):
    result = run_comparison("kart_tiny", ["reference_driver"], tmp_path, workers=1, progress=False)
    assert not result.failures
    import csv

    rows = list(csv.DictReader((tmp_path / "episodes.csv").open()))
    assert len(rows) == 1
    row = rows[0]
    for col in [*SCORE_COLUMNS, "act_ms_mean", "act_ms_median"]:
        assert col in row
    assert float(row["steps"]) == 150 and float(row["laps"]) == 0 and float(row["resets"]) == 0
    assert math.isnan(float(row["lap_time_mean_s"]))
    assert 4.0 < float(row["C1_s"]) < 8.0  # C1 is 15 s in
    assert all(math.isnan(float(row[f"C{c}_s"])) for c in range(2, 7))
    assert float(row["act_ms_mean"]) > 0
    header = result.table.splitlines()[0]
    for h in ("laps", "lap time s", "resets", "C1 s", "C6 s", "act ms (median)"):
        assert h in header
    assert "N/A" in result.table.splitlines()[2]
    for fig in ("kart_trajectories.png", "kart_corners.png", "costs.png"):
        assert (tmp_path / fig).stat().st_size > 1000


def test_kart_scorer_reads_a_lap_summary():
    summary = {
        "laps": 1,
        "mean_lap_time": 98.5,
        "resets": 2,
        "corner_times": {"1": 5.9, "2": 6.3, "3": None, "4": 6.7, "5": 7.2, "6": None},
        "min_speed": 6.4,
        "max_slip": math.radians(10.0),
    }
    scores = kart_score(SimpleNamespace(env_summary=summary))
    assert list(scores) == SCORE_COLUMNS
    assert scores["laps"] == 1 and scores["resets"] == 2 and scores["lap_time_mean_s"] == 98.5
    assert scores["C2_s"] == 6.3 and math.isnan(scores["C3_s"]) and math.isnan(scores["C6_s"])
    assert scores["max_slip_deg"] == pytest.approx(10.0)
    with pytest.raises(ValueError, match="episode summary"):
        kart_score(SimpleNamespace(env_summary=None))


def test_reference_driver_kind_builds_from_its_presets():
    aware = make_agent(KART_ID, "reference_driver", env_kwargs={"scenario": "validation"})
    blind = make_agent(KART_ID, "reference_driver_blind")
    assert isinstance(aware, ReferenceDriver) and isinstance(blind, ReferenceDriver)
    assert aware.friction_aware and not blind.friction_aware
    assert aware.v_max == pytest.approx(40 / 3.6) and aware.name == "reference_driver"
    env = gym.make(KART_ID)
    obs, info = env.reset(seed=0)
    a = aware.act(obs, info)
    assert a.shape == (2,) and env.action_space.contains(a.astype(np.float32))
    with pytest.raises(ValueError, match="observation='paper'"):
        make_agent(KART_ID, "reference_driver", env_kwargs={"observation": "track"})
    with pytest.raises(ValueError, match="KartTrack"):
        make_agent("smppi_gym/PendulumSwingUp-v0", "reference_driver")


@pytest.mark.parametrize("name", ["reference_driver", "reference_driver_blind", "sac"])
def test_kart_agent_presets_resolve_by_name_as_from_their_file(name):
    from_file = resolve_agent_table(
        load_agent_file(ROOT / "agents" / f"{name}.toml"), KART_ID, name
    )
    assert load_agent_preset(name, KART_ID) == (name, from_file)


@pytest.mark.parametrize("name", ["kart_validation", "kart_tiny", "kart_mpc_short"])
def test_kart_env_presets_are_shipped(name):
    assert name in preset_names("envs")
    assert load_env_preset(str(ROOT / "envs" / f"{name}.toml")).__dict__ | {"name": name} == (
        load_env_preset(name).__dict__
    )


@pytest.fixture(scope="module")
def kart_env():
    pytest.importorskip("stable_baselines3")
    kwargs = agent_env_kwargs(KART_ID, "sac", {"scenario": "validation"})
    assert kwargs["observation"] == "track" and kwargs["normalize_actions"] is True
    env = gym.make(KART_ID, **kwargs)
    yield env
    env.close()


def test_shipped_kart_policy_loads_and_acts_in_the_box(kart_env):
    from smppi_gym.agents import SB3Agent

    agent = SB3Agent.load(
        "kart_track_sac",
        observation_space=kart_env.observation_space,
        action_space=kart_env.action_space,
    )
    assert agent.env_kwargs["observation"] == "track"
    assert agent.env_kwargs["normalize_actions"] is True
    obs, info = kart_env.reset(seed=0)
    for _ in range(20):
        a = agent.act(obs, info)
        assert a.shape == (2,) and np.all(np.abs(a) <= 1.0)
        obs, _, _, _, info = kart_env.step(a)
    # the agent factory builds it from the preset, with its env kwargs merged in
    built = make_agent(KART_ID, "sac", env_kwargs={"n_laps": 1})
    np.testing.assert_array_equal(built.act(obs), agent.act(obs))


def test_shipped_kart_policy_refuses_a_mismatched_env(kart_env):
    from smppi_gym.agents import SB3Agent

    paper = gym.make(KART_ID)  # the paper observation: 6 values, physical actions
    with pytest.raises(ValueError, match=r"kart_track_sac\.pt: policy was trained on observation"):
        SB3Agent.load("kart_track_sac", observation_space=paper.observation_space)
    with pytest.raises(ValueError, match="trained for action space"):
        SB3Agent.load(
            "kart_track_sac",
            observation_space=kart_env.observation_space,
            action_space=paper.action_space,
        )
    with pytest.raises(ValueError, match="observation: trained 'track', env 'paper'"):
        SB3Agent.load("kart_track_sac", env_kwargs={"observation": "paper"})


def test_agent_env_kwargs_conflicting_with_the_env_preset_raise():
    preset = EnvPreset.from_dict(
        "odd", {"env_id": KART_ID, "kwargs": {"observation": "paper"}, "steps": 5}, "odd"
    )
    with pytest.raises(ValueError, match=r"agent 'sac' needs env kwarg observation='track'"):
        make_specs(preset, ["sac"])
    specs = make_specs(load_env_preset("kart_tiny"), ["reference_driver", "sac"])
    assert specs[0].env_kwargs == {"scenario": "validation", "n_laps": 1}
    assert specs[1].env_kwargs["observation"] == "track"
    assert merge_env_kwargs({"a": 1}, {"a": 1, "b": 2}) == {"a": 1, "b": 2}
