"""KartTrack-v0 bad input (issue 11 item 4): friction range, bool kwargs, reset options."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from smppi_gym.envs.kart.env import KartTrackEnv
from smppi_gym.envs.kart.scenario import make_scenario
from smppi_gym.envs.kart.vector import KartTrackVectorEnv
from smppi_gym.envs.kart.vehicle import VehicleParams


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"scenario": "uniform", "mu": 2.5}, "mu"),
        ({"scenario": "uniform", "mu": 100.0}, "mu"),
        ({"scenario": "uniform", "mu": 0.01}, "mu"),
        ({"open_area": True, "mu": 5.0}, "mu"),
        ({"corner_mu": [0.9, 0.9, 3.0, 0.9, 0.9, 0.9]}, "corner_mu[2]"),
        ({"scenario": "custom", "corner_mu": [0.9] * 6, "base_mu": 0.04}, "base_mu"),
        ({"base_mu": 2.01}, "base_mu"),
    ],
)
def test_friction_outside_the_car_models_range_is_rejected(kwargs, field):
    """The plant clips mu to [mu_min, mu_max] = [0.05, 2]: a value outside would be reported in
    the info and observation but never driven on (mu = 2, 5, 100 gave identical runs)."""
    for make in (lambda: KartTrackEnv(**kwargs), lambda: KartTrackVectorEnv(2, **kwargs)):
        with pytest.raises(ValueError, match=re.escape(field) + r".*\[0\.05, 2\.0\]"):
            make()
    # The range comes from the plant's parameters, not a constant.
    wide = VehicleParams(mu_max=200.0, mu_min=0.001)
    assert make_scenario(**kwargs, params=wide).params is wide


def test_friction_at_the_range_ends_is_accepted():
    for mu in (0.05, 2.0):
        _, info = KartTrackEnv("uniform", mu=mu).reset()
        assert info["mu"] == mu


@pytest.mark.parametrize("field", ["normalize_actions", "open_area"])
@pytest.mark.parametrize("value", ["false", "no", "0", "", 0, 1, None, 1.0])
def test_bool_kwargs_take_only_bools(field, value):
    for make in (KartTrackEnv, lambda **kw: KartTrackVectorEnv(2, **kw)):
        with pytest.raises(TypeError, match=f"{field} must be a bool"):
            make(**{field: value})


def test_bool_kwargs_accept_numpy_bools():
    env = KartTrackEnv(normalize_actions=np.bool_(True), open_area=np.bool_(False))
    assert env.normalize_actions is True and env.open_area is False


@pytest.mark.parametrize(
    ("options", "field"),
    [
        ({"state": [10.0, 0.0, 0.0, 5.0, 0, 0, 0, 0, 99.0, 0]}, r"state\[8\] \(gear\)"),
        ({"state": [10.0, 0.0, 0.0, 5.0, 0, 0, 0, 0, 2.5, 0]}, r"state\[8\] \(gear\)"),
        ({"state": [10.0, 0.0, 0.0, -20.0, 0, 0, 0, 0, 1.0, 0]}, r"state\[3\] \(v_x\)"),
        ({"state": [10.0, 0.0, 0.0, 1e9, 0, 0, 0, 0, 1.0, 0]}, r"state\[3\] \(v_x\)"),
        ({"state": [10.0, 0.0, 0.0, 5.0, 1e9, 0, 0, 0, 1.0, 0]}, r"state\[4\] \(v_y\)"),
        ({"state": [10.0, 0.0, 0.0, 5.0, 0, 0, 0, 0, 1.0, -1.0]}, r"state\[9\]"),
        ({"state": [10.0, 700.0, 0.0, 5.0, 0, 0, 0, 0, 1.0, 0]}, "on the track"),
        ({"state": [10.0, 0.0, 0.0]}, "10 finite values"),
        ({"state": "abc"}, "state must be"),
        ({"speed": 1e9}, "speed must lie in"),
        ({"speed": -1.0}, "speed must lie in"),
        ({"lateral": 700.0}, "lateral"),
        ({"heading": "0.1"}, "heading must be a real number"),
        ({"s": True}, "s must be a real number"),
        ({"s": math.inf}, "s must be finite"),
        ({"state": [10.0, 0.0, 0.0, 5.0, 0, 0, 0, 0, 1.0, 0], "s": 3.0}, "alone"),
    ],
)
def test_reset_options_outside_the_valid_set_are_rejected(options, field):
    env = KartTrackEnv(observation="full")
    env.reset(seed=0)
    env.step(np.array([0.5, 8.0]))
    before = (env.state.copy(), env.time, env.np_random.bit_generator.state)
    with pytest.raises((ValueError, TypeError), match=field):
        env.reset(seed=5, options=options)
    # Untouched: no reseed, same car, same time.
    np.testing.assert_array_equal(env.state, before[0])
    assert env.time == before[1] and env.np_random.bit_generator.state == before[2]


def test_valid_reset_state_gives_an_observation_in_the_space():
    env = KartTrackEnv(observation="full")
    obs, _ = env.reset(options={"state": [10.0, 2.0, 7.0, 5.0, 0.1, 0.05, 0.01, 0.2, 2.0, 0.0]})
    assert env.observation_space.contains(obs)


def test_vector_reset_options_checked_by_name():
    vec = KartTrackVectorEnv(2)
    with pytest.raises(ValueError, match="speed must lie in"):
        vec.reset(options={"speed": 1e9})
    with pytest.raises(ValueError, match="unknown reset option"):
        vec.reset(options={"state": [0.0] * 10})


# ---- fuzz: every rejection is a ValueError/TypeError that names its field -----------------

_ANY = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-5, 10),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=6),
    st.sampled_from(["false", "0", "paper", "track", "ccw", "cw", "reset", "uniform", "custom"]),
    st.lists(st.floats(0.0, 3.0), max_size=7),
)
_KWARGS = [
    "scenario",
    "mu",
    "corner_mu",
    "base_mu",
    "direction",
    "observation",
    "normalize_actions",
    "n_laps",
    "off_track",
    "open_area",
    "start_noise",
    "render_backend",
]


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kwargs=st.dictionaries(st.sampled_from(_KWARGS), _ANY, max_size=4))
def test_fuzz_env_kwargs_rejections_name_the_field(kwargs):
    try:
        KartTrackEnv(**kwargs)
    except (ValueError, TypeError) as exc:
        message = str(exc)
        named = [k for k in (*_KWARGS, "friction scenario") if k in message]
        assert named, (kwargs, message)
        assert any(k in kwargs or k == "friction scenario" for k in named), (kwargs, message)


_OPTION = st.one_of(_ANY, st.lists(st.floats(-1e3, 1e3), min_size=10, max_size=10))
_RESET_ENV = KartTrackEnv(observation="full")


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    options=st.dictionaries(
        st.sampled_from(["s", "lateral", "heading", "speed", "state", "x"]), _OPTION, max_size=3
    )
)
def test_fuzz_reset_options_rejections_name_the_option(options):
    env = _RESET_ENV
    try:
        obs, _ = env.reset(options=options)
    except (ValueError, TypeError) as exc:
        message = str(exc)
        assert any(k in message for k in options), (options, message)
    else:
        assert env.observation_space.contains(obs), (options, obs)
