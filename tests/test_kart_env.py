"""KartTrack-v0: checkers, bad input, off-track rule, laps, fuzz, vector parity, projection."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import smppi_gym
from smppi_gym.envs.kart.env import (
    HINT_WINDOW,
    OFF_TRACK_PENALTY,
    KartTrackEnv,
    TrackGeometry,
    plot_trajectories,
)
from smppi_gym.envs.kart.friction import friction_profile
from smppi_gym.envs.kart.track import make_track, unwrap_s
from smppi_gym.envs.kart.vector import KartTrackVectorEnv

ENV_ID = "smppi_gym/KartTrack-v0"
MODES = ("paper", "track", "full", "paper_mu", "track_history")
OBS_SIZE = {"paper": 6, "track": 15, "full": 10, "paper_mu": 10, "track_history": 44}


def _only_box_warnings(caught: list[warnings.WarningMessage]) -> list[str]:
    messages = [str(w.message) for w in caught]
    return [m for m in messages if "box" not in m.lower() and "action space" not in m.lower()]


def test_registration():
    smppi_gym.register_envs()
    smppi_gym.register_envs()
    spec = gym.spec(ENV_ID)
    assert spec.max_episode_steps == 5000
    assert spec.vector_entry_point == "smppi_gym.envs.kart.vector:KartTrackVectorEnv"


@pytest.mark.parametrize("normalize", [False, True])
@pytest.mark.parametrize("mode", MODES)
def test_checkers(mode, normalize):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = gym.make(
            ENV_ID, observation=mode, normalize_actions=normalize, render_mode="rgb_array"
        )
        check_env(env.unwrapped)
        sb3_check_env(KartTrackEnv(observation=mode, normalize_actions=normalize), warn=True)
    assert not _only_box_warnings(caught), _only_box_warnings(caught)
    if normalize:  # a [-1, 1] action box: no warning at all
        assert not [w for w in caught if "render" not in str(w.message)]
    assert env.observation_space.shape == (OBS_SIZE[mode],)


def test_checkers_open_area_and_cw():
    for kwargs in ({"open_area": True, "mu": 0.6}, {"direction": "cw", "scenario": "appendix"}):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            env = gym.make(ENV_ID, normalize_actions=True, observation="track", **kwargs)
            check_env(env.unwrapped)
        assert not _only_box_warnings(caught)


def test_obs_and_info_types_and_fresh_objects():
    env = KartTrackEnv()
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == (6,)
    keys = {"state", "s", "lateral", "mu", "slip_angle", "gear", "road_wheel_angle", "lap"}
    keys |= {"corner", "off_track", "resets", "progress", "time"}
    assert keys <= set(info)
    obs2, reward, terminated, truncated, info2 = env.step(np.array([0.0, 5.0]))
    assert type(reward) is float and type(terminated) is bool and type(truncated) is bool
    assert obs2 is not obs and info2["state"] is not info["state"]
    info2["state"][:] = 1e9  # mutating the copy leaves the env alone
    assert np.all(np.abs(env.state) < 1e6)
    assert info["s"] == 0.0 and info["corner"] == 6  # C6's zone runs 15 m past the line
    assert info2["mu"] == pytest.approx(0.45)


def test_full_observation_is_the_plant_state():
    env = KartTrackEnv(observation="full")
    env.reset(seed=0)
    for _ in range(30):
        obs, *_, info = env.step(np.array([1.0, 12.0]))
    state = info["state"]
    expected = state.copy()
    expected[2] = math.remainder(state[2], 2 * math.pi)
    np.testing.assert_allclose(obs, expected.astype(np.float32), rtol=1e-6, atol=1e-5)
    assert info["gear"] == int(state[8]) and info["road_wheel_angle"] == state[6]


def test_track_observation_features():
    env = KartTrackEnv(observation="track")
    obs, _ = env.reset(options={"s": 30.0, "lateral": 1.0})
    assert obs[0] == pytest.approx(1.0, abs=1e-5)  # lateral offset
    assert obs[1] == pytest.approx(0.0, abs=1e-6)  # heading error
    # curvature at s = 30, 40, 50, 70: straight, straight, C1 (R = 7, left; 45..65.8 m), S1
    np.testing.assert_allclose(obs[5:9], [0.0, 0.0, 1 / 7, 0.0], rtol=1e-6)
    # friction: zone C1 spans 30..80.8 m (0.95)
    np.testing.assert_allclose(obs[9:13], [0.95] * 4, rtol=1e-6)
    np.testing.assert_array_equal(obs[13:], [0.0, 0.0])
    obs, *_ = env.step(np.array([2.0, 3.0]))
    np.testing.assert_allclose(obs[13:], [2.0, 3.0])


def test_paper_mu_observation_is_the_paper_state_then_the_friction_ahead():
    envs = {m: KartTrackEnv(observation=m) for m in ("paper", "track", "paper_mu")}
    obs = {m: e.reset(options={"s": 10.0})[0] for m, e in envs.items()}
    for _ in range(25):  # through the start of C1 (30 m), where the friction ahead changes
        obs = {m: e.step(np.array([0.0, 12.0]))[0] for m, e in envs.items()}
    np.testing.assert_array_equal(obs["paper_mu"][:6], obs["paper"])
    np.testing.assert_array_equal(obs["paper_mu"][6:], obs["track"][9:13])
    assert len(set(obs["paper_mu"][6:].tolist())) > 1


def test_track_history_is_the_blind_track_observation_stacked_through_resets():
    """Newest first, the track observation without its friction values (indices 9-12), padded
    with the first observation after reset() and after an off-track reset, as gymnasium's
    FrameStackObservation pads; no value of it moves with the road friction ahead."""
    history, track = KartTrackEnv(observation="track_history"), KartTrackEnv(observation="track")
    # C1 (from s = 30 m) at 0.5 instead of 0.95: "track" sees it 40 m ahead, track_history never.
    wet_c1 = {"corner_mu": [0.5, 0.85, 0.75, 0.65, 0.55, 0.45], "base_mu": 0.8}
    wet = {m: KartTrackEnv("custom", observation=m, **wet_c1) for m in ("track", "track_history")}
    blind = np.r_[0:9, 13:15]

    def stacked(frames):  # oldest first in, newest first out
        return np.concatenate(frames[::-1])

    obs_h, _ = history.reset(seed=0)
    obs_t, _ = track.reset(seed=0)
    for env in wet.values():
        env.reset(seed=0)
    frames = [obs_t[blind]] * 4
    np.testing.assert_array_equal(obs_h, stacked(frames))
    resets = 0
    for k in range(300):
        a = np.array([4.0 * math.sin(0.03 * k), 14.0])
        obs_h, *_ = history.step(a)
        obs_t, _, _, _, info = track.step(a)
        frames = [obs_t[blind]] * 4 if info["off_track"] else [*frames[1:], obs_t[blind]]
        np.testing.assert_array_equal(obs_h, stacked(frames))
        resets = info["resets"]
        if k < 10:  # before C1 both cars drive alike on either friction
            wet_t, *_ = wet["track"].step(a)
            assert wet_t[12] == 0.5 and obs_t[12] == np.float32(0.95)  # 40 m ahead: C1
            np.testing.assert_array_equal(wet["track_history"].step(a)[0], obs_h)
    assert resets >= 1  # the comparison covered an off-track reset
    assert history.observation_space.shape == (44,)
    obs_h, _ = history.reset(seed=0)  # a used stack starts over
    np.testing.assert_array_equal(obs_h, np.tile(obs_h[:11], 4))


def test_seeded_determinism():
    def run(seed):
        env = KartTrackEnv(start_noise=0.5)
        obs, _ = env.reset(seed=seed)
        out = [obs]
        rng = np.random.default_rng(1)
        for _ in range(40):
            out.append(env.step(rng.uniform([-8, 0], [8, 20]))[0])
        return np.array(out)

    np.testing.assert_array_equal(run(3), run(3))
    assert not np.array_equal(run(3), run(4))


def test_non_finite_action_raises_and_leaves_state():
    env = KartTrackEnv(observation="track")
    env.reset(seed=0)
    env.step(np.array([0.5, 8.0]))
    before = (env.state.copy(), env.time, env.core.proj.copy(), env.core.prev_action.copy())
    for bad in ([np.nan, 1.0], [0.0, np.inf], [-np.inf, np.nan]):
        with pytest.raises(ValueError, match="finite"):
            env.step(np.array(bad))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))
    np.testing.assert_array_equal(env.state, before[0])
    assert env.time == before[1]
    np.testing.assert_array_equal(env.core.proj, before[2])
    np.testing.assert_array_equal(env.core.prev_action, before[3])


def test_out_of_range_actions_are_clipped():
    def states(actions, **kwargs):
        env = KartTrackEnv(**kwargs)
        env.reset(seed=0)
        for a in actions:
            env.step(np.array(a))
        return env.state

    np.testing.assert_array_equal(states([[100.0, 1e6]] * 5), states([[8.0, 30.0]] * 5))
    np.testing.assert_array_equal(states([[-1e9, -5.0]] * 5), states([[-8.0, 0.0]] * 5))
    norm = {"normalize_actions": True}
    np.testing.assert_array_equal(
        states([[3.0, -7.0]] * 5, **norm), states([[1.0, -1.0]] * 5, **norm)
    )
    # normalized [0, 0] is the middle of the physical box: steering 0, 15 m/s
    np.testing.assert_array_equal(states([[0.0, 0.0]] * 5, **norm), states([[0.0, 15.0]] * 5))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"scenario": "wet"}, "validation, appendix, uniform, custom"),
        ({"corner_mu": [0.9] * 5}, "6 values"),
        ({"scenario": "uniform", "mu": 0.0}, "mu must be finite and > 0"),
        ({"scenario": "uniform", "mu": -1.0}, "mu"),
        ({"scenario": "uniform"}, "needs the keyword mu"),
        ({"scenario": "custom", "corner_mu": [0.9] * 6, "base_mu": 0.0}, "base_mu"),
        ({"corner_mu": [0.9, 0.9, 0.9, 0.9, 0.9, math.nan]}, r"corner_mu\[5\]"),
        ({"mu": 0.5}, "uniform"),
        ({"open_area": True, "mu": 0.0}, "mu"),
        ({"observation": "pixels"}, "'paper', 'track', 'full'"),
        ({"off_track": "ignore"}, "'reset', 'terminate'"),
        ({"direction": "up"}, "'ccw', 'cw'"),
        ({"n_laps": 0}, "n_laps"),
        ({"render_mode": "human"}, "'rgb_array'"),
    ],
)
def test_bad_arguments_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        KartTrackEnv(**kwargs)


def test_bad_reset_options_raise():
    env = KartTrackEnv()
    with pytest.raises(ValueError, match="valid"):
        env.reset(options={"x": 1.0})
    with pytest.raises(ValueError, match="off the track"):
        env.reset(options={"lateral": 4.5})
    with pytest.raises(ValueError, match="finite"):
        env.reset(options={"s": math.nan})


def test_reset_options_place_the_car():
    env = KartTrackEnv()
    track = make_track()
    _, info = env.reset(options={"s": 500.0, "lateral": -1.5, "speed": 10.0})
    x, y = track.to_xy(500.0, -1.5)
    np.testing.assert_allclose(info["state"][:2], [x, y], atol=1e-9)
    assert info["s"] == pytest.approx(500.0) and info["lateral"] == pytest.approx(-1.5)
    assert info["state"][3] == 10.0 and info["gear"] == 3


def _drive_off(env):
    """Full throttle straight ahead: the car misses C1 and leaves the track."""
    for _ in range(300):
        obs, reward, terminated, _, info = env.step(np.array([0.0, 15.0]))
        if info["off_track"]:
            return obs, reward, terminated, info
    raise AssertionError("the car never left the track")


def test_leaving_the_track_resets_and_never_counts_a_lap():
    env = KartTrackEnv()
    obs0, _ = env.reset(seed=0)
    obs, reward, terminated, info = _drive_off(env)
    assert not terminated
    assert info["resets"] == 1 and info["lap"] == 0 and info["progress"] == 0.0
    assert reward < -OFF_TRACK_PENALTY + 60.0
    np.testing.assert_array_equal(obs, obs0)  # back at the start, standing
    assert info["s"] == 0.0 and info["state"][3] == 0.0
    assert env.core.lap_progress[0] == 0.0
    # Twice more: still no lap, and the env goes on from the start.
    for k in (2, 3):
        _, _, _, info = _drive_off(env)
        assert info["resets"] == k and info["lap"] == 0
    summary = env.episode_summary()
    assert summary["resets"] == 3 and summary["laps"] == 0 and summary["lap_times"] == []
    assert all(e["corner"] == 1 for e in summary["off_track_events"])
    assert summary["corner_times"][1] is None  # C1 never completed: N/A
    _, info = env.reset()
    assert info["resets"] == 0


def test_off_track_terminate_mode():
    env = KartTrackEnv(off_track="terminate")
    env.reset(seed=0)
    _, reward, terminated, info = _drive_off(env)
    assert terminated and info["resets"] == 1 and reward < 0.0
    assert abs(info["lateral"]) > 4.0  # the observation shows where it left
    assert info["episode_summary"]["laps"] == 0


def test_lap_counting_by_cumulative_progress():
    """Crossing the line does not count; a lap needs a full track length of progress."""
    from smppi_gym.agents.reference_driver import ReferenceDriver

    env = KartTrackEnv(n_laps=1)
    driver = ReferenceDriver(env.course, env.friction)  # through C6 (s = 984.6 .. 1016)
    obs, info = env.reset(options={"s": 1000.0, "speed": 10.0})
    laps = []
    for _ in range(30):  # crosses s = 0 after 16 m: not a lap
        obs, _, terminated, _, info = env.step(driver.act(obs, info))
        laps.append(info["lap"])
    assert laps == [0] * 30 and not terminated and info["resets"] == 0
    assert 20.0 < info["progress"] < 35.0 and info["s"] < 20.0


def test_corner_traversal_bookkeeping():
    """Drive through C1 on a scripted line: entry/exit times, min speed and slip recorded."""
    from smppi_gym.agents.reference_driver import ReferenceDriver

    env = KartTrackEnv()
    driver = ReferenceDriver(env.course, env.friction)
    obs, info = env.reset()
    for _ in range(150):
        obs, _, _, _, info = env.step(driver.act(obs, info))
    traversals = env.episode_summary()["traversals"]
    assert [t["corner"] for t in traversals][:1] == [1]
    t1 = traversals[0]
    assert 0.0 < t1["entry_time"] < t1["exit_time"] < env.time
    assert 0.0 < t1["min_speed"] < 40 / 3.6 and t1["max_slip"] > 0.0


# ---- fuzz ------------------------------------------------------------------------------------

FUZZ_CONFIGS = [
    {"scenario": "validation"},
    {"scenario": "appendix", "direction": "cw", "observation": "track"},
    {"scenario": "uniform", "mu": 0.3, "observation": "full"},
    {"scenario": "custom", "corner_mu": [0.2, 2.0, 0.5, 1.0, 0.1, 0.7], "base_mu": 1.2},
    {"open_area": True, "mu": 1.0, "observation": "track"},
    {"scenario": "validation", "normalize_actions": True, "off_track": "terminate"},
]
_FUZZ_ENVS = [KartTrackEnv(**cfg) for cfg in FUZZ_CONFIGS]
extreme = st.sampled_from([-1e9, -8.0, -1.0, 0.0, 1.0, 8.0, 30.0, 1e9])
value = st.one_of(st.floats(-50.0, 50.0, allow_nan=False), extreme)
actions = st.lists(st.tuples(value, value), min_size=1, max_size=120)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(idx=st.integers(0, len(FUZZ_CONFIGS) - 1), seq=actions, speed=st.floats(0.0, 30.0))
def test_fuzz_never_non_finite(idx, seq, speed):
    env = _FUZZ_ENVS[idx]
    obs, _ = env.reset(seed=idx, options={"speed": speed})
    for a in seq:
        obs, reward, terminated, _, info = env.step(np.array(a))
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(info["state"]))
        assert math.isfinite(reward)
        assert env.observation_space.contains(obs), (obs, env.observation_space)
        if terminated:
            obs, _ = env.reset(seed=idx)


def test_fuzz_long_random_runs_every_scenario():
    """A few thousand steps of bang-bang and random actions across every scenario."""
    rng = np.random.default_rng(0)
    for env in _FUZZ_ENVS:
        env.reset(seed=0, options={"speed": 20.0})
        low, high = env.action_space.low, env.action_space.high
        for k in range(500):
            a = rng.uniform(low, high) if k % 2 else np.where(rng.random(2) < 0.5, low, high)
            obs, _, terminated, _, info = env.step(a * (1.0 + 10.0 * (k % 7 == 0)))
            assert np.all(np.isfinite(obs)) and np.all(np.isfinite(info["state"]))
            if terminated:
                env.reset()


# ---- vector env --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs",
    [
        {"observation": "track"},
        {"observation": "paper", "normalize_actions": True, "direction": "cw"},
        {"observation": "full", "off_track": "terminate", "scenario": "appendix"},
        {"observation": "track", "open_area": True, "mu": 0.8},
        {"observation": "track_history", "normalize_actions": True},
    ],
)
def test_vector_env_n1_equals_single_env(kwargs):
    single = KartTrackEnv(**kwargs)
    vec = KartTrackVectorEnv(1, **kwargs)
    obs_s, _ = single.reset(seed=0)
    obs_v, _ = vec.reset(seed=0)
    np.testing.assert_array_equal(obs_v[0], obs_s)
    rng = np.random.default_rng(5)
    resets = 0
    for k in range(400):
        # Drive fast with a slow steering sweep so the car leaves the track now and then.
        a = np.array([4.0 * math.sin(0.03 * k) + rng.normal(0, 0.5), 14.0])
        if kwargs.get("normalize_actions"):
            a = np.array([a[0] / 8.0, a[1] / 15.0 - 1.0])
        obs_s, r_s, term_s, trunc_s, info_s = single.step(a)
        obs_v, r_v, term_v, trunc_v, info_v = vec.step(a[None, :])
        np.testing.assert_array_equal(obs_v[0], obs_s)
        np.testing.assert_array_equal(info_v["state"][0], info_s["state"])
        assert r_v[0] == r_s and bool(term_v[0]) == term_s and bool(trunc_v[0]) == trunc_s
        for key in ("s", "lateral", "mu", "lap", "corner", "off_track", "resets", "progress"):
            assert info_v[key][0] == info_s[key], key
        resets = info_s["resets"]
        if term_s:
            break
    if not kwargs.get("open_area"):
        assert resets >= 1  # the comparison covered an off-track event


def test_vector_env_autoreset_next_step_and_truncation():
    vec = gym.make_vec(ENV_ID, num_envs=3, off_track="terminate", max_episode_steps=400)
    assert isinstance(vec.unwrapped, KartTrackVectorEnv)
    assert vec.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    obs0, _ = vec.reset(seed=0)
    actions = np.array([[0.0, 15.0], [0.0, 0.0], [0.0, 0.0]])
    for _ in range(400):
        _, _, terminated, _, _ = vec.step(actions)
        if terminated[0]:
            break
    assert terminated[0] and not terminated[1:].any()
    obs, reward, terminated, _, info = vec.step(actions)
    np.testing.assert_array_equal(obs[0], obs0[0])  # reset this step, action ignored
    assert reward[0] == 0.0 and not terminated[0] and info["resets"][0] == 0
    with pytest.raises(ValueError, match="finite"):
        vec.step(np.full((3, 2), np.nan))
    vec2 = KartTrackVectorEnv(2, max_episode_steps=5)
    vec2.reset(seed=0)
    flags = [vec2.step(np.zeros((2, 2)))[3].tolist() for _ in range(5)]
    assert flags[-1] == [True, True] and not any(any(f) for f in flags[:-1])


# ---- geometry ----------------------------------------------------------------------------------


@pytest.mark.parametrize("direction", ["ccw", "cw"])
def test_numba_projection_equals_track_project(direction):
    track = make_track(direction)
    geometry = TrackGeometry(track, friction_profile())
    rng = np.random.default_rng(0)
    s = rng.uniform(0.0, track.length, 2000)
    lateral = rng.uniform(-9.0, 9.0, 2000)
    x, y = track.to_xy(s, lateral)
    hint = np.mod(s + rng.uniform(-30.0, 30.0, 2000), track.length)
    for use_hint in (False, True):
        h = hint if use_hint else None
        ref_s, ref_lat, ref_head = track.project(x, y, h, HINT_WINDOW)
        ref_off = track.off_track(x, y, h, HINT_WINDOW)
        got = np.array(
            [
                geometry.project(a, b, c if use_hint else None)
                for a, b, c in zip(x, y, hint, strict=True)
            ]
        ).T
        np.testing.assert_allclose(unwrap_s(ref_s, got[0], track.length), 0.0, atol=1e-9)
        np.testing.assert_allclose(got[1], ref_lat, atol=1e-9)
        np.testing.assert_allclose(unwrap_s(ref_head, got[2], 2 * math.pi), 0.0, atol=1e-12)
        np.testing.assert_array_equal(got[3] > track.half_width, ref_off)
    ks = rng.uniform(-100.0, 2 * track.length, 200)
    _, _, _, ref_k = track.centerline(ks)
    np.testing.assert_array_equal([geometry.curvature(v) for v in ks], ref_k)
    np.testing.assert_array_equal([geometry.zone(v) for v in ks], track.zone_at(ks))


# ---- rendering and plots ---------------------------------------------------------------------


def test_render_rgb_array():
    env = gym.make(ENV_ID, render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(20):
        env.step(np.array([0.0, 10.0]))
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert (np.all(frame == (20, 60, 200), axis=-1)).any()  # the car's body colour
    assert (np.all(frame == (220, 30, 30), axis=-1)).any()  # its path
    assert KartTrackEnv().render() is None
    open_env = KartTrackEnv(open_area=True, render_mode="rgb_array")
    open_env.reset()
    assert open_env.render().shape == (600, 600, 3)


def test_plot_trajectories():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    track = make_track()
    fig, ax = plt.subplots()
    xy = np.column_stack(track.to_xy(np.linspace(0, 500, 50), 1.0))
    xy[20] = np.nan
    mappable = plot_trajectories(ax, track, {"a": xy, "b": xy[::-1]})
    assert mappable is not None and len(ax.get_legend().get_texts()) == 2
    plt.close(fig)


def test_slip_angle_has_the_costs_speed_floor():
    """At rest (v_x = 0) the slip angle reads ~0, not ~90 deg: |v_x| is floored at the kart cost's
    0.5 m/s, in the info, the vector infos and the corner traversals' max slip."""
    from smppi_gym.envs.kart.laps import SLIP_SPEED_FLOOR
    from smppi_gym.envs.kart.task import KartCostWeights

    assert SLIP_SPEED_FLOOR == KartCostWeights().min_speed
    state = [10.0, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 1.0, 0.0]
    env = KartTrackEnv()
    _, info = env.reset(options={"state": state})
    assert info["slip_angle"] == pytest.approx(-math.atan(0.01 / 0.5))
    vec = KartTrackVectorEnv(1)
    _, infos = vec.reset()
    assert infos["slip_angle"][0] == 0.0
    for v_x, v_y in ((5.0, 0.3), (0.2, 0.01)):
        state[3:5] = [v_x, v_y]
        _, info = env.reset(options={"state": state})
        want = -math.atan2(v_y, max(v_x, 0.5))
        assert info["slip_angle"] == pytest.approx(want, abs=1e-15)
    # A standing start that pulls away: the episode's max slip stays small.
    env.reset()
    for _ in range(20):
        env.step(np.array([0.0, 3.0]))
    assert env.episode_summary()["max_slip"] < math.radians(5.0)
