"""Build agents from resolved preset tables: one builder per agent kind
(:data:`smppi_gym.presets.AGENT_KINDS`); what is specific to an env comes from its suite.

Trust: a ``kind = "python"`` table calls the function its ``entry_point`` names, and a full
stable-baselines3 model archive as an SB3 table's ``policy`` is unpickled with cloudpickle; both
run code from a file, so they are built only with ``trusted=True`` (``--trusted`` on the command
line) and raise :class:`~smppi_gym.agents.base.UntrustedCodeError` otherwise
(:func:`untrusted_code` says which tables need it)."""

from __future__ import annotations

import importlib
import inspect
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from smppi_gym.agents.base import TRUST_HINT, Agent, EnvInterface, UntrustedCodeError
from smppi_gym.agents.mpc import MPCAgent
from smppi_gym.control.config import MPPIConfig, SMPPIConfig, config_from_dict
from smppi_gym.control.controllers import MPPI, SMPPI
from smppi_gym.suites.base import AgentRequest, MPCParts

CONTROLLERS = ("mppi", "smppi")


def make_mpc_agent(
    env_id: str,
    table: dict[str, Any],
    *,
    name: str = "mpc",
    overrides: dict[str, Any] | None = None,
    device: torch.device | str = "cpu",
    dtype: torch.dtype = torch.float32,
    env_kwargs: dict[str, Any] | None = None,
    action_space: gym.Space[Any] | None = None,
    interface: EnvInterface | None = None,
) -> MPCAgent:
    """An :class:`MPCAgent` for ``env_id`` from a resolved agent table: the table's
    ``controller`` (MPPI or SMPPI, configured by its ``config``) on the parts that the env's
    suite builds for the table's ``model`` (task, dynamics, cost; see
    :attr:`smppi_gym.suites.Suite.mpc_parts`) from ``env_kwargs`` (the env the agent acts in).
    ``overrides`` replace controller config fields (used by tuning grids and quick runs).

    Config values are checked by name (types, ranges, one entry per action dimension); with the
    env's ``action_space`` (a ``Box``) the finite action bounds must also lie inside it.
    ``interface``: the env the agent acts in, named when an observation does not fit."""
    from smppi_gym.suites import MPCRequest, get_suite

    suite = get_suite(env_id)
    if suite.mpc_parts is None:
        raise ValueError(f"{name}: the {env_id} suite builds no MPC agents")
    controller_kind = _controller_kind(table, name)
    values = dict(table.get("config", {}), **(overrides or {}))
    request = MPCRequest(
        env_id, table, name, dict(env_kwargs or {}), controller_kind, values, device, dtype
    )
    parts = suite.mpc_parts(request)
    controller = _make_controller(
        controller_kind, parts, values, name=name, device=device, dtype=dtype
    )
    if action_space is not None:
        check_bounds_in_space(controller.config, action_space, f"{name}.config")
    return MPCAgent(
        controller,
        parts.task,
        learner=parts.learner,
        name=name,
        one_torch_thread=parts.blocked_rollout,
        interface=interface,
    )


def _controller_kind(table: dict[str, Any], name: str) -> str:
    kind = table["controller"]
    if kind not in CONTROLLERS:
        raise ValueError(f"{name}: controller must be one of {list(CONTROLLERS)}, got {kind!r}")
    return str(kind)


def _make_controller(
    kind: str, parts: MPCParts, values: dict[str, Any], **kwargs: Any
) -> MPPI | SMPPI:
    """The controller of ``kind`` on the suite's ``parts``; ``kwargs``: name, device, dtype.
    Config errors name ``<name>.config`` (the per-action shapes are checked against the task's
    action dimension only here, by the controller)."""
    source = f"{kwargs.pop('name')}.config"
    common = {
        "action_dim": parts.task.action_dim,
        "rollout": parts.rollout,
        "rollout_memory": parts.rollout_memory,
        **kwargs,
    }
    cls: type[MPPIConfig] | type[SMPPIConfig] = MPPIConfig if kind == "mppi" else SMPPIConfig
    cfg = config_from_dict(cls, values, source=source)
    try:
        if isinstance(cfg, MPPIConfig):
            return MPPI(parts.dynamics, parts.cost, cfg, **common)
        return SMPPI(parts.dynamics, parts.cost, cfg, **common)
    except ValueError as err:
        raise ValueError(f"{source}: {err}") from err


def check_bounds_in_space(
    cfg: MPPIConfig | SMPPIConfig, action_space: gym.Space[Any], source: str
) -> None:
    """The config's finite ``action_low``/``action_high`` must lie inside the env's action box
    (the env would clip anything outside, so the plan would be made for actions it never
    applies); infinite bounds mean "unbounded" and are left to the env."""
    if not isinstance(action_space, gym.spaces.Box):
        return
    env_low = np.asarray(action_space.low, np.float64).reshape(-1)
    env_high = np.asarray(action_space.high, np.float64).reshape(-1)
    low = np.broadcast_to(np.asarray(cfg.action_low, np.float64), env_low.shape)
    high = np.broadcast_to(np.asarray(cfg.action_high, np.float64), env_high.shape)
    for key, bound, bad in (
        ("action_low", low, np.isfinite(low) & (low < env_low - 1e-9)),
        ("action_high", high, np.isfinite(high) & (high > env_high + 1e-9)),
    ):
        if bad.any():
            raise ValueError(
                f"{source}.{key}: {bound.tolist()} must lie inside the env's action space "
                f"(low {env_low.tolist()}, high {env_high.tolist()})"
            )


def build_mpc_agent(request: AgentRequest) -> Agent:
    return make_mpc_agent(
        request.env_id,
        request.table,
        name=request.name,
        env_kwargs=request.env_kwargs,
        action_space=request.spaces[1] if request.spaces is not None else None,
        interface=request.interface,
    )


def untrusted_code(table: dict[str, Any], name: str) -> str | None:
    """Why building the agent of ``table`` runs code from a file (a ``kind = "python"``
    entry point, a full SB3 model archive as its ``policy``), or ``None``. A policy file that is
    missing or unreadable is left to its loader, which names the problem."""
    from smppi_gym.presets import agent_kind

    kind = agent_kind(table, name)
    if kind == "python":
        return _python_refusal(table, name)
    if kind == "sb3" and "policy" in table:
        from smppi_gym.agents.sb3 import model_archive_refusal, resolve_policy_path
        from smppi_gym.weight_files import SB3_MODEL_ARCHIVE, archive_kind

        path = resolve_policy_path(table["policy"])
        try:
            is_model = path.is_file() and archive_kind(path) == SB3_MODEL_ARCHIVE
        except ValueError:
            return None
        return model_archive_refusal(path) if is_model else None
    return None


def _python_refusal(table: dict[str, Any], name: str) -> str:
    return (
        f"{name}: kind = 'python' calls entry_point {table['entry_point']!r}, which runs "
        f"Python code with your rights; {TRUST_HINT}"
    )


def build_python_agent(request: AgentRequest) -> Agent:
    """``entry_point(env_id=..., name=..., **kwargs)`` must return an :class:`Agent`; only
    for a request with ``trusted`` (:class:`~smppi_gym.agents.base.UntrustedCodeError`
    otherwise, before anything is imported)."""
    table, name = request.table, request.name
    if not request.trusted:
        raise UntrustedCodeError(_python_refusal(table, name))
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
        interface=request.interface,
        trusted=request.trusted,
    )


def observation_mode(env_id: str, env_kwargs: dict[str, Any]) -> str | None:
    """The observation mode of the env ``gym.make(env_id, **env_kwargs)`` builds: its
    ``observation`` kwarg, else the registered or constructor default; ``None`` for an env
    without one (or not registered)."""
    if "observation" in env_kwargs:
        return str(env_kwargs["observation"])
    try:
        spec = gym.spec(env_id)
    except gym.error.Error:
        return None
    if "observation" in spec.kwargs:
        return str(spec.kwargs["observation"])
    creator: Any = spec.entry_point
    if isinstance(creator, str):
        creator = gym.envs.registration.load_env_creator(creator)
    if not callable(creator):
        return None
    param = inspect.signature(creator).parameters.get("observation")
    return None if param is None or param.default is param.empty else str(param.default)


def make_agent_from_table(
    env_id: str,
    table: dict[str, Any],
    *,
    name: str = "agent",
    env_kwargs: dict[str, Any] | None = None,
    spaces: tuple[gym.Space[Any], gym.Space[Any]] | None = None,
    preset: str | None = None,
    trusted: bool = False,
) -> Agent:
    """An agent of any kind from a resolved preset table (see :func:`make_agent`), built by its
    kind's builder in :data:`smppi_gym.presets.AGENT_KINDS`. ``spaces`` are the
    ``(observation_space, action_space)`` of the env the agent acts in, where already built;
    ``preset``, the preset's name or path, is named (with the observation mode of
    ``env_kwargs``) when the agent is given an observation of another shape. ``trusted``: allow
    agents that run code from files (see the module docstring)."""
    from smppi_gym.presets import AGENT_KINDS, agent_kind

    module, _, func = AGENT_KINDS[agent_kind(table, name)].builder.partition(":")
    builder = getattr(importlib.import_module(module), func)
    kwargs = dict(env_kwargs or {})
    interface = EnvInterface(env_id, preset, observation_mode(env_id, kwargs))
    request = AgentRequest(
        env_id, table, name, kwargs, spaces, interface=interface, trusted=trusted
    )
    agent: Agent = builder(request)
    return agent


def make_agent(
    env_id: str,
    name_or_path: str,
    *,
    name: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
    trusted: bool = False,
) -> Agent:
    """Any agent from a preset name or ``.toml`` path, dispatching on the preset's kind:
    a ``controller`` key builds an :class:`MPCAgent`, ``kind = "sb3"`` (or an ``algo`` key) an
    :class:`~smppi_gym.agents.sb3.SB3Agent` from its ``policy`` file, ``kind = "python"`` calls
    ``entry_point(env_id=..., name=..., **kwargs)``; the other kinds of
    :data:`smppi_gym.presets.AGENT_KINDS` come from env suites (the kart's reference driver).

    ``env_kwargs`` are the env's; the preset's own ``env_kwargs`` (its interface, e.g. an RL
    policy's observation mode) are merged in by :func:`smppi_gym.presets.merge_env_kwargs`,
    which raises ``ValueError`` on a key both set differently. Build the env the agent acts in
    with :func:`agent_env_kwargs`: an observation of another shape raises ``ValueError`` on the
    first ``act``, naming the observation mode the agent needs and that call. ``trusted``: allow
    agents that run code from a file (a ``kind = "python"`` preset, a full SB3 model archive as
    ``policy``); without it they raise :class:`~smppi_gym.agents.base.UntrustedCodeError`."""
    from smppi_gym.presets import load_agent_preset, merge_env_kwargs

    preset_name, table = load_agent_preset(name_or_path, env_id)
    label = name or preset_name
    merged = merge_env_kwargs(
        env_kwargs or {}, table.get("env_kwargs", {}), agent=label, source="env_kwargs"
    )
    return make_agent_from_table(
        env_id, table, name=label, env_kwargs=merged, preset=name_or_path, trusted=trusted
    )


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
