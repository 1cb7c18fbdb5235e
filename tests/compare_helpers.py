"""Agents for the comparison-runner tests (``kind = "python"`` presets point here)."""

from __future__ import annotations

import os
from typing import Any

import numpy as np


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
