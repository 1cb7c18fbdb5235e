"""MPPI's update laws: how the weighted noise becomes the next plan.

One law object is built from the config at construction (:func:`make_update_law`), so the
command loop calls it without looking at ``update_law`` again. Each law maps the plan U
``(T, m)``, the weighted noise ``sum_k w_k eps_k`` ``(T, m)`` and the recently applied actions
``(sgf_window, m)`` (oldest first) to the new plan ``(T, m)``, before the action bounds clamp it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import torch

from smppi_gym.control.config import MPPIConfig
from smppi_gym.control.sgf import SavitzkyGolay


class UpdateLaw(Protocol):
    """``(plan (T, m), weighted noise (T, m), applied actions (W, m)) -> new plan (T, m)``."""

    def __call__(
        self, plan: torch.Tensor, weighted: torch.Tensor, applied: torch.Tensor
    ) -> torch.Tensor: ...


class Plain:
    """The paper's MPPI: U + sum_k w_k eps_k."""

    def __call__(
        self, plan: torch.Tensor, weighted: torch.Tensor, applied: torch.Tensor
    ) -> torch.Tensor:
        return plan + weighted


@dataclass(frozen=True)
class SGFNoise:
    """MPPI + SGF(eps): U + SGF(sum_k w_k eps_k)."""

    sgf: SavitzkyGolay

    def __call__(
        self, plan: torch.Tensor, weighted: torch.Tensor, applied: torch.Tensor
    ) -> torch.Tensor:
        return plan + self.sgf(weighted)


@dataclass(frozen=True)
class SGFControl:
    """MPPI + SGF(U): SGF(U + sum_k w_k eps_k), with the applied actions as the filter's past."""

    sgf: SavitzkyGolay

    def __call__(
        self, plan: torch.Tensor, weighted: torch.Tensor, applied: torch.Tensor
    ) -> torch.Tensor:
        return self.sgf(plan + weighted, past=applied)


def make_update_law(
    cfg: MPPIConfig, horizon: int, device: torch.device, dtype: torch.dtype
) -> UpdateLaw:
    """The law named by ``cfg.update_law`` (the config has already checked the name)."""
    if cfg.update_law == "plain":
        return Plain()
    history = cfg.sgf_window if cfg.update_law == "sgf_control" else 0
    sgf = SavitzkyGolay(
        horizon,
        window=cfg.sgf_window,
        order=cfg.sgf_order,
        history=history,
        device=device,
        dtype=dtype,
    )
    return SGFControl(sgf) if cfg.update_law == "sgf_control" else SGFNoise(sgf)
