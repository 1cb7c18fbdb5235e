import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import smppi_gym
from smppi_gym.envs.pendulum import PendulumSwingUpEnv, pendulum_dynamics, pendulum_state_cost

ENV_ID = "smppi_gym/PendulumSwingUp-v0"


def test_registration_is_idempotent():
    smppi_gym.register_envs()
    smppi_gym.register_envs()
    spec = gym.spec(ENV_ID)
    assert spec.max_episode_steps == 1000


def test_gymnasium_check_env():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gym.make(ENV_ID, render_mode="rgb_array").unwrapped)
    assert not [w for w in caught if "Box" not in str(w.message)], [str(w.message) for w in caught]


def test_sb3_check_env_only_warns_about_action_box():
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(PendulumSwingUpEnv(), warn=True)
    messages = [str(w.message) for w in caught]
    assert all("action space" in m.lower() or "box" in m.lower() for m in messages), messages


def test_twin_matches_env_step_in_float64():
    rng = np.random.default_rng(0)
    env = PendulumSwingUpEnv()
    env.reset(seed=0)
    states = np.column_stack([rng.uniform(-10, 10, 200), rng.uniform(-8, 8, 200)])
    torques = rng.uniform(-3, 3, 200)  # includes out-of-range torques, which both clip
    expected = []
    for s, u in zip(states, torques, strict=True):
        env.state = s.copy()
        _, reward, *_ = env.step(np.array([u]))
        expected.append(np.append(env.state, -reward))
    expected = np.array(expected)
    x = torch.as_tensor(states, dtype=torch.float64)
    nxt = pendulum_dynamics(x, torch.as_tensor(torques, dtype=torch.float64)[:, None])
    cost = pendulum_state_cost(x)
    np.testing.assert_allclose(nxt.numpy(), expected[:, :2], atol=1e-9, rtol=0)
    np.testing.assert_allclose(cost.numpy(), expected[:, 2], atol=1e-9, rtol=0)


def test_reset_draws_integer_velocity_from_np_random_and_options_pin_it():
    env = PendulumSwingUpEnv()
    draws = {float(env.reset(seed=s)[1]["state"][1]) for s in range(60)}
    assert draws == {-3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0}
    _, info_a = env.reset(seed=5)
    _, info_b = env.reset(seed=5)
    np.testing.assert_array_equal(info_a["state"], info_b["state"])
    obs, info = env.reset(options={"theta_dot": 2.5, "theta": 0.3})
    np.testing.assert_allclose(info["state"], [0.3, 2.5])
    np.testing.assert_allclose(obs, [np.cos(0.3), np.sin(0.3), 2.5], rtol=1e-6)
    assert env.reset(options={"theta_dot": -1})[1]["state"][0] == pytest.approx(np.pi)
    with pytest.raises(ValueError, match="theta_dot"):
        env.reset(options={"omega": 1.0})


def test_reward_is_pre_step_cost_and_info_state_is_a_copy():
    env = PendulumSwingUpEnv()
    _, _info = env.reset(options={"theta_dot": 1.0})
    _, reward, terminated, truncated, info2 = env.step(np.array([0.0]))
    assert reward == pytest.approx(-(np.pi**2 + 0.1))  # theta = pi wraps to -pi: same square
    assert isinstance(reward, float) and terminated is False and truncated is False
    info2["state"][0] = 123.0
    assert env.state[0] != 123.0


def test_non_finite_action_raises_and_leaves_state_unchanged():
    env = PendulumSwingUpEnv()
    env.reset(seed=1)
    before = env.state.copy()
    for bad in (np.nan, np.inf, -np.inf):
        with pytest.raises(ValueError, match="finite"):
            env.step(np.array([bad]))
    with pytest.raises(ValueError, match=r"shape \(1,\)"):
        env.step(np.array([0.0, 1.0]))
    np.testing.assert_array_equal(env.state, before)


def test_out_of_range_torque_is_clipped():
    a, b = PendulumSwingUpEnv(), PendulumSwingUpEnv()
    a.reset(options={"theta_dot": 0.0})
    b.reset(options={"theta_dot": 0.0})
    a.step(np.array([50.0]))
    b.step(np.array([2.0]))
    np.testing.assert_array_equal(a.state, b.state)


def test_speed_limit_and_gravity_exceeds_torque():
    env = PendulumSwingUpEnv()
    env.reset(options={"theta": np.pi / 2, "theta_dot": 0.0})
    # Horizontal: gravity's angular acceleration (15) beats full reverse torque's (6).
    env.step(np.array([-2.0]))
    assert env.state[1] > 0
    env.reset(options={"theta_dot": 7.9})
    for _ in range(50):
        env.step(np.array([2.0]))
        assert abs(env.state[1]) <= 8.0


def test_rgb_render():
    env = gym.make(ENV_ID, render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.array([1.0], dtype=np.float32))
    frame = env.render()
    assert frame.shape == (256, 256, 3) and frame.dtype == np.uint8
    assert (frame < 250).any()
