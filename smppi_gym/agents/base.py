"""The Agent protocol every policy in the package follows."""

from __future__ import annotations

from dataclasses import dataclass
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


@dataclass(frozen=True)
class EnvInterface:
    """The env an agent from a preset acts in, named by its observation errors.

    Attributes:
        env_id: the env's id.
        preset: the agent preset's name or path (``None``: not built from a preset by name).
        observation: the env's observation mode the agent needs (``None``: the env has none).
    """

    env_id: str
    preset: str | None
    observation: str | None

    def describe(self) -> str:
        """Which env to build, as a sentence part: the mode, then the call that builds it."""
        mode = f" with observation={self.observation!r}" if self.observation else ""
        preset = repr(self.preset) if self.preset is not None else "PRESET"
        return (
            f"it acts in {self.env_id}{mode}: build that env with gym.make({self.env_id!r}, "
            f"**smppi_gym.agents.agent_env_kwargs({self.env_id!r}, {preset}))"
        )


def check_observation(
    obs: Any, shape: tuple[int, ...], agent: str, interface: EnvInterface | None = None
) -> np.ndarray:
    """``obs`` as a float64 array of ``shape``, or ValueError naming the expected shape and,
    since a wrong shape usually means an env built without the agent preset's interface kwargs
    (e.g. its observation mode), the env to build (``interface``, where known). Nothing is
    changed before the check, so an agent's state is untouched by the error."""
    arr = np.asarray(obs, dtype=np.float64)
    if arr.shape != shape:
        how = (
            interface.describe()
            if interface is not None
            else "an agent from a preset acts in the env built with "
            "smppi_gym.agents.agent_env_kwargs(env_id, preset, env_kwargs)"
        )
        raise ValueError(f"{agent}: observation must have shape {shape}, got {arr.shape}; {how}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(
            f"{agent}: observation of shape {shape} must be finite, got {arr.tolist()}"
        )
    return arr
