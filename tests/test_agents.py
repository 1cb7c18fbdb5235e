import gymnasium as gym
import numpy as np
import pytest
import torch

from smppi_gym.agents import Agent, MPCAgent
from smppi_gym.agents.factory import make_mpc_agent
from smppi_gym.evaluation import run_episode
from smppi_gym.models import OnlineTrainer, OnlineTrainingConfig, PendulumMLP
from smppi_gym.presets import agent_kind, load_agent_preset, preset_names

ENV_ID = "smppi_gym/PendulumSwingUp-v0"
MPC_PRESETS = [
    n for n in preset_names("agents") if agent_kind(load_agent_preset(n, ENV_ID)[1]) == "mpc"
]


def small_agent(name="smppi", model="online_mlp", env_id=ENV_ID):
    _, table = load_agent_preset(name, env_id)
    table = dict(table, model=model)
    return make_mpc_agent(env_id, table, name=name, overrides={"num_samples": 64, "horizon": 8})


@pytest.mark.parametrize("name", MPC_PRESETS)
def test_every_preset_agent_conforms_to_the_protocol(name):
    agent = small_agent(name)
    assert isinstance(agent, Agent)
    env = gym.make(ENV_ID)
    obs, info = env.reset(seed=0)
    agent.reset(seed=0)
    action = agent.act(obs)  # info is optional
    assert action.shape == (1,) and np.isfinite(action).all()
    assert env.action_space.contains(action.astype(np.float32))
    action2 = agent.act(obs, info)
    assert action2.shape == (1,)


def test_wrong_shape_or_non_finite_observation_names_the_expected_shape():
    agent = small_agent("mppi")
    agent.reset(seed=0)
    with pytest.raises(ValueError, match=r"\(3,\)"):
        agent.act(np.zeros(4))
    with pytest.raises(ValueError, match="finite"):
        agent.act(np.array([1.0, np.nan, 0.0]))


def test_same_seed_same_trajectory_with_online_learning():
    records = []
    for _ in range(2):
        agent = small_agent("smppi")
        env = gym.make(ENV_ID)
        records.append(run_episode(env, agent, seed=4, options={"theta_dot": 1.0}, max_steps=60))
    np.testing.assert_array_equal(records[0].actions, records[1].actions)
    np.testing.assert_array_equal(records[0].observations, records[1].observations)


def test_online_learner_retrains_every_50_steps_and_learns_the_pendulum():
    agent = small_agent("mppi")
    env = gym.make(ENV_ID)
    rec = run_episode(env, agent, seed=0, options={"theta_dot": 2.0}, max_steps=151)
    learner = agent.learner
    assert isinstance(learner, OnlineTrainer)
    assert learner.num_trainings == 3 and len(learner.inputs) == 150
    # The trained model predicts the env's transitions far better than "no change".
    states = np.array([agent.task.state_from(o) for o in rec.observations])
    x, u, nxt = (
        torch.tensor(states[:-1], dtype=torch.float32),
        torch.tensor(rec.actions, dtype=torch.float32),
        states[1:],
    )
    pred = learner.step(x, u).detach().numpy()
    wrap = lambda d: np.column_stack([(d[:, 0] + np.pi) % (2 * np.pi) - np.pi, d[:, 1]])  # noqa: E731
    model_err = np.abs(wrap(pred - nxt)).mean()
    static_err = np.abs(wrap(states[:-1] - nxt)).mean()
    assert model_err < 0.5 * static_err, (model_err, static_err)


def test_online_training_is_seeded():
    def trained(seed):
        t = OnlineTrainer(OnlineTrainingConfig(retrain_every=20, epochs=3, seed=seed))
        rng = np.random.default_rng(0)
        for _ in range(20):
            s = rng.normal(size=2)
            t.add(s, rng.normal(size=1), s + 0.1)
        return torch.cat([p.flatten() for p in t.model.parameters()])

    assert torch.equal(trained(1), trained(1))
    assert not torch.equal(trained(1), trained(2))


def test_mlp_step_adds_the_predicted_change():
    model = PendulumMLP(generator=torch.Generator().manual_seed(0))
    x, u = torch.randn(5, 2), torch.randn(5, 1)
    torch.testing.assert_close(model.step(x, u), x + model(x, u))


def test_mpc_agent_drives_stock_pendulum_v1():
    agent = small_agent("mppi", model="analytic", env_id="Pendulum-v1")
    env = gym.make("Pendulum-v1")
    rec = run_episode(env, agent, seed=0, max_steps=20)
    assert rec.actions.shape == (20, 1) and np.isfinite(rec.actions).all()
    assert agent.task.torque_weight == pytest.approx(0.001)


def test_evaluation_records_shapes_and_plans():
    agent = small_agent("smppi", model="analytic")
    env = gym.make(ENV_ID)
    rec = run_episode(env, agent, seed=0, max_steps=12, keep_plans=True)
    assert rec.observations.shape == (13, 3) and rec.actions.shape == (12, 1)
    assert rec.costs.shape == (12,) and rec.act_seconds.shape == (12,)
    assert rec.states.shape == (13, 2) and rec.nominal_plans.shape == (12, 8, 1)
    assert np.all(rec.effective_sample_size >= 1.0)


def test_mpc_agent_is_an_mpcagent():
    assert isinstance(small_agent("mppi"), MPCAgent)


def _reference_train(trainer: OnlineTrainer) -> None:
    """The authors' retrain as first written: features inside every forward, torch's
    per-parameter Adam; the reference the faster :meth:`OnlineTrainer.train` must reproduce."""
    cfg = trainer.config
    data = torch.as_tensor(np.stack(trainer.inputs), dtype=torch.float32)
    targets = torch.as_tensor(np.stack(trainer.targets), dtype=torch.float32)
    optimizer = torch.optim.Adam(trainer.model.parameters(), lr=cfg.learning_rate)
    for _ in range(cfg.epochs):
        order = torch.randperm(len(data), generator=trainer.generator)
        for start in range(0, len(data), cfg.batch_size):
            idx = order[start : start + cfg.batch_size]
            pred = trainer.model(data[idx, :2], data[idx, 2:])
            loss = torch.mean((pred - targets[idx]) ** 2)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()


@pytest.mark.parametrize("fused", [False, True])
def test_fast_retrain_matches_the_reference_loop(fused):
    def trained(reference: bool) -> torch.Tensor:
        cfg = OnlineTrainingConfig(retrain_every=1000, epochs=4, batch_size=16, fused_adam=fused)
        t = OnlineTrainer(cfg)
        rng = np.random.default_rng(1)
        for _ in range(70):  # 70 = 4 full batches and a partial one
            s = rng.normal(size=2)
            t.add(s, rng.uniform(-2, 2, size=1), s + 0.05 * rng.normal(size=2))
        _reference_train(t) if reference else t.train()
        return torch.cat([p.detach().flatten() for p in t.model.parameters()])

    fast, ref = trained(False), trained(True)
    if fused:  # one fused kernel: the same update up to float rounding
        torch.testing.assert_close(fast, ref, rtol=1e-4, atol=1e-6)
        assert not torch.equal(fast, ref)
    else:  # the default loop is bit for bit the reference
        assert torch.equal(fast, ref)
