"""Box bounds, and SMPPI's integration of derivatives into actions that stay inside them.

SMPPI samples derivatives V and turns them into actions; with finite action bounds it must do
so without wind-up: no sampled sequence and no nominal plan (A, U) may describe an action
outside the bounds, and U stays the true derivative of A. Each reading of "integrate" is one
:class:`Integration`, chosen once at construction (:func:`make_integration`):

- **cumulative**, bounded: ``a_t = clip(a_{t-1} + v_t dt)`` step by step from ``a_{-1}`` (the
  last applied action), for the samples and for the plan. The derivative a sample really
  realises is ``v^_t = (a_t - a_{t-1}) / dt``, which lies between 0 and ``v_t`` (``a_{t-1}`` is
  inside the box, so the clip only shortens the step). The noise of the weighted update is
  ``eps_bar = v^ - U`` (the analogue of MPPI's clamped noise ``g(V) - U``). Since the weights sum
  to 1, ``U + sum_k w_k eps_bar_k = sum_k w_k v^_k`` and its integral is the weighted mean of
  in-bounds action sequences: the update stays inside the bounds. The plan is then integrated
  with the same clipped scan (against rounding) and U re-derived, ``U_t = (A_t - A_{t-1}) / dt``.
- **offset**, bounded: ``a_t = clip(A_t + v_t dt)``, ``v^_t = (a_t - A_t) / dt``,
  ``eps_bar = v^ - U``; the plan ``A' = clip(A + U' dt)`` and ``U' = (A' - A) / dt``.
- Unbounded actions (every bound infinite): no clip can bite, and the arithmetic is the plain
  one (``cumsum``; ``A + V dt``; ``eps = V - U``), bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Literal, Protocol

import torch


class Box:
    """Per-dimension bounds ``low``, ``high`` ``(m,)``, clamped in place with Python floats.

    Scalar bounds are an order of magnitude faster than broadcast tensor bounds on CPU (49 us
    against 564 us for 400 000 values), so each dimension, or all at once when they share
    bounds, is clamped with floats (read once here, not per call). Infinite bounds are skipped.
    """

    def __init__(self, low: torch.Tensor, high: torch.Tensor) -> None:
        self.low, self.high = low, high
        pairs = [
            (None if lo == -math.inf else lo, None if hi == math.inf else hi)
            for lo, hi in zip(low.tolist(), high.tolist(), strict=True)
        ]
        self.bounded = any(lo is not None or hi is not None for lo, hi in pairs)
        shared = len(set(pairs)) == 1
        # (dimension or None for all, low, high), the unbounded ones left out.
        self._clamps = [
            (None if shared else i, lo, hi)
            for i, (lo, hi) in enumerate(pairs[:1] if shared else pairs)
            if lo is not None or hi is not None
        ]

    def clamp_(self, values: torch.Tensor, dim: int = -1) -> torch.Tensor:
        """Clamp ``values`` in place; ``dim`` is the dimension of size m (the last by default)."""
        for i, lo, hi in self._clamps:
            (values if i is None else values.select(dim, i)).clamp_(lo, hi)
        return values


class Integration(Protocol):
    """One reading of SMPPI's "integrate"; shapes: K samples, T steps, m actions."""

    def samples(
        self, derivs: torch.Tensor, plan_u: torch.Tensor, plan_a: torch.Tensor, start: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(actions, eps_bar)``, both ``(K, T, m)`` (views of reused buffers, valid until the
        next call), from the sampled derivatives ``derivs`` ``(K, T, m)``, the plan U and A
        ``(T, m)`` and the last applied action ``start`` ``(m,)``."""
        ...

    def plan(
        self, plan_u: torch.Tensor, plan_a: torch.Tensor, start: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The new plan ``(U, A)``, both ``(T, m)``, from the updated derivatives ``plan_u``,
        the previous actions ``plan_a`` and ``start`` ``(m,)``."""
        ...


class Offset:
    """``a_t = A_t + v_t dt``, clipped; see the module docstring."""

    def __init__(self, dt: float, box: Box, shape: tuple[int, int, int], like: torch.Tensor):
        self.dt, self.box = dt, box
        self._actions = like.new_empty(shape)
        self._eps = like.new_empty(shape)

    def samples(
        self, derivs: torch.Tensor, plan_u: torch.Tensor, plan_a: torch.Tensor, start: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        actions = self.box.clamp_(torch.add(plan_a, derivs, alpha=self.dt, out=self._actions))
        if not self.box.bounded:
            return actions, torch.sub(derivs, plan_u, out=self._eps)
        # (a - A) / dt - U as (a - (A + U dt)) / dt: one pass over the samples fewer.
        eps = torch.sub(actions, plan_a + plan_u * self.dt, out=self._eps).div_(self.dt)
        return actions, eps

    def plan(
        self, plan_u: torch.Tensor, plan_a: torch.Tensor, start: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        if not self.box.bounded:
            return plan_u, plan_a + plan_u * self.dt
        actions = self.box.clamp_(plan_a + plan_u * self.dt)
        return (actions - plan_a).div_(self.dt), actions


class Cumulative:
    """``a_t = a_{t-1} + v_t dt`` from the last applied action, clipped at every step; see the
    module docstring.

    The bounded scan runs over T on ``(T, m, K)`` buffers, so that every step reads and writes
    one contiguous ``(m, K)`` block (a loop over ``(K, T, m)`` slices is 8x slower); the samples
    are handed on as ``(K, T, m)`` views of them.
    """

    def __init__(self, dt: float, box: Box, shape: tuple[int, int, int], like: torch.Tensor):
        self.dt, self.box = dt, box
        k, t, m = shape
        self._eps = like.new_empty(shape)
        self._actions_tmk = like.new_empty((t, m, k))
        self._eps_tmk = like.new_empty((t, m, k))

    def samples(
        self, derivs: torch.Tensor, plan_u: torch.Tensor, plan_a: torch.Tensor, start: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        if not self.box.bounded:
            actions = torch.cumsum(derivs, dim=-2).mul_(self.dt).add_(start)
            return actions, torch.sub(derivs, plan_u, out=self._eps)
        rates, begin = derivs.permute(1, 2, 0), start[:, None]
        actions = self._scan(rates, begin, self._actions_tmk, lambda a: self.box.clamp_(a, dim=0))
        eps = self._realised(actions, begin, self._eps_tmk).sub_(plan_u[..., None])
        return actions.permute(2, 0, 1), eps.permute(2, 0, 1)

    def plan(
        self, plan_u: torch.Tensor, plan_a: torch.Tensor, start: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        if not self.box.bounded:
            return plan_u, torch.cumsum(plan_u, dim=-2).mul_(self.dt).add_(start)
        low, high = self.box.low, self.box.high

        def clamp(a: torch.Tensor) -> torch.Tensor:
            # One op on m values: 140 us for the T steps, against 360 us per dimension.
            return torch.clamp(a, low, high, out=a)

        actions = self._scan(plan_u, start, torch.empty_like(plan_u), clamp)
        return self._realised(actions, start, torch.empty_like(plan_u)), actions

    def _scan(
        self,
        rates: torch.Tensor,
        start: torch.Tensor,
        out: torch.Tensor,
        clamp: Callable[[torch.Tensor], torch.Tensor],
    ) -> torch.Tensor:
        """``out_t = clamp(out_{t-1} + rates_t dt)`` along dim 0 with ``out_{-1} = start``;
        ``rates`` and ``out`` are ``(T, m, ...)``, ``start`` broadcasts to ``out[0]``."""
        prev = start
        for rate, a_t in zip(rates.unbind(0), out.unbind(0), strict=True):
            prev = clamp(torch.add(prev, rate, alpha=self.dt, out=a_t))
        return out

    def _realised(
        self, actions: torch.Tensor, start: torch.Tensor, out: torch.Tensor
    ) -> torch.Tensor:
        """``(a_t - a_{t-1}) / dt`` along dim 0 with ``a_{-1} = start``, into ``out``."""
        torch.sub(actions[1:], actions[:-1], out=out[1:])
        torch.sub(actions[0], start, out=out[0])
        return out.div_(self.dt)


def make_integration(
    reading: Literal["offset", "cumulative"],
    dt: float,
    box: Box,
    shape: tuple[int, int, int],
    like: torch.Tensor,
) -> Integration:
    """The integration for ``reading`` with buffers of ``shape`` ``(K, T, m)`` on ``like``'s
    device and dtype."""
    cls = Offset if reading == "offset" else Cumulative
    return cls(dt, box, shape, like)
