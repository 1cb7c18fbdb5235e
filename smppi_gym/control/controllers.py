"""MPPI with the paper's update laws, and SMPPI; batched over K samples in pure torch.

Callables (all batched over the K samples, any device and dtype the controller uses):

- ``dynamics(states (K, n), actions (K, m)) -> next_states (K, n)``
- ``running_cost(states (K, n), actions (K, m), t: int) -> (K,)``: scores the **post-step**
  state ``x_{t+1} = F(x_t, a_t)`` together with the action ``a_t`` that produced it, with
  ``t`` the horizon index 0..T-1 (as in the paper's Algorithm 1, where ``c(x)`` follows the step).
  The current state cannot be changed by any action, so leaving it out changes no weight.
- ``terminal_cost(states (K, n)) -> (K,)``: optional, on ``x_T``.

The first command runs each callable once and raises a ``ValueError`` naming the one that
returns another shape. The actions a callable sees may be non-contiguous views.

One call of ``command(state)`` runs under ``torch.inference_mode``; it samples, rolls out,
reweights, updates the plan, returns the first
action and shifts the plan (warm start). It never returns a non-finite action: samples whose
cost is NaN or infinite get zero weight, and if all of them are, the previous plan is kept and
``diagnostics.all_nonfinite`` is set.

``rollout=`` replaces the horizon loop by a fused ``rollout(state (n,), actions (K, T, m)) ->
state cost (K,)`` that computes the same sum (e.g.
:meth:`smppi_gym.models.learned_vehicle.LearnedVehicleModel.rollout`); ``dynamics`` and the costs
are then used only for the first command's shape check. ``compile_rollout=True`` runs
the loop (dynamics, running and terminal cost, all T steps) through ``torch.compile`` as one
graph; see :func:`smppi_gym.control.compile.compiled_rollout`.

Memory: a controller refuses (``ValueError`` naming K, T and the estimate) to be built when one
command would need more than the limit of :mod:`smppi_gym.control.memory` (4 GiB unless the
``SMPPI_GYM_MAX_ACT_MEMORY_GB`` environment variable says otherwise). An absurd K or T then
fails at once, before any buffer is allocated, instead of growing for gigabytes in the first
command.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from smppi_gym.control.bounds import Box, make_integration
from smppi_gym.control.compile import (
    Dynamics,
    Rollout,
    RunningCost,
    TerminalCost,
    compiled_rollout,
)
from smppi_gym.control.config import (
    MPPIConfig,
    SMPPIConfig,
    _as_matrix,
    _as_vector,
)
from smppi_gym.control.memory import RolloutMemory, check_act_memory
from smppi_gym.control.noise import GaussianNoise
from smppi_gym.control.update_laws import make_update_law


@dataclass(frozen=True)
class Diagnostics:
    """What one ``command`` call saw and did (tensors on the controller's device).

    Attributes:
        nominal: ``(T, m)`` the updated plan before the shift: actions for MPPI, derivatives
            (U) for SMPPI.
        nominal_actions: ``(T, m)`` SMPPI's updated action sequence A, else ``None``.
        weighted_noise: ``(T, m)`` ``sum_k w_k eps_k`` (before any filter).
        sample_costs: ``(K,)`` total cost per sample (state + control + smoothing terms).
        weights: ``(K,)`` importance weights (zero for non-finite costs).
        effective_sample_size: ``1 / sum_k w_k^2``, between 1 and K.
        action: ``(m,)`` the returned action.
        all_nonfinite: every sample cost was non-finite; the previous plan was kept.
    """

    nominal: torch.Tensor
    nominal_actions: torch.Tensor | None
    weighted_noise: torch.Tensor
    sample_costs: torch.Tensor
    weights: torch.Tensor
    effective_sample_size: float
    action: torch.Tensor
    all_nonfinite: bool


def _check_shape(
    name: str, value: object, expected: tuple[int, ...], symbols: str = "(K,)"
) -> None:
    shape = getattr(value, "shape", None)
    if shape is None or tuple(shape) != expected:
        got = f"shape {tuple(shape)}" if shape is not None else type(value).__name__
        raise ValueError(f"{name} must return shape {symbols} = {expected}, got {got}")


class _QuadraticForm:
    """``sum_s d_s' W d_s`` per sample of differences ``d`` ``(K, S, m)`` (a fresh tensor: it is
    overwritten) for a weight W ``(m, m)`` with diagonal ``diagonal`` ``(m,)``.

    A diagonal W (every preset's) is one scaled square summed over S and m: 8x faster than the
    einsum over the full matrix on (K, 40, 2) differences, and layout-agnostic.
    """

    def __init__(self, weight: torch.Tensor, diagonal: torch.Tensor, is_diagonal: bool) -> None:
        self.weight, self.diagonal, self.is_diagonal = weight, diagonal, is_diagonal

    def __call__(self, diff: torch.Tensor) -> torch.Tensor:
        if self.is_diagonal:
            return diff.square_().mul_(self.diagonal).sum(dim=(1, 2))
        return (diff @ self.weight).mul_(diff).sum(dim=(1, 2))


@dataclass(frozen=True)
class _Update:
    """What one command computed (fresh copies, not the controller's own tensors); see
    :class:`Diagnostics` for the fields."""

    nominal: torch.Tensor
    nominal_actions: torch.Tensor | None
    weighted_noise: torch.Tensor
    sample_costs: torch.Tensor
    weights: torch.Tensor
    all_nonfinite: bool


class _Sampler:
    """State and machinery shared by MPPI and SMPPI: noise, rollouts, weights."""

    def __init__(
        self,
        cfg: MPPIConfig | SMPPIConfig,
        dynamics: Dynamics,
        running_cost: RunningCost,
        terminal_cost: TerminalCost | None,
        action_dim: int | None,
        device: torch.device | str,
        dtype: torch.dtype,
        compile_rollout: bool = False,
        rollout: Rollout | None = None,
        rollout_memory: RolloutMemory | None = None,
    ) -> None:
        if rollout is not None and compile_rollout:
            raise ValueError("pass either rollout= or compile_rollout=True, not both")
        sigma_arr = np.asarray(cfg.noise_sigma, dtype=np.float64)
        m = (
            action_dim
            if action_dim is not None
            else (1 if sigma_arr.ndim == 0 else sigma_arr.shape[0])
        )
        # Estimated peak bytes of one command (checked before any buffer is allocated).
        self.act_memory = check_act_memory(cfg, m, dtype, rollout_memory or RolloutMemory())
        self.temperature = float(cfg.temperature)
        self.m = m
        self.K, self.T = cfg.num_samples, cfg.horizon
        self.device, self.dtype = torch.device(device), dtype
        self.dynamics, self.running_cost, self.terminal_cost = dynamics, running_cost, terminal_cost
        sigma = _as_matrix("noise_sigma", cfg.noise_sigma, m)
        self._tensor = lambda a: torch.as_tensor(np.asarray(a), device=self.device, dtype=dtype)
        self.sigma_inv = self._tensor(np.linalg.inv(sigma))
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(cfg.seed)
        self.noise = GaussianNoise((self.K, self.T, m), sigma, self.generator, self.device, dtype)
        self.action_low = self._tensor(_as_vector("action_low", cfg.action_low, m))
        self.action_high = self._tensor(_as_vector("action_high", cfg.action_high, m))
        self.action_box = Box(self.action_low, self.action_high)
        gamma = cfg.temperature if cfg.control_cost_weight is None else cfg.control_cost_weight
        self.gamma = float(gamma)
        # The zero-mean samples are the last ones, so the shapes stay static.
        self.num_zero_mean = round(cfg.zero_mean_fraction * self.K)
        self.diagnostics: Diagnostics | None = None
        self.last_action: torch.Tensor | None = None
        self._callables_checked = False
        # State cost (K,) of action sequences (K, T, m) from a state (n,).
        self._rollout: Rollout
        self._given_rollout = rollout is not None
        if rollout is not None:
            self._rollout = rollout
        elif compile_rollout:
            self._rollout = compiled_rollout(
                dynamics, running_cost, terminal_cost, self.K, self.T, m, self.device, dtype
            )
        else:
            self._rollout = self._rollout_eager

    def _validate_state(self, state: torch.Tensor | np.ndarray) -> torch.Tensor:
        x = torch.as_tensor(state, device=self.device, dtype=self.dtype)
        if x.dim() != 1:
            raise ValueError(f"state must be a 1-D tensor (n,), got shape {tuple(x.shape)}")
        if not torch.isfinite(x).all():
            raise ValueError(f"state must be finite, got {x.tolist()}")
        return x

    def _check_callables(self, x0: torch.Tensor, action: torch.Tensor) -> None:
        """On the first command, run each callable once on ``x0`` ``(n,)`` and ``action``
        ``(m,)``, repeated K times, and name the one whose result has the wrong shape.

        A scalar cost would broadcast silently (every sample scores alike, so the controller
        never steers) and a ``(K, 1)`` one would fail deep inside an einsum. A ``rollout=`` given
        to the constructor is run once on the repeated action too. Later commands skip this: the
        shapes are static.
        """
        if self._callables_checked:
            return
        k, n = self.K, x0.shape[0]
        x1 = self.dynamics(x0.expand(k, n), action.expand(k, self.m))
        _check_shape("dynamics", x1, (k, n), "(K, n)")
        _check_shape("running_cost", self.running_cost(x1, action.expand(k, self.m), 0), (k,))
        if self.terminal_cost is not None:
            _check_shape("terminal_cost", self.terminal_cost(x1), (k,))
        if self._given_rollout:
            plan = action.expand(k, self.T, self.m)
            _check_shape("rollout", self._rollout(x0, plan), (k,))
        self._callables_checked = True

    def _sample(
        self, mean: torch.Tensor, centre: torch.Tensor, box: Box, num_zero_mean: int | None = None
    ) -> torch.Tensor:
        """Samples ``(K, T, m)`` around ``mean`` ``(T, m)`` (the last ``num_zero_mean``, by
        default the config's share, around ``centre`` ``(m,)``), clamped to ``box``, in the
        noise buffer (valid until the next call)."""
        samples = self.noise.take()
        zero_mean = self.num_zero_mean if num_zero_mean is None else num_zero_mean
        split = self.K - zero_mean
        samples[:split].add_(mean)
        if zero_mean:
            samples[split:].add_(centre)
        return box.clamp_(samples)

    def _noisy_rollout(self, state: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """The rollout's state cost ``(K,)``, with the draw of the next command's noise paused
        for it: the rollout wants every core (see :class:`~smppi_gym.control.noise.GaussianNoise`).
        """
        self.noise.pause()
        try:
            return self._rollout(state, actions)
        finally:
            self.noise.resume()

    def _rollout_eager(self, state: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        x = state.expand(actions.shape[0], -1)
        cost: torch.Tensor | None = None
        for t, a_t in enumerate(actions.unbind(1)):
            x = self.dynamics(x, a_t)
            c = self.running_cost(x, a_t, t)
            cost = c if cost is None else cost + c
        assert cost is not None  # T >= 1
        if self.terminal_cost is not None:
            cost = cost + self.terminal_cost(x)
        return cost

    def _control_cost(self, mean: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """``gamma * sum_t mean_t' Sigma^-1 eps_t`` per sample.

        ``mean`` is ``(T, m)``, ``noise`` ``(K, T, m)``.
        """
        if self.gamma == 0.0:
            return torch.zeros(self.K, device=self.device, dtype=self.dtype)
        return self.gamma * torch.einsum("tm,ktm->k", mean @ self.sigma_inv, noise)

    def _smoothness_cost(
        self, actions: torch.Tensor, weight: _QuadraticForm | None, include_last: bool
    ) -> torch.Tensor:
        """``sum_t (a_t - a_{t-1})' W (a_t - a_{t-1})`` per sample for ``actions`` ``(K, T, m)``
        (from ``a_{-1}``, the last applied action, when ``include_last`` and there is one)."""
        if weight is None:
            return torch.zeros(self.K, device=self.device, dtype=self.dtype)
        cost = weight(actions[:, 1:] - actions[:, :-1])
        if include_last and self.last_action is not None:
            # The first difference on its own: no (K, T + 1, m) concatenation.
            cost += weight(actions[:, :1] - self.last_action)
        return cost

    def _weights(self, costs: torch.Tensor) -> tuple[torch.Tensor, bool]:
        finite = torch.isfinite(costs)
        if not bool(finite.any()):
            return torch.zeros_like(costs), True
        costs = torch.where(finite, costs, torch.full_like(costs, torch.inf))
        beta = costs.min()
        weights = torch.softmax(-(costs - beta) / self.temperature, dim=0)
        return weights, False

    def _weight_matrix(self, value: object, name: str) -> _QuadraticForm | None:
        matrix = _as_matrix(name, value, self.m)  # type: ignore[arg-type]
        if not np.any(matrix):
            return None
        if np.linalg.eigvalsh((matrix + matrix.T) / 2).min() < 0:
            raise ValueError(f"{name} must be positive semi-definite, got {matrix.tolist()}")
        diagonal = np.diag(matrix).copy()
        is_diagonal = np.count_nonzero(matrix - np.diag(diagonal)) == 0
        return _QuadraticForm(self._tensor(matrix), self._tensor(diagonal), is_diagonal)

    def _finish(self, update: _Update, action: torch.Tensor, applied: bool) -> torch.Tensor:
        """Record the diagnostics of ``update`` and return ``action`` ``(m,)``; the controller
        keeps its own copy, so the caller may modify what it gets. ``applied``: the action is
        taken (the plan was shifted), so it becomes the last applied action."""
        kept = action.clone()
        ess = 0.0 if update.all_nonfinite else float(1.0 / (update.weights**2).sum())
        self.diagnostics = Diagnostics(
            nominal=update.nominal,
            nominal_actions=update.nominal_actions,
            weighted_noise=update.weighted_noise,
            sample_costs=update.sample_costs,
            weights=update.weights,
            effective_sample_size=ess,
            action=kept,
            all_nonfinite=update.all_nonfinite,
        )
        if applied:
            self.last_action = kept
        return action

    def set_last_action(self, action: torch.Tensor | np.ndarray) -> None:
        """Record the action really applied (when the env clipped or overrode the command)."""
        a = torch.as_tensor(action, device=self.device, dtype=self.dtype).reshape(self.m)
        if not torch.isfinite(a).all():
            raise ValueError(f"applied action must be finite, got {a.tolist()}")
        self.last_action = a.clone()


class MPPI(_Sampler):
    """MPPI with update law ``plain``, ``sgf_noise`` or ``sgf_control`` and an optional ad-hoc
    action-difference cost; see :class:`~smppi_gym.control.config.MPPIConfig`.

    The plan U ``(T, m)`` is in action space. Each command: V = clamp(U + eps) (the last
    ``zero_mean_fraction`` of the samples: clamp(mu + eps)), eps_bar = V - U,
    C = S(V) + gamma sum_t (u_t - mu)' Sigma^-1 eps_bar_t [+ omega action-difference cost],
    w = softmax(-(C - min C) / lambda), then the update law, apply u_0, shift.
    """

    def __init__(
        self,
        dynamics: Dynamics,
        running_cost: RunningCost,
        config: MPPIConfig = MPPIConfig(),
        *,
        terminal_cost: TerminalCost | None = None,
        action_dim: int | None = None,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float32,
        compile_rollout: bool = False,
        rollout: Rollout | None = None,
        rollout_memory: RolloutMemory | None = None,
    ) -> None:
        super().__init__(
            config,
            dynamics,
            running_cost,
            terminal_cost,
            action_dim,
            device,
            dtype,
            compile_rollout,
            rollout,
            rollout_memory,
        )
        cfg = config
        self.config = cfg
        self.prior_mean = self._tensor(_as_vector("prior_mean", cfg.prior_mean, self.m))
        init = cfg.prior_mean if cfg.initial_action is None else cfg.initial_action
        self.initial_action = torch.clamp(
            self._tensor(_as_vector("initial_action", init, self.m)),
            self.action_low,
            self.action_high,
        )
        self.action_diff_weight = self._weight_matrix(cfg.action_diff_weight, "action_diff_weight")
        self.update_law = make_update_law(cfg, self.T, self.device, dtype)
        # The clamped noise g(V) - U, per call, in a reused buffer.
        self._eps = torch.empty((self.K, self.T, self.m), device=self.device, dtype=dtype)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Clear the plan and the applied-action history; reseed the generator if given."""
        if seed is not None:
            self.generator.manual_seed(seed)
        self.U = self.initial_action.expand(self.T, self.m).clone()
        self.applied_history = self.initial_action.expand(self.config.sgf_window, self.m).clone()
        self.last_action = None
        self.diagnostics = None

    @torch.inference_mode()
    def command(self, state: torch.Tensor | np.ndarray, *, shift: bool = True) -> torch.Tensor:
        """Plan from ``state`` ``(n,)`` and return the first action ``(m,)``.

        ``shift=False`` keeps the plan in place, for extra optimisation iterations at one state.
        """
        x0 = self._validate_state(state)
        self._check_callables(x0, self.U[0])
        try:
            samples = self._sample(self.U, self.prior_mean, self.action_box)
            eps = torch.sub(samples, self.U, out=self._eps)
            costs = (
                self._noisy_rollout(x0, samples)
                + self._control_cost(self.U - self.prior_mean, eps)
                + self._smoothness_cost(
                    samples, self.action_diff_weight, self.config.include_last_action
                )
            )
            weights, all_nonfinite = self._weights(costs)
            weighted = torch.einsum("k,ktm->tm", weights, eps)
            if not all_nonfinite:
                new_u = self.update_law(self.U, weighted, self.applied_history)
                self.U = torch.clamp(new_u, self.action_low, self.action_high)
        finally:
            self.noise.finish()
        action = self.U[0].clone()
        nominal = self.U.clone()
        if shift:
            self.applied_history = torch.cat((self.applied_history[1:], action[None]), dim=0)
            self.U = torch.cat((self.U[1:], self.initial_action[None]), dim=0)
        update = _Update(nominal, None, weighted, costs, weights, all_nonfinite)
        return self._finish(update, action, shift)


class SMPPI(_Sampler):
    """SMPPI: sampling on the action derivative U, integrated into actions A
    (see :class:`~smppi_gym.control.config.SMPPIConfig` for both readings of the integration).

    Each command: V = clamp(U + eps) to the derivative bounds (the zero-mean share: clamp(eps));
    sampled actions a^k = clip(A + V dt) (``offset``) or, step by step from the last applied
    action a_{-1}, a_t^k = clip(a_{t-1}^k + v_t^k dt) (``cumulative``); the realised derivatives
    v^ (``(a^k - A) / dt``, or ``(a_t^k - a_{t-1}^k) / dt``) give eps_bar = v^ - U;
    C = S(a^k) + Omega(a^k) + gamma sum_t u_t' Sigma^-1 eps_bar_t; U' = clamp(U + sum_k w_k
    eps_bar_k), integrated into A the same way (clipped), and U re-derived from the clipped A
    (``(A' - A) / dt``, or ``(A_t - A_{t-1}) / dt`` with A_{-1} = a_{-1}); apply a_0; shift both
    (U gets a zero last step, A repeats its last action, so U stays A's derivative).

    Bounded integration: no sample and no plan ever holds an action outside the action bounds,
    and U is always the true derivative of A, so the plan cannot wind up past a bound (a plan on
    the bound has U = 0 there and leaves it as soon as the samples that step off weigh more).
    Since the weights sum to 1, U + sum w eps_bar is the weighted mean of the samples' realised
    derivatives: the update itself stays inside the bounds. With every action bound infinite
    the arithmetic is the plain one (cumulative sum; eps_bar = V - U), bit for bit. The readings
    live in :mod:`smppi_gym.control.bounds`.
    """

    def __init__(
        self,
        dynamics: Dynamics,
        running_cost: RunningCost,
        config: SMPPIConfig = SMPPIConfig(),
        *,
        terminal_cost: TerminalCost | None = None,
        action_dim: int | None = None,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float32,
        compile_rollout: bool = False,
        rollout: Rollout | None = None,
        rollout_memory: RolloutMemory | None = None,
    ) -> None:
        super().__init__(
            config,
            dynamics,
            running_cost,
            terminal_cost,
            action_dim,
            device,
            dtype,
            compile_rollout,
            rollout,
            rollout_memory,
        )
        cfg = config
        self.config = cfg
        self.dt = float(cfg.dt)
        self.derivative_low = self._tensor(_as_vector("derivative_low", cfg.derivative_low, self.m))
        self.derivative_high = self._tensor(
            _as_vector("derivative_high", cfg.derivative_high, self.m)
        )
        self.derivative_box = Box(self.derivative_low, self.derivative_high)
        self.integration = make_integration(
            cfg.integration, self.dt, self.action_box, (self.K, self.T, self.m), self.action_low
        )
        self.zero_derivative = torch.zeros(self.m, device=self.device, dtype=dtype)
        init = 0.0 if cfg.initial_action is None else cfg.initial_action
        self.initial_action = torch.clamp(
            self._tensor(_as_vector("initial_action", init, self.m)),
            self.action_low,
            self.action_high,
        )
        self.omega = self._weight_matrix(cfg.omega, "omega")
        self.num_zero_mean_explore = round(cfg.explore_zero_mean_fraction * self.K)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Zero the derivative plan, set A to the initial action; reseed if given."""
        if seed is not None:
            self.generator.manual_seed(seed)
        self.U = torch.zeros(self.T, self.m, device=self.device, dtype=self.dtype)
        self.A = self.initial_action.expand(self.T, self.m).clone()
        self.last_action = None
        self.diagnostics = None
        self.commands_applied = 0

    @torch.inference_mode()
    def command(self, state: torch.Tensor | np.ndarray, *, shift: bool = True) -> torch.Tensor:
        """Plan from ``state`` ``(n,)`` and return the first action ``(m,)``; shifts U and A
        unless ``shift=False`` (extra optimisation iterations at one state)."""
        x0 = self._validate_state(state)
        self._check_callables(x0, self.A[0])
        start = self.initial_action if self.last_action is None else self.last_action
        exploring = self.commands_applied < self.config.explore_steps
        zero_mean = self.num_zero_mean_explore if exploring else None
        try:
            derivs = self._sample(self.U, self.zero_derivative, self.derivative_box, zero_mean)
            actions, eps = self.integration.samples(derivs, self.U, self.A, start)
            costs = (
                self._noisy_rollout(x0, actions)
                + self._control_cost(self.U, eps)
                + self._smoothness_cost(actions, self.omega, self.config.include_last_action)
            )
            weights, all_nonfinite = self._weights(costs)
            weighted = torch.einsum("k,ktm->tm", weights, eps)
            if not all_nonfinite:
                new_u = torch.clamp(self.U + weighted, self.derivative_low, self.derivative_high)
                self.U, self.A = self.integration.plan(new_u, self.A, start)
        finally:
            self.noise.finish()
        action = self.A[0].clone()
        nominal_u, nominal_a = self.U.clone(), self.A.clone()
        if shift:
            self.commands_applied += 1
            self.U = torch.cat((self.U[1:], torch.zeros_like(self.U[:1])), dim=0)
            # The new last plan step holds the last action: a zero derivative from there.
            self.A = torch.cat((self.A[1:], self.A[-1:]), dim=0)
        update = _Update(nominal_u, nominal_a, weighted, costs, weights, all_nonfinite)
        return self._finish(update, action, shift)


Controller = MPPI | SMPPI
