import hashlib
import json

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

pytest.importorskip("stable_baselines3")
from stable_baselines3 import PPO, SAC, TD3

from smppi_gym.agents import Agent, SB3Agent, make_agent
from smppi_gym.agents.base import UntrustedCodeError
from smppi_gym.agents.sb3 import resolve_policy_path
from smppi_gym.evaluation import run_episode
from smppi_gym.rl import train

ENV_ID = "smppi_gym/PendulumSwingUp-v0"
SMALL = {"net_arch": [16, 16]}


def observations(n=20, seed=0):
    rng = np.random.default_rng(seed)
    theta = rng.uniform(-np.pi, np.pi, n)
    return np.column_stack([np.cos(theta), np.sin(theta), rng.uniform(-8, 8, n)]).astype(np.float32)


@pytest.mark.parametrize("cls", [SAC, TD3, PPO])
def test_agent_conforms_and_reproduces_model_predict(cls):
    env = gym.make(ENV_ID)
    kwargs = {"n_steps": 64} if cls is PPO else {}
    model = cls("MlpPolicy", env, seed=0, policy_kwargs=dict(SMALL), device="cpu", **kwargs)
    agent = SB3Agent.from_model(model, env_action_space=env.action_space, name="rl")
    assert isinstance(agent, Agent)
    agent.reset(seed=3)
    for obs in observations():
        expected, _ = model.predict(obs, deterministic=True)
        np.testing.assert_array_equal(agent.act(obs), np.asarray(expected, dtype=np.float64))
        assert agent.act(obs.astype(np.float64), {"state": None}).shape == (1,)
    with pytest.raises(ValueError, match=r"\(3,\)"):
        agent.act(np.zeros(4))


def test_normalised_actions_are_mapped_onto_the_env_box():
    env = gym.wrappers.RescaleAction(gym.make(ENV_ID), -1.0, 1.0)
    model = SAC("MlpPolicy", env, seed=1, policy_kwargs=dict(SMALL), device="cpu")
    box = gym.make(ENV_ID).action_space
    agent = SB3Agent.from_model(model, env_action_space=box)
    for obs in observations(5):
        unit, _ = model.predict(obs, deterministic=True)
        np.testing.assert_allclose(agent.act(obs), 2.0 * np.asarray(unit, dtype=np.float64))


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    torch.manual_seed(0)
    out = tmp_path_factory.mktemp("rl") / "tiny_sac.pt"
    return train(
        ENV_ID,
        "sac",
        hyperparams={"learning_rate": 1e-3, "learning_starts": 50, "policy_kwargs": dict(SMALL)},
        training={
            "timesteps": 300,
            "eval_freq": 150,
            "eval_episodes": 1,
            "final_eval_episodes": 1,
            "episode_steps": 100,
            "reset_ranges": {"theta": [-3.14, 3.14]},
        },
        seed=0,
        out=out,
        progress=False,
        verbose=False,
    )


def test_tiny_training_saves_policy_and_metadata_and_reloads(trained):
    path = trained.policy_path
    meta = json.loads(path.with_suffix(".json").read_text())
    for key in ("env_id", "env_kwargs", "algo", "timesteps", "seed", "eval", "train_wall_time_s"):
        assert key in meta
    assert meta["env_id"] == ENV_ID and meta["algo"] == "sac" and meta["timesteps"] == 300
    assert len(meta["eval_history"]) == 3  # 150, 300 and the final one
    assert np.isfinite(meta["eval"]["mean_reward"])
    assert meta["weights_sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    saved = torch.load(path, weights_only=False)
    assert set(saved) == {"state_dict", "data"}  # the policy only: no optimizer state
    assert not any("optim" in k for k in saved["state_dict"])
    env = gym.make(ENV_ID)
    agent = SB3Agent.load(
        path, observation_space=env.observation_space, action_space=env.action_space
    )
    for obs in observations(10):
        np.testing.assert_array_equal(agent.act(obs), trained.agent.act(obs))
    rec = run_episode(env, agent, seed=0, max_steps=20)
    assert rec.actions.shape == (20, 1) and np.all(np.abs(rec.actions) <= 2.0)


def test_full_model_zip_loads_only_when_trusted(tmp_path):
    env = gym.make(ENV_ID)
    model = TD3("MlpPolicy", env, seed=0, policy_kwargs=dict(SMALL), device="cpu")
    model.save(tmp_path / "td3_model.zip")
    with pytest.raises(UntrustedCodeError, match=r"td3_model\.zip is a full stable-baselines3"):
        SB3Agent.load(tmp_path / "td3_model.zip", action_space=env.action_space)
    agent = SB3Agent.load(tmp_path / "td3_model.zip", action_space=env.action_space, trusted=True)
    obs = observations(1)[0]
    np.testing.assert_array_equal(agent.act(obs), model.predict(obs, deterministic=True)[0])


def test_missing_corrupt_and_mismatched_files_raise_clear_errors(trained, tmp_path):
    with pytest.raises(FileNotFoundError, match=r"nope\.pt"):
        SB3Agent.load(tmp_path / "nope.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a zip at all")
    with pytest.raises(ValueError, match=r"bad\.pt.*not a zip"):
        SB3Agent.load(bad)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(trained.policy_path.read_bytes()[:2000])
    with pytest.raises(ValueError, match=r"truncated\.pt"):
        SB3Agent.load(truncated)
    other_obs = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
    with pytest.raises(ValueError, match=r"tiny_sac\.pt.*observation space.*shape=\(3,\)"):
        SB3Agent.load(trained.policy_path, observation_space=other_obs)
    other_act = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
    with pytest.raises(ValueError, match=r"tiny_sac\.pt.*action space"):
        SB3Agent.load(trained.policy_path, action_space=other_act)


def test_shipped_pendulum_policy_loads_through_the_preset_and_is_small():
    path = resolve_policy_path("pendulum_swingup_sac")
    assert path.is_file() and path.stat().st_size < 200_000
    meta = json.loads(path.with_suffix(".json").read_text())
    assert meta["env_id"] == ENV_ID and meta["eval"]["mean_reward"] > -1000
    agent = make_agent(ENV_ID, "sac")
    assert isinstance(agent, SB3Agent) and agent.name == "sac"
    rec = run_episode(gym.make(ENV_ID), agent, seed=0, options={"theta_dot": 0.0}, max_steps=300)
    assert rec.costs[-50:].mean() < 0.1  # it swings up and holds
