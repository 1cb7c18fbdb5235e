"""MPCAgent: a sampling controller planning through a dynamics model on an env's task."""

from __future__ import annotations

from contextlib import nullcontext
from typing import Any, Protocol

import numpy as np
import torch

from smppi_gym.agents.base import EnvInterface, check_observation
from smppi_gym.control.controllers import MPPI, SMPPI, Diagnostics
from smppi_gym.parallel import one_torch_thread


class MPCTask(Protocol):
    """What an env contributes to MPC: the planning state from an observation (the costs go to
    the controller). ``record`` sees each applied action, so a task can keep a state-action
    history for a model that needs one; ``reset`` clears it."""

    @property
    def observation_shape(self) -> tuple[int, ...]: ...

    @property
    def action_dim(self) -> int: ...

    def state_from(self, obs: np.ndarray, info: dict[str, Any] | None = None) -> np.ndarray: ...

    def reset(self) -> None: ...

    def record(self, action: np.ndarray) -> None: ...


class OnlineLearner(Protocol):
    """A model that learns from the transitions the agent sees."""

    def reset(self, seed: int | None = None) -> None: ...

    def add(self, state: np.ndarray, action: np.ndarray, next_state: np.ndarray) -> bool: ...


class MPCAgent:
    """controller + task + model, with optional online learning.

    The controller was built with the model's ``step`` as its dynamics and the task's cost. When
    ``learner`` is given, each ``act`` first records the transition from the previous state and
    action to the current state, so the model learns from the first step on. An env reset
    within the episode (``info["off_track"]``, the kart put back at the start) resets the plan
    and the task's history. ``one_torch_thread``: the controller's rollout splits its samples
    over torch's threads itself, so each act (the task's planning state and the command) runs
    under :func:`~smppi_gym.parallel.one_torch_thread`. ``interface``: the env the agent acts in,
    named when an observation does not fit the task.
    """

    def __init__(
        self,
        controller: MPPI | SMPPI,
        task: MPCTask,
        *,
        learner: OnlineLearner | None = None,
        name: str = "mpc",
        one_torch_thread: bool = False,
        interface: EnvInterface | None = None,
    ) -> None:
        self.controller = controller
        self.task = task
        self.learner = learner
        self.name = name
        self.one_torch_thread = one_torch_thread
        self.interface = interface
        self._prev: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def diagnostics(self) -> Diagnostics | None:
        return self.controller.diagnostics

    def trace(self) -> dict[str, float]:
        """What the task reports of its last planning state, for the episode's record (an
        estimated-friction task: its friction estimate under the car); empty for most."""
        task_trace = getattr(self.task, "trace", None)
        return task_trace() if callable(task_trace) else {}

    def reset(self, seed: int | None = None) -> None:
        self.controller.reset(seed)
        self.task.reset()
        if self.learner is not None:
            self.learner.reset(seed)
        self._prev = None

    def act(self, obs: np.ndarray, info: dict[str, Any] | None = None) -> np.ndarray:
        """The controller's first action ``(m,)`` for ``obs``. When ``info["off_track"]`` says
        the env has just put the car back at the start, the plan made for the old place, the
        task's history and the pending transition (which would span the jump) are dropped
        first; the sampling generator runs on (no reseeding)."""
        arr = check_observation(obs, self.task.observation_shape, self.name, self.interface)
        if info is not None and info.get("off_track", False):
            self.controller.reset(None)
            self.task.reset()
            self._prev = None
        # The task too: an estimated-friction task's model pass is a few small torch ops, which
        # on torch's threads leave them spinning into the rollout (5 ms more per kart act).
        with one_torch_thread() if self.one_torch_thread else nullcontext():
            state = self.task.state_from(arr, info)
            if self.learner is not None and self._prev is not None:
                self.learner.add(self._prev[0], self._prev[1], state)
            dtype = self.controller.dtype
            command = self.controller.command(torch.as_tensor(state, dtype=dtype))
        action = command.cpu().numpy().astype(np.float64)
        self.task.record(action)
        self._prev = (state, action)
        return action
