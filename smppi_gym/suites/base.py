"""What an env's suite gives the generic code (factory, runner, CLI), and the registry.

A :class:`Suite` owns everything specific to one env: the MPC parts per model kind (task,
dynamics, cost and their config checks), the episode scorer, the extra table columns and
figures of a comparison, the success criterion and the agents a comparison runs by default.
Suites register by env id (like ``gymnasium.register``); generic code asks :func:`find_suite` or
:func:`get_suite` and never branches on an env id.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import gymnasium as gym
    import torch

    from smppi_gym.agents.base import EnvInterface
    from smppi_gym.agents.mpc import MPCTask, OnlineLearner
    from smppi_gym.control.memory import RolloutMemory


@dataclass(frozen=True)
class AgentRequest:
    """What an agent builder of :data:`smppi_gym.presets.AGENT_KINDS` gets: the env id, the
    resolved table, the agent's name, the kwargs of the env it acts in, where the caller
    already built that env its ``(observation_space, action_space)``, and that env as the
    agent's observation errors name it. ``trusted``: the caller allows agents that run code from
    files (a ``kind = "python"`` entry point, a full SB3 model archive); builders of such agents
    refuse otherwise."""

    env_id: str
    table: dict[str, Any]
    name: str
    env_kwargs: dict[str, Any]
    spaces: tuple[gym.Space[Any], gym.Space[Any]] | None = None
    interface: EnvInterface | None = None
    trusted: bool = False


@dataclass(frozen=True)
class MPCRequest:
    """What a suite's :attr:`Suite.mpc_parts` gets: the resolved agent table, its controller kind
    (``"mppi"`` or ``"smppi"``), the controller config values (the table's ``config`` with any
    overrides), the env kwargs and the torch device and dtype to plan on."""

    env_id: str
    table: dict[str, Any]
    name: str
    env_kwargs: dict[str, Any]
    controller: str
    values: dict[str, Any]
    device: torch.device | str
    dtype: torch.dtype


@dataclass(frozen=True)
class MPCParts:
    """The env's share of an MPC agent: the task (planning state from observations), the
    batched ``dynamics(states (K, n), actions (K, m)) -> (K, n)``, the controller's running cost
    an optional online learner that the agent feeds with transitions, and an optional fused
    ``rollout(state (n,), actions (K, T, m)) -> state cost (K,)`` that the controller runs
    instead of stepping ``dynamics`` and ``cost`` (the same function, faster).
    ``blocked_rollout``: that rollout splits its samples over torch's threads itself
    (:func:`smppi_gym.parallel.map_blocks`), so the agent runs the rest of each act on one
    (:func:`smppi_gym.parallel.one_torch_thread`). ``rollout_memory``: what the model holds per
    sample during one command, for the controller's memory estimate (default: a model stepped
    per plan step; see :class:`smppi_gym.control.memory.RolloutMemory`)."""

    task: MPCTask
    dynamics: Callable[..., Any]
    cost: Callable[..., Any]
    learner: OnlineLearner | None = None
    rollout: Callable[..., Any] | None = None
    blocked_rollout: bool = False
    rollout_memory: RolloutMemory | None = None


EpisodeScorer = Callable[[Any], dict[str, float]]
"""``score(episode) -> {column: value}`` on a finished episode record
(:class:`smppi_gym.runner.episodes.EpisodeResult`: ``costs``, ``actions``, ``states``,
``env_summary``)."""
FigureHook = Callable[[Sequence[Any], Path], list[Path]]
"""``figures(episodes, out) -> written paths``, beside the generic comparison figures."""
TableColumn = tuple[str, str, int]
"""``(header, score column, digits)`` of an extra column in the comparison table."""


@dataclass(frozen=True)
class Suite:
    """One env's specifics (see the module docstring). ``env_ids`` are the ids it serves."""

    env_ids: tuple[str, ...]
    mpc_parts: Callable[[MPCRequest], MPCParts] | None = None
    score: EpisodeScorer | None = None
    table_columns: tuple[TableColumn, ...] = ()
    figures: FigureHook | None = None
    success: Callable[[np.ndarray], int] | None = None
    default_agents: tuple[str, ...] = field(default=())
    action_labels: tuple[str, ...] = ()
    """Per action dimension, its name with its unit (the comparison figures' axis labels)."""
    provenance: Callable[[Mapping[str, Any]], dict[str, Any]] | None = None
    """What this env's agents add to a results row's provenance from their resolved table (the
    kart: the default vehicle model's weights, the cost's track margin); see
    :func:`smppi_gym.runner.provenance.provenance`."""
    trace_info: tuple[str, ...] = ()
    """The info values an episode of this env records at every step (the kart: where the car
    is, the friction under it, the corner and the lap), for evaluations that may know what
    the agent does not (:attr:`smppi_gym.runner.episodes.EpisodeResult.trace`)."""


_SUITES: dict[str, Suite] = {}


def register_suite(suite: Suite) -> Suite:
    """Register ``suite`` under each of its env ids (``ValueError`` if one is taken)."""
    taken = [env_id for env_id in suite.env_ids if env_id in _SUITES]
    if taken:
        raise ValueError(f"a suite is already registered for {taken}")
    for env_id in suite.env_ids:
        _SUITES[env_id] = suite
    return suite


def find_suite(env_id: str) -> Suite | None:
    """The suite registered for ``env_id``, or None (an env without specifics)."""
    return _SUITES.get(env_id)


def get_suite(env_id: str) -> Suite:
    """The suite registered for ``env_id``; ``ValueError`` naming the registered ids if none."""
    suite = _SUITES.get(env_id)
    if suite is None:
        raise ValueError(f"no suite for env {env_id!r}; registered: {sorted(_SUITES)}")
    return suite


def registered_suites() -> Mapping[str, Suite]:
    """Every registered env id and its suite (read only)."""
    return dict(_SUITES)
