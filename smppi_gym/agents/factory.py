"""Build agents from resolved preset tables."""

from __future__ import annotations

import importlib
from typing import Any

import torch

from smppi_gym.agents.base import Agent
from smppi_gym.agents.mpc import MPCAgent
from smppi_gym.control.config import MPPIConfig, SMPPIConfig, config_from_dict
from smppi_gym.control.controllers import MPPI, SMPPI
from smppi_gym.envs.pendulum_task import PendulumTask
from smppi_gym.models.pendulum_mlp import OnlineTrainer, OnlineTrainingConfig

MODELS = ("online_mlp", "analytic")
CONTROLLERS = ("mppi", "smppi")


def make_mpc_agent(
    env_id: str,
    table: dict[str, Any],
    *,
    name: str = "mpc",
    overrides: dict[str, Any] | None = None,
    device: torch.device | str = "cpu",
    dtype: torch.dtype = torch.float32,
) -> MPCAgent:
    """An :class:`MPCAgent` for a pendulum env id from a resolved agent table.

    ``overrides`` replace controller config fields (used by tuning grids).
    """
    task = PendulumTask.for_env(env_id)
    controller_kind = table["controller"]
    if controller_kind not in CONTROLLERS:
        raise ValueError(
            f"{name}: controller must be one of {list(CONTROLLERS)}, got {controller_kind!r}"
        )
    model_kind = table.get("model", "online_mlp")
    if model_kind not in MODELS:
        raise ValueError(f"{name}: model must be one of {list(MODELS)}, got {model_kind!r}")
    values = dict(table.get("config", {}), **(overrides or {}))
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
    controller: MPPI | SMPPI
    if controller_kind == "mppi":
        cfg = config_from_dict(MPPIConfig, values, source=f"{name}.config")
        controller = MPPI(
            dynamics, task.running_cost, cfg, action_dim=task.action_dim, device=device, dtype=dtype
        )
    else:
        scfg = config_from_dict(SMPPIConfig, values, source=f"{name}.config")
        controller = SMPPI(
            dynamics,
            task.running_cost,
            scfg,
            action_dim=task.action_dim,
            device=device,
            dtype=dtype,
        )
    return MPCAgent(controller, task, learner=learner, name=name)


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


def make_agent_from_table(
    env_id: str,
    table: dict[str, Any],
    *,
    name: str = "agent",
    env_kwargs: dict[str, Any] | None = None,
) -> Agent:
    """An agent of any kind from a resolved preset table (see :func:`make_agent`)."""
    from smppi_gym.presets import agent_kind

    kind = agent_kind(table, name)
    if kind == "mpc":
        return make_mpc_agent(env_id, table, name=name)
    if kind == "reference_driver":
        return make_reference_driver(env_id, table, name=name, env_kwargs=env_kwargs)
    if kind == "python":
        module, _, func = str(table["entry_point"]).partition(":")
        if not module or not func:
            raise ValueError(
                f"{name}: entry_point must be 'module:function', got {table['entry_point']!r}"
            )
        factory = getattr(importlib.import_module(module), func)
        agent = factory(env_id=env_id, name=name, **dict(table.get("kwargs", {})))
        if not isinstance(agent, Agent):
            raise ValueError(f"{name}: {table['entry_point']} did not return an Agent")
        return agent
    import gymnasium as gym

    from smppi_gym.agents.sb3 import SB3Agent

    if "policy" not in table:
        raise ValueError(
            f"{name}: no policy for {env_id}; train one with `smppi-gym train-rl --env {env_id} "
            f"--algo {table['algo']}` and set policy = '<path>' in the preset's "
            f'["{env_id}"] table'
        )
    probe = gym.make(env_id, **(env_kwargs or {}))
    try:
        return SB3Agent.load(
            table["policy"],
            observation_space=probe.observation_space,
            action_space=probe.action_space,
            name=name,
            env_kwargs=env_kwargs or {},
        )
    finally:
        probe.close()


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
