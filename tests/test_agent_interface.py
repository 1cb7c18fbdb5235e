"""An agent built for one observation mode, given another env's observation, fails on its first
act with an error that names the mode it needs and the call that builds its env, and its state
is untouched by the error."""

import gymnasium as gym
import numpy as np
import pytest

import smppi_gym  # noqa: F401
from smppi_gym.agents import agent_env_kwargs, make_agent

KART_ID = "smppi_gym/KartTrack-v0"
PENDULUM_ID = "smppi_gym/PendulumSwingUp-v0"
ORACLE = (
    'extends = "mppi"\n["smppi_gym/KartTrack-v0"]\nmodel = "oracle"\n'
    'env_kwargs = { observation = "full" }\n["smppi_gym/KartTrack-v0".config]\nnum_samples = 64\n'
)

# (env id, agent preset, kwargs of the wrong env, the mode the agent needs or None)
CASES = [
    (KART_ID, "smppi_mu", {}, "paper_mu"),  # a plain gym.make gives "paper" (6 values, not 10)
    (KART_ID, "mppi", {"observation": "track"}, "paper"),
    (KART_ID, "ORACLE", {}, "full"),
    (KART_ID, "sac", {}, "track"),
    (KART_ID, "reference_driver", {"observation": "paper_mu"}, "paper"),
    (PENDULUM_ID, "smppi", None, None),  # given a kart observation
    (PENDULUM_ID, "sac", None, None),
]


def _observation(env_id, kwargs):
    env = gym.make(env_id, **kwargs)
    obs, info = env.reset(seed=0)
    env.close()
    return obs, info


@pytest.mark.parametrize(("env_id", "preset", "wrong", "mode"), CASES)
def test_an_agent_in_another_observation_mode_names_the_mode_and_the_call(
    env_id, preset, wrong, mode, tmp_path
):
    if preset == "ORACLE":
        path = tmp_path / "oracle.toml"
        path.write_text(ORACLE)
        preset = str(path)
    bad, _ = _observation(KART_ID, wrong) if wrong is not None else _observation(KART_ID, {})
    good, info = _observation(env_id, agent_env_kwargs(env_id, preset))
    assert bad.shape != good.shape
    agent, fresh = make_agent(env_id, preset), make_agent(env_id, preset)
    agent.reset(seed=3)
    fresh.reset(seed=3)
    call = f"gym.make({env_id!r}, **smppi_gym.agents.agent_env_kwargs({env_id!r}, {preset!r}))"
    with pytest.raises(ValueError) as err:
        agent.act(bad)
    text = str(err.value)
    assert f"must have shape {good.shape}, got {bad.shape}" in text and call in text
    if mode is not None:
        assert f"observation={mode!r}" in text
    else:
        assert "observation=" not in text
    # state untouched: the same action as an agent that never saw the bad observation
    np.testing.assert_array_equal(agent.act(good, info), fresh.act(good, info))
