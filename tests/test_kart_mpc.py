"""MPC agents on KartTrack: every MPC preset builds for the kart with the learned model and the
oracle twin and returns a finite action inside the action box; the factory's checks."""

import gymnasium as gym
import numpy as np
import pytest
import torch

import smppi_gym  # noqa: F401
from smppi_gym.agents import MPCAgent, make_agent
from smppi_gym.agents.factory import agent_env_kwargs, make_mpc_agent
from smppi_gym.control import MPPI, SMPPI
from smppi_gym.envs.kart.task import (
    KartEstimatedFrictionTask,
    KartFullStateTask,
    KartHistoryTask,
)
from smppi_gym.presets import agent_kind, load_agent_preset, preset_names

KART_ID = "smppi_gym/KartTrack-v0"
MPC_PRESETS = [
    n for n in preset_names("agents") if agent_kind(load_agent_preset(n, KART_ID)[1]) == "mpc"
]
SMALL = {"num_samples": 32, "horizon": 6}  # SGF needs T >= its window (5)
ENV_KWARGS = {"scenario": "validation", "n_laps": 1}
MODEL_ENV_KWARGS = {"learned": {}, "oracle": {"observation": "full"}}


def kart_agent(name, model="learned", cost=None, env_kwargs=None):
    _, table = load_agent_preset(name, KART_ID)
    table = dict(table, model=model)
    if model == "oracle":  # the friction-aware presets' weights and observation are the learned's
        table.pop("model_options", None)
        table.pop("env_kwargs", None)
        table.pop("friction_estimator", None)
        table.pop("assumed_friction", None)
    if cost is not None:
        table["cost"] = cost
    if env_kwargs is None:
        env_kwargs = dict(ENV_KWARGS, **table.get("env_kwargs", {}), **MODEL_ENV_KWARGS[model])
    kwargs = env_kwargs
    return make_mpc_agent(KART_ID, table, name=name, overrides=SMALL, env_kwargs=kwargs), kwargs


@pytest.mark.parametrize("model", ["learned", "oracle"])
@pytest.mark.parametrize("name", MPC_PRESETS)
def test_every_mpc_preset_drives_the_kart(name, model):
    agent, kwargs = kart_agent(name, model)
    assert isinstance(agent, MPCAgent)
    task_type = KartHistoryTask if model == "learned" else KartFullStateTask
    if model == "learned" and name.endswith(("_estimated", "_assumed")):
        task_type = KartEstimatedFrictionTask
    assert isinstance(agent.task, task_type)
    env = gym.make(KART_ID, **kwargs)
    obs, info = env.reset(seed=0)
    agent.reset(seed=0)
    for _ in range(2):
        action = agent.act(obs, info)
        assert action.shape == (2,) and np.isfinite(action).all()
        assert env.action_space.contains(action.astype(np.float32))
        obs, _, _, _, info = env.step(action)
    env.close()


def test_kart_presets_carry_the_paper_settings():
    _, mppi = load_agent_preset("mppi", KART_ID)
    _, smppi = load_agent_preset("smppi", KART_ID)
    for table in (mppi, smppi):
        cfg = table["config"]
        assert (cfg["num_samples"], cfg["horizon"], cfg["temperature"]) == (10000, 40, 15.0)
        assert cfg["control_cost_weight"] == 0.0 and table["model"] == "learned"
    assert mppi["config"]["noise_sigma"] == [4.0, 3.0]
    assert mppi["config"]["prior_mean"] == [0.0, pytest.approx(40 / 3.6)]
    assert smppi["config"]["omega"] == [0.8, 0.8] and smppi["config"]["dt"] == 0.1
    assert smppi["config"]["noise_sigma"] == [70.0, 40.0]  # diag(0.7, 0.4) per step / dt^2
    assert smppi["config"]["integration"] == "cumulative"
    agent = make_agent(KART_ID, "smppi", env_kwargs=ENV_KWARGS)
    assert isinstance(agent.controller, SMPPI) and agent.controller.K == 10000
    env = gym.make(KART_ID)
    np.testing.assert_array_equal(agent.controller.action_low.numpy(), env.action_space.low)
    np.testing.assert_array_equal(agent.controller.action_high.numpy(), env.action_space.high)


def test_oracle_preset_adds_the_full_observation(tmp_path):
    preset = tmp_path / "mppi_oracle.toml"
    preset.write_text(
        '[default]\ncontroller = "mppi"\n["smppi_gym/KartTrack-v0"]\nmodel = "oracle"\n'
        'env_kwargs = { observation = "full" }\n["smppi_gym/KartTrack-v0".config]\n'
        "num_samples = 16\nhorizon = 3\naction_low = [-8.0, 0.0]\naction_high = [8.0, 30.0]\n"
    )
    kwargs = agent_env_kwargs(KART_ID, str(preset), ENV_KWARGS)
    assert kwargs == dict(ENV_KWARGS, observation="full")
    agent = make_agent(KART_ID, str(preset), env_kwargs=ENV_KWARGS)
    assert isinstance(agent, MPCAgent) and isinstance(agent.controller, MPPI)
    assert isinstance(agent.task, KartFullStateTask)


def test_kart_factory_rejects_a_mismatched_interface_and_unknown_cost_keys():
    with pytest.raises(ValueError, match=r"'oracle' plans from the 'full' observation.*env_kwargs"):
        kart_agent("mppi", "oracle", env_kwargs=ENV_KWARGS)
    with pytest.raises(ValueError, match=r"'learned' plans from the 'paper' observation"):
        kart_agent("mppi", env_kwargs={"observation": "track"})
    with pytest.raises(ValueError, match="physical actions"):
        kart_agent("mppi", env_kwargs={"normalize_actions": True})
    with pytest.raises(ValueError, match=r"mppi.cost: unknown key\(s\) \['vref'\].*v_ref"):
        kart_agent("mppi", cost={"vref": 5.0})
    with pytest.raises(ValueError, match="model must be one of"):
        kart_agent("mppi", "online_mlp", env_kwargs={})
    _, table = load_agent_preset("mppi", KART_ID)
    table["config"]["action_high"] = [9.0, 30.0]
    with pytest.raises(ValueError, match="inside the env's action box"):
        make_mpc_agent(KART_ID, table, overrides=SMALL)
    _, table = load_agent_preset("smppi", KART_ID)
    table["config"]["dt"] = 1.0
    with pytest.raises(ValueError, match="control step"):
        make_mpc_agent(KART_ID, table, overrides=SMALL)
    _, table = load_agent_preset("mppi", "smppi_gym/PendulumSwingUp-v0")
    with pytest.raises(ValueError, match="KartTrack cost"):
        make_mpc_agent("smppi_gym/PendulumSwingUp-v0", dict(table, cost={"v_ref": 1.0}))


def test_cost_table_reaches_the_cost_and_history_restarts_after_an_off_track_reset():
    agent, kwargs = kart_agent("smppi", cost={"v_ref": 5.0, "slip": 2.0})
    cost = agent.controller.running_cost
    assert cost.weights.v_ref == 5.0 and cost.weights.slip == 2.0
    env = gym.make(KART_ID, **kwargs)
    obs, info = env.reset(seed=0)
    agent.reset(seed=0)
    for _ in range(3):
        obs, _, _, _, info = env.step(agent.act(obs, info))
    task = agent.task
    # the task keeps the shipped model's h pairs at most (h of the default weights)
    assert isinstance(task, KartHistoryTask) and len(task._pairs) == min(3, task.history)
    state = task.state_from(obs, dict(info, off_track=True))  # put back at the start
    assert task._pairs == []
    filler = [*obs[:3], 0.0, obs[0]]  # the current state, held
    np.testing.assert_allclose(state[6:], filler * (task.history - 1))


def _drive_kart_agent(name, steps):
    agent, kwargs = kart_agent(name)
    env = gym.make(KART_ID, **kwargs)
    obs, info = env.reset(seed=0)
    agent.reset(seed=0)
    for _ in range(steps):
        obs, _, _, _, info = env.step(agent.act(obs, info))
    env.close()
    return agent, obs, info


@pytest.mark.parametrize("name", ["mppi", "smppi"])
def test_an_off_track_reset_restarts_the_plan_but_not_the_generator(name):
    agent, obs, info = _drive_kart_agent(name, 5)
    twin, _, _ = _drive_kart_agent(name, 5)
    draws = agent.controller.generator.get_state()

    def fresh(generator_state=None):
        """A just-reset agent (empty plan and history), optionally drawing like ``agent``."""
        other, _ = kart_agent(name)
        other.reset(seed=0)
        if generator_state is not None:
            other.controller.generator.set_state(generator_state)
        return other

    reset_info = dict(info, off_track=True)
    after = agent.act(obs, reset_info)
    np.testing.assert_array_equal(after, fresh(draws).act(obs, reset_info))
    assert not np.array_equal(after, fresh().act(obs, reset_info))  # the generator ran on
    assert not np.array_equal(twin.act(obs, info), after)  # without the flag the plan carries


@pytest.mark.parametrize("name", ["mppi", "smppi"])
def test_the_learned_agent_plans_through_the_fused_rollout_to_the_same_actions(name):
    """The kart suite hands the learned model's fused rollout to the controller; in float64 the
    agent then acts as the step-by-step loop does (same seed, same observations)."""
    _, table = load_agent_preset(name, KART_ID)
    fused = make_mpc_agent(
        KART_ID, table, overrides=SMALL, env_kwargs=ENV_KWARGS, dtype=torch.float64
    )
    stepped = make_mpc_agent(
        KART_ID, table, overrides=SMALL, env_kwargs=ENV_KWARGS, dtype=torch.float64
    )
    assert fused.controller._rollout != fused.controller._rollout_eager
    stepped.controller._rollout = stepped.controller._rollout_eager
    env = gym.make(KART_ID, **ENV_KWARGS)
    obs, info = env.reset(seed=0)
    fused.reset(seed=3)
    stepped.reset(seed=3)
    for _ in range(5):
        a, b = fused.act(obs, info), stepped.act(obs, info)
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)
        obs, _, _, _, info = env.step(a)
    env.close()


def test_model_options_choose_the_weights_and_reject_what_does_not_apply(tmp_path):
    _, table = load_agent_preset("mppi", KART_ID)
    default = make_mpc_agent(KART_ID, table, overrides=SMALL, env_kwargs=ENV_KWARGS)
    named = make_mpc_agent(
        KART_ID,
        dict(table, model_options={"weights": "vehicle_mlp"}),
        overrides=SMALL,
        env_kwargs=ENV_KWARGS,
    )
    assert named.task.history == default.task.history
    with pytest.raises(ValueError, match=r"model_options: unknown key\(s\) \['weight'\]"):
        make_mpc_agent(KART_ID, dict(table, model_options={"weight": "x"}), overrides=SMALL)
    with pytest.raises(ValueError, match="compile applies to the oracle model only"):
        make_mpc_agent(KART_ID, dict(table, model_options={"compile": True}), overrides=SMALL)
    with pytest.raises(ValueError, match="weights apply to the learned model only"):
        make_mpc_agent(
            KART_ID,
            dict(table, model="oracle", model_options={"weights": "vehicle_mlp"}),
            overrides=SMALL,
            env_kwargs={"observation": "full"},
        )
    with pytest.raises(ValueError, match=r"missing\.pt"):
        make_mpc_agent(
            KART_ID,
            dict(table, model_options={"weights": str(tmp_path / "missing.pt")}),
            overrides=SMALL,
        )


@pytest.mark.parametrize("name", ["smppi_mu", "mppi_mu", "smppi_mu_low", "mppi_mu_low"])
def test_friction_aware_presets_plan_from_the_friction_ahead(name):
    """The ``_mu`` presets load the friction-aware weights (their JSON says so), plan from the
    ``paper_mu`` observation, and the planning state ends in its four friction values and a zero
    distance; without that observation the factory names the one it needs."""
    agent, kwargs = kart_agent(name)
    assert kwargs["observation"] == "paper_mu"
    assert agent.task.friction and agent.task.observation_shape == (10,)
    env = gym.make(KART_ID, **kwargs)
    obs, info = env.reset(seed=0)
    state = agent.task.state_from(obs, info)
    np.testing.assert_allclose(state[-5:-1], obs[6:10], rtol=1e-6)
    assert state[-1] == 0.0
    with pytest.raises(ValueError, match=r"plans from the 'paper_mu' observation.*paper_mu"):
        kart_agent(name, env_kwargs=ENV_KWARGS)
    with pytest.raises(ValueError, match=r"plans from the 'paper' observation"):
        kart_agent("smppi", env_kwargs=dict(ENV_KWARGS, observation="paper_mu"))


def test_the_learned_agent_acts_on_one_torch_thread_with_its_rollout_in_blocks(
    monkeypatch, torch_threads
):
    """The learned kart agent (a blocked fused rollout) runs each act (planning state and
    command) with torch on one thread and its rollout in as many blocks as torch's threads: the
    same actions as without,
    torch's count restored after every act; the oracle twin's agent keeps torch's threads."""
    import smppi_gym.parallel as parallel

    monkeypatch.setattr(parallel, "MIN_BLOCK_SAMPLES", 8)
    held, _ = kart_agent("smppi")
    plain, _ = kart_agent("smppi")
    oracle, _ = kart_agent("smppi", "oracle")
    assert held.one_torch_thread and not oracle.one_torch_thread
    plain.one_torch_thread = False
    seen: list[tuple[int, int]] = []
    rollout = held.controller._rollout

    def spy(state, actions):
        seen.append((torch.get_num_threads(), parallel.blocks_for(actions.shape[0], state.device)))
        return rollout(state, actions)

    held.controller._rollout = spy
    state_from, task_threads = held.task.state_from, []

    def spy_task(obs, info=None):
        task_threads.append(torch.get_num_threads())
        return state_from(obs, info)

    held.task.state_from = spy_task
    env = gym.make(KART_ID, **ENV_KWARGS)
    obs, info = env.reset(seed=0)
    held.reset(seed=3)
    plain.reset(seed=3)
    torch_threads(2)
    for _ in range(3):
        a = held.act(obs, info)
        assert torch.get_num_threads() == 2
        np.testing.assert_array_equal(a, plain.act(obs, info))
        obs, _, _, _, info = env.step(a)
    env.close()
    assert set(seen) == {(1, 2)} and len(seen) >= 3  # the first command checks shapes too
    assert task_threads == [1, 1, 1]  # the planning state too (an estimator's torch ops)
