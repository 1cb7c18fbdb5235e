"""Agents for the comparison-runner tests (``kind = "python"`` presets point here)."""

from __future__ import annotations

import os
from typing import Any

import numpy as np

TINY_ENV = """env_id = "smppi_gym/PendulumSwingUp-v0"
steps = {steps}
seeds = [0]
reset_options = [{{ theta_dot = 0.5 }}]
"""
"""A one-episode pendulum env preset (``.format(steps=N)``) for the runner tests."""
TINY_MPPI = """[default]
controller = "mppi"
label = "MPPI"
model = "analytic"
[default.config]
num_samples = 16
horizon = 5
action_low = -2.0
action_high = 2.0
"""
"""A small MPPI agent preset on the analytic pendulum for the runner tests."""


class FlakyAgent:
    """Constant torque; on ``bad_seed`` it raises (``mode="raise"``) or kills its process."""

    def __init__(self, name: str, bad_seed: int, mode: str) -> None:
        self.name, self.bad_seed, self.mode = name, bad_seed, mode
        self.seed: int | None = None

    def reset(self, seed: int | None = None) -> None:
        self.seed = seed

    def act(self, obs: np.ndarray, info: dict[str, Any] | None = None) -> np.ndarray:
        if self.seed == self.bad_seed:
            if self.mode == "exit":
                os._exit(3)
            raise RuntimeError(f"flaky agent refuses seed {self.seed}")
        return np.array([0.5])


def make_flaky(env_id: str, name: str, bad_seed: int = 1, mode: str = "raise") -> FlakyAgent:
    return FlakyAgent(name, bad_seed, mode)


def make_nan_mpc(env_id: str, name: str, num_samples: int = 16) -> Any:
    """An MPPI agent on the pendulum task whose model returns NaN for every sample: the
    controller never finds a finite cost and keeps its (zero) plan."""
    import torch

    from smppi_gym.agents.mpc import MPCAgent
    from smppi_gym.control.config import MPPIConfig
    from smppi_gym.control.controllers import MPPI
    from smppi_gym.envs.pendulum_task import PendulumTask

    task = PendulumTask.for_env(env_id)

    def nan_dynamics(states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return torch.full_like(states, float("nan"))

    cfg = MPPIConfig(num_samples=num_samples, horizon=5, action_low=-2.0, action_high=2.0)
    controller = MPPI(nan_dynamics, task.running_cost, cfg, action_dim=task.action_dim)
    return MPCAgent(controller, task, name=name)
