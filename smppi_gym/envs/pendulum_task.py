"""The pendulum's MPC task: observation to planning state, and the batched costs."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from smppi_gym.envs.pendulum import PendulumParams, pendulum_dynamics, pendulum_state_cost


@dataclass(frozen=True)
class PendulumTask:
    """Swing-up task for ``smppi_gym/PendulumSwingUp-v0`` and gymnasium's ``Pendulum-v1``.

    The planning state is [theta, theta_dot], recovered from the observation
    [cos theta, sin theta, theta_dot]. The running cost is the paper's ``theta^2 + 0.1 theta_dot^2``
    on the post-step state, plus ``torque_weight * u^2`` (0 for the swing-up env; 0.001 matches
    ``Pendulum-v1``'s reward).
    """

    params: PendulumParams = PendulumParams()
    torque_weight: float = 0.0

    observation_shape: tuple[int, ...] = (3,)
    state_dim: int = 2
    action_dim: int = 1

    @classmethod
    def for_env(cls, env_id: str) -> PendulumTask:
        """The task matching a registered pendulum id."""
        if env_id in ("smppi_gym/PendulumSwingUp-v0",):
            return cls()
        if env_id in ("Pendulum-v1",):
            return cls(torque_weight=0.001)
        raise ValueError(
            f"no pendulum task for {env_id!r}; "
            "valid: ['smppi_gym/PendulumSwingUp-v0', 'Pendulum-v1']"
        )

    @property
    def action_low(self) -> np.ndarray:
        return np.array([-self.params.max_torque])

    @property
    def action_high(self) -> np.ndarray:
        return np.array([self.params.max_torque])

    def state_from(self, obs: np.ndarray, info: dict[str, Any] | None = None) -> np.ndarray:
        """[theta, theta_dot] from an observation ``(3,)``; ``info`` is not needed."""
        return np.array([np.arctan2(obs[1], obs[0]), obs[2]], dtype=np.float64)

    def reset(self) -> None:
        """Nothing to clear: the pendulum's planning state is the observation alone."""

    def record(self, action: np.ndarray) -> None:
        """Nothing to keep: the pendulum models need no action history."""

    def dynamics(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """The analytic twin, ``(K, 2), (K, 1) -> (K, 2)``."""
        return pendulum_dynamics(states, actions, self.params)

    def running_cost(self, states: torch.Tensor, actions: torch.Tensor, t: int) -> torch.Tensor:
        """``(K,)`` cost of the post-step states ``(K, 2)`` and actions ``(K, 1)``."""
        cost = pendulum_state_cost(states)
        if self.torque_weight:
            cost = cost + self.torque_weight * actions[..., 0] ** 2
        return cost

    def state_cost(self, state: np.ndarray) -> float:
        """The env's state cost of one planning state (for success checks)."""
        theta = (state[0] + np.pi) % (2 * np.pi) - np.pi
        return float(theta**2 + 0.1 * state[1] ** 2)
