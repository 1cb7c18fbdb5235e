"""The estimated-friction MPC agents on KartTrack: they act from the paper observation alone
and cannot peek at the road's friction (two roads that differ only ahead of the car give the
same actions bit for bit until the car reaches the difference; a planner that read the true
map would not), they refuse observations that carry the friction, and their map survives an
off-track reset but not a new episode."""

import gymnasium as gym
import numpy as np
import pytest

import smppi_gym  # noqa: F401
from smppi_gym.agents.factory import agent_env_kwargs, make_agent, make_mpc_agent
from smppi_gym.envs.kart.geometry import TrackGeometry
from smppi_gym.envs.kart.scenario import scenario_from_env_kwargs
from smppi_gym.envs.kart.task import KartEstimatedFrictionTask
from smppi_gym.presets import load_agent_preset

KART_ID = "smppi_gym/KartTrack-v0"
TUNING = {"scenario": "custom", "corner_mu": [0.7, 0.9, 0.6, 1.0, 0.8, 0.5], "base_mu": 0.85}
# The same road but for C1 (its friction zone starts 30 m after the start line).
C1_WET = dict(TUNING, corner_mu=[0.4, 0.9, 0.6, 1.0, 0.8, 0.5])
SMALL = {"num_samples": 64, "horizon": 20}


def estimated_agent(name="smppi_estimated", env_kwargs=None):
    _, table = load_agent_preset(name, KART_ID)
    kwargs = agent_env_kwargs(KART_ID, name, dict(TUNING) if env_kwargs is None else env_kwargs)
    return make_mpc_agent(KART_ID, table, name=name, overrides=SMALL, env_kwargs=kwargs), kwargs


def drive_until_c1(world, peek=False, steps=120):
    """Actions of a seeded estimated SMPPI agent on ``world`` and the s of each observation they
    answer, until the car has been inside C1's friction zone for 10 steps. ``peek``: the
    estimator's map replaced by a lookup of the env's true friction (what the agent must not
    do)."""
    agent, kwargs = estimated_agent(env_kwargs=dict(world, n_laps=1))
    env = gym.make(KART_ID, **kwargs)
    truth = scenario_from_env_kwargs(kwargs)
    geometry = TrackGeometry(truth.course, truth.friction)
    if peek:
        agent.task.estimator.ahead = lambda s, offsets: np.array(
            [geometry.mu(s + d) for d in offsets]
        )
    zone = truth.course.corner_zones[0]
    obs, info = env.reset(seed=3)
    agent.reset(seed=3)
    actions, where, inside = [], [], 0
    for _ in range(steps):
        actions.append(agent.act(obs, info))
        where.append(agent.task._s)
        inside += zone.zone_start <= where[-1]
        if inside >= 10:
            break
        obs, _, _, _, info = env.step(actions[-1])
    env.close()
    assert inside >= 10, "the car never reached C1: the test would prove nothing"
    return np.array(actions), np.array(where), zone.zone_start


def first_difference(a, b):
    n = min(len(a), len(b))
    differs = np.flatnonzero(np.any(a[:n] != b[:n], axis=1))
    return int(differs[0]) if differs.size else n


def test_roads_that_differ_only_ahead_give_identical_actions_until_the_car_gets_there():
    dry, s_dry, entry = drive_until_c1(TUNING)
    wet, s_wet, _ = drive_until_c1(C1_WET)
    split = first_difference(dry, wet)
    before = s_dry < entry
    assert before.sum() >= 20  # the car drove a while before C1
    # Bit for bit the same while the car is short of C1, and on the step that answers the first
    # observation inside it (that observation came from dry road too).
    assert split > int(np.flatnonzero(~before)[0])
    np.testing.assert_array_equal(s_dry[:split], s_wet[:split])
    assert split < len(dry), "C1's friction never changed what the agent did"


def test_a_planner_reading_the_true_map_diverges_before_the_car_gets_there():
    """The same comparison with the estimator replaced by the true map: the actions part while
    the car is still on the identical road, so the first test would catch a peeking agent."""
    dry, s_dry, entry = drive_until_c1(TUNING, peek=True)
    wet, _, _ = drive_until_c1(C1_WET, peek=True)
    split = first_difference(dry, wet)
    assert s_dry[split] < entry - 10.0


@pytest.mark.parametrize("name", ["smppi_estimated", "mppi_estimated"])
def test_estimated_presets_get_the_paper_observation_and_plan_with_estimated_friction(name):
    assert agent_env_kwargs(KART_ID, name) == {"observation": "paper"}
    _, table = load_agent_preset(name, KART_ID)
    assert table["model_options"]["weights"] == "vehicle_mlp_mu_low"
    agent, kwargs = estimated_agent(name)
    assert isinstance(agent.task, KartEstimatedFrictionTask)
    assert agent.task.observation_shape == (6,)
    assert agent.task.estimator.config.prior == table["friction_estimator"]["prior"]
    env = gym.make(KART_ID, **kwargs)
    obs, info = env.reset(seed=0)
    agent.reset(seed=0)
    for _ in range(3):
        action = agent.act(obs, info)
        assert env.action_space.contains(action.astype(np.float32))
        obs, _, _, _, info = env.step(action)
    env.close()


@pytest.mark.parametrize("observation", ["paper_mu", "track", "full"])
@pytest.mark.parametrize("name", ["smppi_estimated", "mppi_estimated"])
def test_estimated_agents_refuse_an_observation_that_carries_the_friction(name, observation):
    _, table = load_agent_preset(name, KART_ID)
    with pytest.raises(ValueError, match=f"must not be handed it.*observation='{observation}'"):
        make_mpc_agent(
            KART_ID, table, name=name, overrides=SMALL, env_kwargs={"observation": observation}
        )
    with pytest.raises(ValueError, match="observation"):  # through the front door as well
        make_agent(KART_ID, name, env_kwargs={"observation": observation})


def test_estimation_needs_a_friction_aware_model():
    _, table = load_agent_preset("smppi_estimated", KART_ID)
    blind = dict(table, model_options={"weights": "vehicle_mlp"})
    with pytest.raises(
        ValueError, match=r"friction_estimator and assumed_friction need .* friction-aware"
    ):
        make_mpc_agent(KART_ID, blind, name="x", overrides=SMALL, env_kwargs={})
    bad = dict(table, friction_estimator={"prior": 2.0})
    with pytest.raises(ValueError, match=r"x\.friction_estimator.*prior must lie within"):
        make_mpc_agent(KART_ID, bad, name="x", overrides=SMALL, env_kwargs={})


def test_the_map_survives_an_off_track_reset_and_not_a_new_episode():
    task = estimated_agent()[0].task
    obs = np.array([10.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    task.reset()
    task.state_from(obs, {})
    task.estimator.values[:] = 0.55
    task.estimator.written[:] = 1
    task.reset()  # what the agent does when the env reports off_track
    state = task.state_from(obs, {"off_track": True})
    np.testing.assert_array_equal(state[-5:-1], [0.55] * 4)
    task.reset()  # a new episode
    state = task.state_from(obs, {})
    np.testing.assert_array_equal(state[-5:-1], [task.estimator.config.prior] * 4)


@pytest.mark.parametrize("name", ["smppi_assumed", "mppi_assumed"])
def test_assumed_agents_plan_with_their_constant_on_any_road(name):
    """The told-a-constant baseline: the paper observation, the preset's friction at every
    look-ahead point whatever the road, and the same actions on two roads until they part."""
    _, table = load_agent_preset(name, KART_ID)
    states = []
    for world in (TUNING, C1_WET, {"scenario": "uniform", "mu": 0.3}):
        agent, kwargs = estimated_agent(name, dict(world))
        assert kwargs["observation"] == "paper"
        env = gym.make(KART_ID, **kwargs)
        obs, info = env.reset(seed=0)
        assert obs.shape == (6,)
        states.append(agent.task.state_from(obs, info))
        assert agent.task.trace() == {"friction_estimate": table["assumed_friction"]}
        env.close()
    for state in states:
        np.testing.assert_array_equal(state[-5:-1], [table["assumed_friction"]] * 4)
    np.testing.assert_array_equal(states[0], states[2])  # the road's friction never enters


@pytest.mark.parametrize(
    ("update", "match"),
    [
        ({"assumed_friction": 0.0}, r"assumed_friction must be a finite number > 0, got 0.0"),
        ({"assumed_friction": True}, r"x\.assumed_friction must be a number > 0, got True"),
        ({"assumed_friction": "wet"}, r"x\.assumed_friction must be a number > 0, got 'wet'"),
        ({"friction_estimator": {}}, r"friction_estimator .* and assumed_friction .* exclude"),
    ],
)
def test_assumed_friction_refuses_bad_values(update, match):
    _, table = load_agent_preset("smppi_assumed", KART_ID)
    with pytest.raises(ValueError, match=match):
        make_mpc_agent(KART_ID, dict(table, **update), name="x", overrides=SMALL, env_kwargs={})
    with pytest.raises(ValueError, match="must not be handed it"):
        make_mpc_agent(
            KART_ID, table, name="x", overrides=SMALL, env_kwargs={"observation": "paper_mu"}
        )
