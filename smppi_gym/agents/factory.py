"""Build agents from resolved preset tables."""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from smppi_gym.agents.base import Agent
from smppi_gym.agents.mpc import MPCAgent
from smppi_gym.control.config import MPPIConfig, SMPPIConfig, config_from_dict
from smppi_gym.control.controllers import MPPI, SMPPI
from smppi_gym.envs.pendulum_task import PendulumTask
from smppi_gym.models.pendulum_mlp import OnlineTrainer, OnlineTrainingConfig

MODELS = ("online_mlp", "analytic")
CONTROLLERS = ("mppi", "smppi")
KART_MODELS = ("learned", "oracle")
KART_MODEL_OBSERVATION = {"learned": "paper", "oracle": "full"}
"""The KartTrack observation each kart model plans from."""


def make_mpc_agent(
    env_id: str,
    table: dict[str, Any],
    *,
    name: str = "mpc",
    overrides: dict[str, Any] | None = None,
    device: torch.device | str = "cpu",
    dtype: torch.dtype = torch.float32,
    env_kwargs: dict[str, Any] | None = None,
) -> MPCAgent:
    """An :class:`MPCAgent` for ``env_id`` from a resolved agent table.

    The pendulum ids plan with the online MLP or the analytic twin (``model``); KartTrack is
    built by :func:`make_kart_mpc_agent` from ``env_kwargs`` (the env's course and friction).
    ``overrides`` replace controller config fields (used by tuning grids and quick runs).
    """
    KART_ID = "smppi_gym/KartTrack-v0"

    if env_id == KART_ID:
        return make_kart_mpc_agent(
            env_id,
            table,
            name=name,
            overrides=overrides,
            device=device,
            dtype=dtype,
            env_kwargs=env_kwargs,
        )
    if "cost" in table:
        raise ValueError(f"{name}: a 'cost' table configures the KartTrack cost, not {env_id}")
    task = PendulumTask.for_env(env_id)
    controller_kind = _controller_kind(table, name)
    model_kind = table.get("model", "online_mlp")
    if model_kind not in MODELS:
        raise ValueError(f"{name}: model must be one of {list(MODELS)}, got {model_kind!r}")
    learner: OnlineTrainer | None = None
    if model_kind == "online_mlp":
        learner = OnlineTrainer(
            config_from_dict(
                OnlineTrainingConfig, table.get("training", {}), source=f"{name}.training"
            ),
            dtype=dtype,
        )
        dynamics = learner.step
    else:
        dynamics = task.dynamics
    controller = _make_controller(
        controller_kind,
        dynamics,
        task.running_cost,
        _config_values(table, overrides),
        action_dim=task.action_dim,
        name=name,
        device=device,
        dtype=dtype,
    )
    return MPCAgent(controller, task, learner=learner, name=name)


def _controller_kind(table: dict[str, Any], name: str) -> str:
    kind = table["controller"]
    if kind not in CONTROLLERS:
        raise ValueError(f"{name}: controller must be one of {list(CONTROLLERS)}, got {kind!r}")
    return str(kind)


def _config_values(table: dict[str, Any], overrides: dict[str, Any] | None) -> dict[str, Any]:
    return dict(table.get("config", {}), **(overrides or {}))


def _make_controller(
    kind: str,
    dynamics: Any,
    running_cost: Any,
    values: dict[str, Any],
    *,
    action_dim: int,
    name: str,
    device: torch.device | str,
    dtype: torch.dtype,
) -> MPPI | SMPPI:
    if kind == "mppi":
        cfg = config_from_dict(MPPIConfig, values, source=f"{name}.config")
        return MPPI(dynamics, running_cost, cfg, action_dim=action_dim, device=device, dtype=dtype)
    scfg = config_from_dict(SMPPIConfig, values, source=f"{name}.config")
    return SMPPI(dynamics, running_cost, scfg, action_dim=action_dim, device=device, dtype=dtype)


def make_kart_mpc_agent(
    env_id: str,
    table: dict[str, Any],
    *,
    name: str = "mpc",
    overrides: dict[str, Any] | None = None,
    device: torch.device | str = "cpu",
    dtype: torch.dtype = torch.float32,
    env_kwargs: dict[str, Any] | None = None,
) -> MPCAgent:
    """An :class:`MPCAgent` for KartTrack: the paper's cost on the env's course, planning through
    the model named by the table's ``model`` key:

    - ``"learned"`` (default): the shipped history MLP
      (:class:`~smppi_gym.models.vehicle_mlp.LearnedVehicleModel`) with
      :class:`~smppi_gym.envs.kart.task.KartHistoryTask`, from the ``paper`` observation;
    - ``"oracle"``: :class:`~smppi_gym.envs.kart.oracle.OracleKartModel` (the plant's twin under
      the env's friction) with :class:`~smppi_gym.envs.kart.task.KartFullStateTask`, from the
      ``full`` observation (the preset adds ``env_kwargs = {observation = "full"}``).

    ``env_kwargs`` (the env the agent acts in) give the course, the friction and the vehicle
    parameters; they must ask for the model's observation and physical actions, else this raises
    ``ValueError``. The table's ``cost`` sub-table sets
    :class:`~smppi_gym.envs.kart.task.KartCostWeights` fields (unknown keys raise). The config's
    action bounds must lie inside the env's action box, and SMPPI's ``dt`` must be the env's
    control step (a plan step is a control step).
    """
    import gymnasium as gym

    from smppi_gym.envs.kart.env import KartTrackEnv
    from smppi_gym.envs.kart.oracle import OracleKartModel
    from smppi_gym.envs.kart.task import (
        KartCost,
        KartCostWeights,
        KartFullStateTask,
        KartHistoryTask,
    )
    from smppi_gym.models.vehicle_data import plant_hash
    from smppi_gym.models.vehicle_mlp import LearnedVehicleModel
    from smppi_gym.models.vehicle_training import load_default_vehicle_model

    controller_kind = _controller_kind(table, name)
    model_kind = table.get("model", "learned")
    if model_kind not in KART_MODELS:
        raise ValueError(
            f"{name}: on {env_id} model must be one of {list(KART_MODELS)}, got {model_kind!r}"
        )
    kwargs = dict(env_kwargs or {})
    want = KART_MODEL_OBSERVATION[model_kind]
    observation = kwargs.get("observation", "paper")
    if observation != want:
        hint = (
            ' (add env_kwargs = {observation = "full"} to the preset\'s kart table)'
            if want == "full"
            else ""
        )
        raise ValueError(
            f"{name}: model {model_kind!r} plans from the {want!r} observation, but the env "
            f"kwargs ask for observation={observation!r}{hint}"
        )
    if kwargs.get("normalize_actions", False):
        raise ValueError(
            f"{name}: MPC on {env_id} needs physical actions (normalize_actions=False)"
        )
    weights = config_from_dict(KartCostWeights, table.get("cost", {}), source=f"{name}.cost")
    probe = gym.make(env_id, **kwargs)
    try:
        base = probe.unwrapped
        if not isinstance(base, KartTrackEnv):
            raise ValueError(f"{name}: {env_id} did not build a KartTrackEnv")
        course, friction, params = base.course, base.friction, base.params
    finally:
        probe.close()
    values = _config_values(table, overrides)
    _check_kart_config(controller_kind, values, params, name)
    cost = KartCost(course, weights, device=device, dtype=dtype)
    task: KartHistoryTask | KartFullStateTask
    if model_kind == "learned":
        net, meta = load_default_vehicle_model(plant=plant_hash(params))
        if abs(meta.dt - params.control_dt) > 1e-9:
            raise ValueError(
                f"{name}: the shipped vehicle model steps {meta.dt} s, "
                f"the env {params.control_dt} s"
            )
        learned = LearnedVehicleModel(net, dt=meta.dt, device=device, dtype=dtype)
        task = KartHistoryTask(learned.history, dt=params.control_dt)
        dynamics = learned.step
    else:
        oracle = OracleKartModel(course, friction, params, device=device, dtype=dtype)
        task = KartFullStateTask()
        dynamics = oracle.step
    controller = _make_controller(
        controller_kind,
        dynamics,
        cost,
        values,
        action_dim=task.action_dim,
        name=name,
        device=device,
        dtype=dtype,
    )
    return MPCAgent(controller, task, name=name)


def _check_kart_config(kind: str, values: dict[str, Any], params: Any, name: str) -> None:
    """Action bounds inside the env's box (``VehicleParams.action_low/high``); SMPPI's dt equal
    to the control step."""
    low = np.broadcast_to(np.asarray(values.get("action_low", -np.inf), np.float64), (2,))
    high = np.broadcast_to(np.asarray(values.get("action_high", np.inf), np.float64), (2,))
    env_low, env_high = np.asarray(params.action_low), np.asarray(params.action_high)
    if np.any(low < env_low - 1e-9) or np.any(high > env_high + 1e-9):
        raise ValueError(
            f"{name}: action bounds {low.tolist()}..{high.tolist()} must lie inside the env's "
            f"action box {env_low.tolist()}..{env_high.tolist()} (VehicleParams.action_low/high)"
        )
    if kind == "smppi":
        dt = float(values.get("dt", 1.0))
        if abs(dt - params.control_dt) > 1e-9:
            raise ValueError(
                f"{name}: SMPPI's dt ({dt} s) must be the env's control step "
                f"({params.control_dt} s); rescale per-step values instead (see SMPPIConfig.dt)"
            )


def make_reference_driver(
    env_id: str,
    table: dict[str, Any],
    *,
    name: str = "reference_driver",
    env_kwargs: dict[str, Any] | None = None,
) -> Agent:
    """The KartTrack :class:`~smppi_gym.agents.reference_driver.ReferenceDriver` from a table
    with ``kind = "reference_driver"``, ``friction_aware`` (default true), ``v_max`` (m/s,
    default 40 km/h) and optional ``kwargs`` (its other constructor arguments). It drives the
    track and friction of the env built from ``env_kwargs``, which must keep the ``paper``
    observation and physical actions."""
    import gymnasium as gym

    from smppi_gym.agents.reference_driver import ReferenceDriver
    from smppi_gym.envs.kart.env import KartTrackEnv

    kwargs = dict(env_kwargs or {})
    if kwargs.get("observation", "paper") != "paper" or kwargs.get("normalize_actions", False):
        raise ValueError(
            f"{name}: the reference driver needs observation='paper' and physical actions "
            f"(normalize_actions=False); the env kwargs are {kwargs}"
        )
    probe = gym.make(env_id, **kwargs)
    try:
        base = probe.unwrapped
        if not isinstance(base, KartTrackEnv):
            raise ValueError(f"{name}: the reference driver drives KartTrack envs, not {env_id}")
        driver = ReferenceDriver(
            base.course,
            base.friction,
            friction_aware=bool(table.get("friction_aware", True)),
            v_max=float(table.get("v_max", 40.0 / 3.6)),
            params=base.params,
            **dict(table.get("kwargs", {})),
        )
    finally:
        probe.close()
    driver.name = name
    return driver


@dataclass(frozen=True)
class AgentRequest:
    """What an agent builder of :data:`smppi_gym.presets.AGENT_KINDS` gets: the env id, the
    resolved table, the agent's name, the kwargs of the env it acts in and, where the caller
    already built that env, its ``(observation_space, action_space)``."""

    env_id: str
    table: dict[str, Any]
    name: str
    env_kwargs: dict[str, Any]
    spaces: tuple[gym.Space[Any], gym.Space[Any]] | None = None


def build_mpc_agent(request: AgentRequest) -> Agent:
    return make_mpc_agent(
        request.env_id, request.table, name=request.name, env_kwargs=request.env_kwargs
    )


def build_reference_driver(request: AgentRequest) -> Agent:
    return make_reference_driver(
        request.env_id, request.table, name=request.name, env_kwargs=request.env_kwargs
    )


def build_python_agent(request: AgentRequest) -> Agent:
    """``entry_point(env_id=..., name=..., **kwargs)`` must return an :class:`Agent`."""
    table, name = request.table, request.name
    module, _, func = str(table["entry_point"]).partition(":")
    if not module or not func:
        raise ValueError(
            f"{name}: entry_point must be 'module:function', got {table['entry_point']!r}"
        )
    factory = getattr(importlib.import_module(module), func)
    agent = factory(env_id=request.env_id, name=name, **dict(table.get("kwargs", {})))
    if not isinstance(agent, Agent):
        raise ValueError(f"{name}: {table['entry_point']} did not return an Agent")
    return agent


def build_sb3_agent(request: AgentRequest) -> Agent:
    """An :class:`~smppi_gym.agents.sb3.SB3Agent` from the table's ``policy`` file. Its spaces
    are the request's; without them (a caller that has not built the env) one env is built from
    ``env_kwargs`` to read them, since only the env knows its spaces."""
    from smppi_gym.agents.sb3 import SB3Agent

    table, env_id = request.table, request.env_id
    if "policy" not in table:
        raise ValueError(
            f"{request.name}: no policy for {env_id}; train one with `smppi-gym train-rl --env "
            f"{env_id} --algo {table['algo']}` and set policy = '<path>' in the preset's "
            f'["{env_id}"] table'
        )
    spaces = request.spaces
    if spaces is None:
        env = gym.make(env_id, **request.env_kwargs)
        spaces = (env.observation_space, env.action_space)
        env.close()
    return SB3Agent.load(
        table["policy"],
        observation_space=spaces[0],
        action_space=spaces[1],
        name=request.name,
        env_kwargs=request.env_kwargs,
    )


def make_agent_from_table(
    env_id: str,
    table: dict[str, Any],
    *,
    name: str = "agent",
    env_kwargs: dict[str, Any] | None = None,
    spaces: tuple[gym.Space[Any], gym.Space[Any]] | None = None,
) -> Agent:
    """An agent of any kind from a resolved preset table (see :func:`make_agent`), built by its
    kind's builder in :data:`smppi_gym.presets.AGENT_KINDS`. ``spaces`` are the
    ``(observation_space, action_space)`` of the env the agent acts in, where already built."""
    from smppi_gym.presets import AGENT_KINDS, agent_kind

    module, _, func = AGENT_KINDS[agent_kind(table, name)].builder.partition(":")
    builder = getattr(importlib.import_module(module), func)
    request = AgentRequest(env_id, table, name, dict(env_kwargs or {}), spaces)
    agent: Agent = builder(request)
    return agent


def make_agent(
    env_id: str,
    name_or_path: str,
    *,
    name: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> Agent:
    """Any agent from a preset name or ``.toml`` path, dispatching on the preset's kind:
    a ``controller`` key builds an :class:`MPCAgent`, ``kind = "sb3"`` (or an ``algo`` key) an
    :class:`~smppi_gym.agents.sb3.SB3Agent` from its ``policy`` file, ``kind = "python"`` calls
    ``entry_point(env_id=..., name=..., **kwargs)``, ``kind = "reference_driver"`` builds the
    KartTrack reference driver.

    ``env_kwargs`` are the env's; the preset's own ``env_kwargs`` (its interface, e.g. an RL
    policy's observation mode) are merged in by :func:`smppi_gym.presets.merge_env_kwargs`,
    which raises ``ValueError`` on a key both set differently. Build the env the agent acts in
    with :func:`agent_env_kwargs`."""
    from smppi_gym.presets import load_agent_preset, merge_env_kwargs

    preset_name, table = load_agent_preset(name_or_path, env_id)
    label = name or preset_name
    merged = merge_env_kwargs(
        env_kwargs or {}, table.get("env_kwargs", {}), agent=label, source="env_kwargs"
    )
    return make_agent_from_table(env_id, table, name=label, env_kwargs=merged)


def agent_env_kwargs(
    env_id: str, name_or_path: str, env_kwargs: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The kwargs of the env the agent preset ``name_or_path`` acts in: ``env_kwargs`` plus the
    preset's ``env_kwargs`` (see :func:`smppi_gym.presets.merge_env_kwargs`)."""
    from smppi_gym.presets import load_agent_preset, merge_env_kwargs

    preset_name, table = load_agent_preset(name_or_path, env_id)
    return merge_env_kwargs(
        env_kwargs or {}, table.get("env_kwargs", {}), agent=preset_name, source="env_kwargs"
    )
