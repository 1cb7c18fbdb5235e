"""Build agents from resolved preset tables."""

from __future__ import annotations

from typing import Any

import torch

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
