"""The reference driver: drives the circuit, and friction-blind planning leaves it at C5."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import smppi_gym  # noqa: F401
from smppi_gym.agents.base import Agent
from smppi_gym.agents.reference_driver import ReferenceDriver, format_table, main, run_episode
from smppi_gym.envs.kart.env import KartTrackEnv

ENV_ID = "smppi_gym/KartTrack-v0"


def _driver(env, aware=True, **kwargs):
    return ReferenceDriver(env.unwrapped.course, env.unwrapped.friction, aware, **kwargs)


def test_protocol_and_bad_input():
    env = KartTrackEnv()
    driver = _driver(env)
    assert isinstance(driver, Agent) and driver.name == "reference_driver"
    assert _driver(env, aware=False).name == "reference_driver_blind"
    with pytest.raises(ValueError, match=r"\(6,\)"):
        driver.act(np.zeros(10))
    with pytest.raises(ValueError, match="v_max"):
        _driver(env, v_max=0.0)
    obs, _ = env.reset()
    action = driver.act(obs)  # works without info
    assert action.shape == (2,) and env.action_space.contains(action.astype(np.float32))


def test_speed_plan_respects_grip_and_cap():
    env = KartTrackEnv()
    aware, blind = _driver(env), _driver(env, aware=False)
    track = env.course
    assert aware.plan_v.max() <= 40 / 3.6 + 1e-12
    for zone in track.corner_zones:
        mid = 0.5 * (zone.arc_start + zone.arc_end)
        mu = env.friction.corner_mu[zone.corner_id - 1]
        assert aware.planned_speed(mid) <= math.sqrt(mu * 9.81 * zone.radius) + 1e-9
    assert np.all(blind.plan_v >= aware.plan_v - 1e-12)
    assert blind.planned_speed(687.0) > aware.planned_speed(687.0) + 1.0  # C5, mu 0.55


def test_friction_aware_driver_laps_without_resets():
    env = gym.make(ENV_ID, n_laps=2)
    summary, path = run_episode(_driver(env), env)
    assert summary["laps"] == 2 and summary["resets"] == 0
    assert len(summary["lap_times"]) == 2 and all(80.0 < t < 130.0 for t in summary["lap_times"])
    # C6's zone runs past the line: the episode ends inside its second pass.
    assert summary["corner_traversals"] == {1: 2, 2: 2, 3: 2, 4: 2, 5: 2, 6: 1}
    assert all(summary["corner_times"][c] > 0.0 for c in range(1, 7))
    assert all(0.0 < summary["corner_min_speed"][c] < 40 / 3.6 for c in range(1, 7))
    assert 0.0 < summary["max_slip"] < 0.5
    assert path.shape[1] == 2 and np.all(np.isfinite(path))


def test_friction_blind_driver_leaves_the_track_at_a_sharp_corner():
    env = gym.make(ENV_ID, n_laps=1, max_episode_steps=900)
    summary, path = run_episode(_driver(env, aware=False), env)
    assert summary["resets"] > 0 and summary["laps"] == 0
    assert summary["off_track_events"][0]["corner"] == 5  # C5: R = 10 m, mu = 0.55
    assert summary["corner_times"][5] is None  # never completed: N/A
    assert np.isnan(path).any()  # the path breaks at the reset
    table = format_table([("blind", summary)])
    assert "N/A" in table and table.count("\n") == 2


def test_demo_cli_writes_figure(tmp_path, capsys):
    out = tmp_path / "driver.png"
    main(["--out", str(out), "--laps", "1"])
    assert out.stat().st_size > 10_000
    printed = capsys.readouterr().out
    assert "friction-aware" in printed and "friction-blind" in printed
