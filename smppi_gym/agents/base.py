"""The Agent protocol every policy in the package follows."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np


class UntrustedCodeError(ValueError):
    """Building this agent would run code named by or stored in a file (a ``kind = "python"``
    preset's ``entry_point``, a full stable-baselines3 model archive, a policy file that needs
    more than weights-only unpickling) and the caller did not opt in with ``trusted=True``
    (``--trusted`` on the command line). See ``docs/security.md``."""


TRUST_HINT = "pass --trusted on the command line (trusted=True in Python) only if you trust it"
"""How to opt in, as every :class:`UntrustedCodeError` message ends."""


@runtime_checkable
class Agent(Protocol):
    """A policy for a gymnasium loop.

    ``act`` must work without ``info``; an agent may use it when given (an MPC agent can learn
    from it that the env moved the system, e.g. put the kart back at the start).
    """

    name: str

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode (clear plans and histories); reseed if ``seed`` is given."""
        ...

    def act(self, obs: np.ndarray, info: dict[str, Any] | None = None) -> np.ndarray:
        """The action for observation ``obs``, as a float array in the env's action units."""
        ...


def check_observation(obs: Any, shape: tuple[int, ...], agent: str) -> np.ndarray:
    """``obs`` as a float64 array of ``shape``, or ValueError naming the expected shape (and,
    since a wrong shape usually means an env built without the agent preset's interface kwargs,
    how to build the env the agent acts in)."""
    arr = np.asarray(obs, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(
            f"{agent}: observation must have shape {shape}, got {arr.shape}; an agent from a "
            "preset acts in the env built with smppi_gym.agents.agent_env_kwargs(env_id, "
            "preset, env_kwargs) (its preset's env_kwargs, e.g. an RL policy's observation mode)"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(
            f"{agent}: observation of shape {shape} must be finite, got {arr.tolist()}"
        )
    return arr
