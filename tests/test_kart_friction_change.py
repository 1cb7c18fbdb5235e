"""KartTrack's friction change from the start of a lap on (``friction_change``): when it
switches, that it holds through an off-track reset, the vector env, the checkers, the rain and
low presets, the reference driver's plans and bad values."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import smppi_gym  # noqa: F401  (registers the env)
from smppi_gym.agents.factory import make_agent
from smppi_gym.agents.reference_driver import ReferenceDriver
from smppi_gym.envs.kart.env import KartTrackEnv
from smppi_gym.envs.kart.friction import friction_profile
from smppi_gym.envs.kart.scenario import FrictionChange, scenario_from_env_kwargs
from smppi_gym.envs.kart.vector import KartTrackVectorEnv
from smppi_gym.presets import load_env_preset
from smppi_gym.studies import kart as study

ENV_ID = "smppi_gym/KartTrack-v0"
WET = {"scenario": "custom", "corner_mu": [0.6, 0.55, 0.5, 0.45, 0.4, 0.35], "base_mu": 0.6}
CHANGE = {"lap": 2, **WET}


def _lap_then(env, driver, extra_steps=0):
    """Drive with ``driver`` until lap 1 completes (then ``extra_steps`` more); returns the
    infos of every step, the observations and the step index of the lap's end."""
    obs, info = env.reset(seed=0)
    infos, observations, lap_step = [info], [obs], None
    for k in range(1500):
        obs, _, _, _, info = env.step(driver.act(obs[:6], info))  # paper_mu: the six first
        infos.append(info)
        observations.append(obs)
        if lap_step is None and info["lap"] == 1:
            lap_step = k + 1
        if lap_step is not None and k + 1 >= lap_step + extra_steps:
            return infos, observations, lap_step
    raise AssertionError("the driver never completed a lap")


def test_the_switch_happens_at_the_start_of_lap_n_and_drives_on_the_new_friction():
    env = KartTrackEnv(n_laps=3, observation="paper_mu", friction_change=CHANGE)
    wet = friction_profile(**WET)
    driver = ReferenceDriver(env.course, env.friction)
    infos, observations, lap_step = _lap_then(env, driver)
    profiles = [i["friction_profile"] for i in infos]
    # Profile 0 through the step that completes lap 1; profile 1 from there on.
    assert profiles == [0] * lap_step + [1]
    before, after = infos[lap_step - 1], infos[lap_step]
    assert before["mu"] == env.friction.zone_mu()[before["corner"]]
    assert after["mu"] == wet.zone_mu()[after["corner"]] != env.friction.zone_mu()[6]
    # The friction ahead in the observation is the new profile's.
    assert observations[lap_step][6] == pytest.approx(wet.zone_mu()[after["corner"]])
    assert observations[lap_step - 1][6] == pytest.approx(env.friction.zone_mu()[6])
    # The step after the switch is the plant on the new friction: the same state stepped in an
    # env that has the wet profile from the start gives the same next state.
    reference = KartTrackEnv(n_laps=3, **WET)
    reference.reset(options={"state": after["state"]})
    action = np.array([0.5, 12.0])
    _, _, _, _, changed = env.step(action)
    _, _, _, _, plain = reference.step(action)
    np.testing.assert_allclose(changed["state"], plain["state"], rtol=0, atol=1e-12)
    summary = env.episode_summary()
    assert summary["friction_change_time"] == pytest.approx(summary["lap_times"][0])


def test_the_switch_holds_after_an_off_track_reset_and_reset_starts_dry_again():
    env = KartTrackEnv(n_laps=3, friction_change=CHANGE)
    driver = ReferenceDriver(env.course, env.friction)
    infos, _, _ = _lap_then(env, driver)
    assert infos[-1]["friction_profile"] == 1
    for _ in range(300):  # full throttle straight ahead: misses C1 and leaves the track
        _, _, _, _, info = env.step(np.array([0.0, 15.0]))
        if info["off_track"]:
            break
    assert info["off_track"] and info["resets"] == 1 and info["lap"] == 1
    assert info["s"] == 0.0 and info["state"][3] == 0.0  # back at the start, standing
    assert info["friction_profile"] == 1 and info["mu"] == WET["corner_mu"][5]  # C6, wet
    _, info = env.reset()
    assert info["friction_profile"] == 0 and info["mu"] == env.friction.corner_mu[5]
    assert env.episode_summary()["friction_change_time"] is None


def test_vector_env_applies_the_change_per_car_like_the_single_env():
    single = KartTrackEnv(n_laps=2, observation="paper_mu", friction_change=CHANGE)
    vec = KartTrackVectorEnv(2, n_laps=2, observation="paper_mu", friction_change=CHANGE)
    driver = ReferenceDriver(single.course, single.friction)
    obs_s, info_s = single.reset(seed=0)
    obs_v, _ = vec.reset(seed=0)
    switched = False
    for _ in range(1200):
        action = driver.act(obs_s[:6], info_s)
        obs_s, _, _, _, info_s = single.step(action)
        obs_v, _, _, _, info_v = vec.step(np.stack([action, np.zeros(2)]))  # car 1 stands
        np.testing.assert_array_equal(obs_v[0], obs_s)
        for key in ("mu", "lap", "friction_profile", "resets"):
            assert info_v[key][0] == info_s[key], key
        assert info_v["friction_profile"][1] == 0
        if info_s["friction_profile"] == 1:
            switched = True
            break
    assert switched and info_v["mu"][0] != info_v["mu"][1]


def test_check_env_passes_with_the_change():
    for kwargs in ({}, {"observation": "paper_mu", "normalize_actions": False}):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            env = gym.make(ENV_ID, **{"normalize_actions": True, **kwargs}, friction_change=CHANGE)
            check_env(env.unwrapped)
        assert not [w for w in caught if "box" not in str(w.message).lower()]


def test_rain_and_low_presets_load_and_build():
    rain = load_env_preset("kart_rain")
    env = gym.make(rain.env_id, **rain.kwargs)
    scenario = env.unwrapped.scenario
    assert scenario.friction == friction_profile("validation") and env.unwrapped.n_laps == 5
    change = scenario.friction_change
    assert change.lap == 3
    expected = [0.7125, 0.6375, 0.5625, 0.4875, 0.4125, 0.3375]
    assert list(change.friction.corner_mu) == expected
    dry = scenario.friction
    np.testing.assert_allclose(change.friction.zone_mu(), 0.75 * dry.zone_mu(), atol=1e-12)
    low = load_env_preset("kart_low")
    env = gym.make(low.env_id, **low.kwargs)
    scenario = env.unwrapped.scenario
    assert scenario.friction.zone_mu().tolist() == [0.5] * 7
    assert scenario.friction_change is None and scenario.course.direction == "ccw"
    assert env.unwrapped.n_laps == 5
    for name in ("rain", "low"):
        preset = study.study_preset(name, study.StudySize())
        assert preset.kwargs["n_laps"] == 5 and preset.seeds == (0, 1, 2)
        assert scenario_from_env_kwargs(preset.kwargs).friction_change == (
            change if name == "rain" else None
        )


def test_the_reference_driver_replans_at_the_switch():
    kwargs = {"n_laps": 3, "friction_change": CHANGE}
    driver = make_agent(ENV_ID, "reference_driver", env_kwargs=kwargs)
    assert isinstance(driver, ReferenceDriver) and len(driver.plans) == 2
    env = KartTrackEnv(**kwargs)
    c5 = env.course.corner_zones[4]
    mid = 0.5 * (c5.arc_start + c5.arc_end)
    obs, info = env.reset(seed=0)
    driver.reset(0)
    dry = driver.planned_speed(mid)
    profiles = []
    for _ in range(1300):
        obs, _, _, _, info = env.step(driver.act(obs, info))
        profiles.append(driver.profile)
        if info["friction_profile"] == 1:
            driver.act(obs, info)
            break
    assert profiles[-1] == 0 and driver.profile == 1  # it follows the env's switch
    wet = driver.planned_speed(mid)
    assert wet == pytest.approx(0.9 * math.sqrt(0.4 * 9.81 * c5.radius), rel=1e-6)
    assert wet < dry
    assert not np.array_equal(driver.plans[0][1], driver.plans[1][1])
    driver.reset(0)
    assert driver.profile == 0 and driver.planned_speed(mid) == dry
    with pytest.raises(ValueError, match="friction_profile"):
        driver.act(obs, {**info, "friction_profile": 2})
    with pytest.raises(TypeError, match="FrictionChange"):
        ReferenceDriver(env.course, env.friction, friction_change=CHANGE)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("change", "error", "match"),
    [
        (3, TypeError, "friction_change must be a mapping"),
        ({"scenario": "uniform", "mu": 0.5}, ValueError, "needs 'lap'"),
        ({"lap": 1, **WET}, ValueError, r"friction_change.lap must be an integer >= 2"),
        ({"lap": 2.5, **WET}, TypeError, "friction_change.lap"),
        ({"lap": 4, **WET}, ValueError, r"friction_change.lap must lie in \[2, n_laps = 3\]"),
        ({"lap": 2, "scenario": "wet"}, ValueError, "friction_change.scenario must be one of"),
        ({"lap": 2, "scenario": "uniform"}, ValueError, "friction_change: .*needs the keyword mu"),
        ({"lap": 2, "corner_mu": [0.5] * 5, "base_mu": 0.5}, ValueError, "6 values"),
        (
            {"lap": 2, "corner_mu": [0.5] * 5 + [math.nan], "base_mu": 0.5},
            ValueError,
            r"friction_change.corner_mu\[5\]",
        ),
        ({"lap": 2, "scenario": "uniform", "mu": 3.0}, ValueError, "friction_change.mu must lie"),
        ({"lap": 2, "base_mu": "0.5", "corner_mu": [0.5] * 6}, TypeError, "base_mu"),
        ({"lap": 2, "wet": True, **WET}, ValueError, r"unknown keys \['wet'\]"),
    ],
)
def test_bad_friction_change_raises_naming_the_field(change, error, match):
    with pytest.raises(error, match=match):
        KartTrackEnv(n_laps=3, friction_change=change)
    with pytest.raises(error, match=match):
        KartTrackVectorEnv(2, n_laps=3, friction_change=change)


def test_friction_change_is_for_the_circuit_only():
    with pytest.raises(ValueError, match="open_area"):
        KartTrackEnv(open_area=True, mu=0.8, friction_change={"lap": 2, **WET})
    change = FrictionChange(2, friction_profile("uniform", mu=0.5))
    assert KartTrackEnv(n_laps=2, friction_change=change).friction_change is change


def test_the_oracle_mpc_refuses_a_friction_change_it_cannot_follow():
    """The oracle twin plans on one static friction map: with a change it would plan on the
    wrong road from lap N on, so the factory refuses it; the learned model's agent builds."""
    from smppi_gym.agents.factory import make_mpc_agent
    from smppi_gym.presets import load_agent_preset

    _, table = load_agent_preset("smppi", ENV_ID)
    small = {"num_samples": 16, "horizon": 4}
    kwargs = {"n_laps": 3, "friction_change": CHANGE}
    with pytest.raises(ValueError, match=r"oracle model .* friction_change"):
        make_mpc_agent(
            ENV_ID,
            dict(table, model="oracle"),
            overrides=small,
            env_kwargs={**kwargs, "observation": "full"},
        )
    assert make_mpc_agent(ENV_ID, table, overrides=small, env_kwargs=kwargs) is not None
