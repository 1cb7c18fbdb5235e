"""gymnasium environments and their batched torch twins."""

from smppi_gym.envs.pendulum import (
    PendulumParams,
    PendulumSwingUpEnv,
    angle_normalize,
    pendulum_dynamics,
    pendulum_state_cost,
)

__all__ = [
    "PendulumParams",
    "PendulumSwingUpEnv",
    "angle_normalize",
    "pendulum_dynamics",
    "pendulum_state_cost",
]
