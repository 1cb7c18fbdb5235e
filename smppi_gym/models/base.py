"""The dynamics-model interface the controllers roll out through."""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, runtime_checkable

import torch


@runtime_checkable
class DynamicsModel(Protocol):
    """``step(states (K, n), actions (K, m)) -> next states (K, n)``, batched over K samples.

    A model with history keeps the history inside its planning state, so the controller never
    needs to know about it.
    """

    def step(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor: ...


class AnalyticModel:
    """Wraps a batched torch twin ``f(states, actions)`` of an env's equations."""

    def __init__(self, fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor]) -> None:
        self.fn = fn

    def step(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return self.fn(states, actions)
