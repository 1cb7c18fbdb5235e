"""Frozen configs for the sampling controllers; every field has a working default.

Units. Actions are in the env's physical units (N m for the pendulum; rad and m/s for the kart).
For SMPPI the sampled variable is the action's time derivative, in action units per second, and a
derivative becomes an action change through ``dt`` (s). ``omega`` weighs squared action changes,
so it is in cost units per (action unit)^2 and does not depend on ``dt``.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

import numpy as np

UpdateLaw = Literal["plain", "sgf_noise", "sgf_control"]
Integration = Literal["offset", "cumulative"]

C = TypeVar("C")


def _float_array(name: str, value: Any) -> np.ndarray:
    """``value`` as a float64 array, or a ValueError naming ``name`` (numpy's own message for a
    ragged list, ``[[], [0]]``, names no field)."""
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(
            f"{name} must be a number or a list of numbers (nested to one shape), got {value!r}"
        ) from err


def _as_matrix(
    name: str, value: float | Sequence[float] | Sequence[Sequence[float]], m: int
) -> np.ndarray:
    """A scalar, a diagonal or a full ``(m, m)`` matrix, as an ``(m, m)`` array."""
    arr = _float_array(name, value)
    if arr.size == 0 or m == 0:
        raise ValueError(f"{name} must be a scalar, a diagonal or a matrix, got {arr.tolist()}")
    if arr.ndim == 0:
        arr = np.eye(m) * float(arr)
    elif arr.ndim == 1:
        if arr.shape != (m,):
            raise ValueError(
                f"{name} must have {m} diagonal entries (one per action), got {arr.shape}"
            )
        arr = np.diag(arr)
    elif arr.shape != (m, m):
        raise ValueError(
            f"{name} must be a scalar, a length-{m} diagonal or ({m}, {m}), got {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def _as_vector(name: str, value: float | Sequence[float], m: int) -> np.ndarray:
    arr = _float_array(name, value)
    if arr.ndim > 1 or (arr.ndim == 1 and arr.shape not in ((1,), (m,))):
        raise ValueError(
            f"{name} must be a scalar or have {m} entries (one per action), got shape {arr.shape}"
        )
    arr = np.broadcast_to(arr, (m,)).copy()
    if np.any(np.isnan(arr)):
        raise ValueError(f"{name} must not contain NaN, got {arr.tolist()}")
    return arr


@dataclass(frozen=True)
class MPPIConfig:
    """MPPI (Williams et al.) with the paper's update laws and its ad-hoc action-difference cost.

    Attributes:
        num_samples: K, sampled control sequences per command.
        horizon: T, planning steps.
        temperature: lambda of the softmax ``w = softmax(-(C - min C) / lambda)``.
        noise_sigma: Sigma of the action noise: scalar, diagonal or full matrix (positive
            definite), in action units squared.
        action_low, action_high: box bounds; samples are clamped and the clamped noise is used.
        control_cost_weight: gamma in ``gamma * sum_t (u_t - mu)' Sigma^-1 eps_t``. ``None`` ties
            it to ``temperature`` (the paper's form); the authors' pendulum code uses 0.1 with
            lambda = 10, and ``0`` turns the term off.
        prior_mean: mu above, the action the importance-sampling prior is centred on. Zero is the
            paper's; a nominal action (e.g. a cruising speed) stops the control cost from pulling
            the plan toward zero, which collapsed the weights onto one sample on the kart.
        initial_action: the value new plan steps start from (after a shift and on reset);
            defaults to ``prior_mean``.
        zero_mean_fraction: share of samples drawn around the prior mean instead of around the
            plan (the authors use 1 %), which keeps an escape route when the plan is poor.
        update_law: ``plain`` (U += sum w eps), ``sgf_noise`` (U += SGF(sum w eps)) or
            ``sgf_control`` (U = SGF(U + sum w eps), the applied actions as the filter history).
        sgf_window, sgf_order: Savitzky-Golay window and polynomial order (authors: 5 and 3).
        action_diff_weight: omega of the ad-hoc cost ``sum_t (v_t - v_{t-1})' omega (...)`` on
            sampled actions (the paper's method ii); ``0`` turns it off.
        include_last_action: start that sum at t = 0 with the last applied action as v_{-1}.
        seed: seed of the controller's own ``torch.Generator``.
    """

    num_samples: int = 1000
    horizon: int = 15
    temperature: float = 10.0
    noise_sigma: float | tuple[float, ...] | tuple[tuple[float, ...], ...] = 1.0
    action_low: float | tuple[float, ...] = -np.inf
    action_high: float | tuple[float, ...] = np.inf
    control_cost_weight: float | None = None
    prior_mean: float | tuple[float, ...] = 0.0
    initial_action: float | tuple[float, ...] | None = None
    zero_mean_fraction: float = 0.0
    update_law: UpdateLaw = "plain"
    sgf_window: int = 5
    sgf_order: int = 3
    action_diff_weight: float | tuple[float, ...] | tuple[tuple[float, ...], ...] = 0.0
    include_last_action: bool = False
    seed: int = 0

    def __post_init__(self) -> None:
        _check_common(self)
        if self.update_law not in ("plain", "sgf_noise", "sgf_control"):
            raise ValueError(
                "update_law must be one of ['plain', 'sgf_noise', 'sgf_control'], "
                f"got {self.update_law!r}"
            )


@dataclass(frozen=True)
class SMPPIConfig:
    """SMPPI (the paper's Algorithm 1): MPPI on the action's derivative, integrated to actions.

    Attributes:
        num_samples, horizon, temperature, seed: as in :class:`MPPIConfig`.
        noise_sigma: Sigma of the derivative noise, in (action units / s)^2.
        derivative_low, derivative_high: bounds on the sampled derivative (action units / s).
        action_low, action_high: bounds on the integrated actions (``g_a``), applied at every
            step of the integration, to the samples and to the plan alike; the derivative plan
            U is then re-derived from the clipped actions, so it never winds up past a bound.
        dt: s per plan step; a derivative v changes the action by ``v * dt``. The authors' code
            has no dt (dt = 1 in per-step units): to reuse per-step values at a step of ``dt``,
            divide the bounds and the noise standard deviation by ``dt`` (Sigma by ``dt**2``).
        control_cost_weight: gamma in ``gamma * sum_t u_t' Sigma^-1 eps_t`` (prior mean 0, since a
            zero derivative is the natural prior); ``None`` ties it to ``temperature``.
        omega: weight of ``Omega(A) = sum_t (a_t - a_{t-1})' omega (a_t - a_{t-1})`` on each
            sample's actions (cost per action unit^2): scalar, diagonal or matrix; ``0`` is
            SMPPI without Omega.
        include_last_action: start Omega at t = 0 with the last applied action as a_{-1}.
        integration: how a sampled derivative becomes an action (``clip`` to the action
            bounds; both readings use the derivative each sample really realised after the
            clip, ``eps_bar = v^ - U``, in the weighted update).
            ``offset``: a_t^k = clip(a_t + v_t^k dt), a per-timestep offset from the nominal
            actions, as in the authors' code and pytorch_mppi; the update is
            A' = clip(A + U' dt), then U' = (A' - A) / dt.
            ``cumulative``: a_t^k = clip(a_{t-1}^k + v_t^k dt) step by step from the last
            applied action a_{-1}, so the nominal A is the clipped running sum of U from that
            action, U_t = (A_t - A_{t-1}) / dt, and every applied change obeys
            ``|a_t - a_{t-1}| <= derivative bound * dt`` (the clip only shortens a step, if
            the derivative bounds contain 0).
        zero_mean_fraction: share of samples with derivative noise around zero.
        explore_steps, explore_zero_mean_fraction: beyond the paper (the ``smppi_explore``
            preset): for the first ``explore_steps`` applied commands after a reset the
            zero-mean share is ``explore_zero_mean_fraction`` instead, so that an online
            model sees varied torques while its data are few; ``0`` steps is the paper's SMPPI.
        initial_action: the action the nominal A starts from on reset (defaults to 0, clipped to
            the bounds).
    """

    num_samples: int = 1000
    horizon: int = 15
    temperature: float = 10.0
    noise_sigma: float | tuple[float, ...] | tuple[tuple[float, ...], ...] = 1.0
    derivative_low: float | tuple[float, ...] = -np.inf
    derivative_high: float | tuple[float, ...] = np.inf
    action_low: float | tuple[float, ...] = -np.inf
    action_high: float | tuple[float, ...] = np.inf
    dt: float = 1.0
    control_cost_weight: float | None = None
    omega: float | tuple[float, ...] | tuple[tuple[float, ...], ...] = 1.0
    include_last_action: bool = False
    integration: Integration = "offset"
    zero_mean_fraction: float = 0.0
    explore_steps: int = 0
    explore_zero_mean_fraction: float = 0.0
    initial_action: float | tuple[float, ...] | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        _check_common(self)
        if not (isinstance(self.explore_steps, int) and self.explore_steps >= 0):
            raise ValueError(
                f"explore_steps must be a non-negative integer, got {self.explore_steps!r}"
            )
        if not 0.0 <= self.explore_zero_mean_fraction < 1.0:
            raise ValueError(
                "explore_zero_mean_fraction must be in [0, 1), "
                f"got {self.explore_zero_mean_fraction!r}"
            )
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {self.dt}")
        if self.integration not in ("offset", "cumulative"):
            raise ValueError(
                f"integration must be one of ['offset', 'cumulative'], got {self.integration!r}"
            )
        low = _float_array("derivative_low", self.derivative_low)
        high = _float_array("derivative_high", self.derivative_high)
        if np.any(np.broadcast_to(low, np.broadcast_shapes(low.shape, high.shape)) > high):
            raise ValueError(
                "derivative_low must not exceed derivative_high, "
                f"got {low.tolist()} > {high.tolist()}"
            )


def _check_common(cfg: MPPIConfig | SMPPIConfig) -> None:
    if not (isinstance(cfg.num_samples, int) and cfg.num_samples > 0):
        raise ValueError(f"num_samples (K) must be a positive integer, got {cfg.num_samples!r}")
    if not (isinstance(cfg.horizon, int) and cfg.horizon > 0):
        raise ValueError(f"horizon (T) must be a positive integer, got {cfg.horizon!r}")
    if not (np.isfinite(cfg.temperature) and cfg.temperature > 0):
        raise ValueError(f"temperature (lambda) must be positive, got {cfg.temperature!r}")
    gamma = cfg.control_cost_weight
    if gamma is not None and not (np.isfinite(gamma) and gamma >= 0):
        raise ValueError(f"control_cost_weight (gamma) must be >= 0 or None, got {gamma!r}")
    if not 0.0 <= cfg.zero_mean_fraction < 1.0:
        raise ValueError(f"zero_mean_fraction must be in [0, 1), got {cfg.zero_mean_fraction!r}")
    sigma = _float_array("noise_sigma", cfg.noise_sigma)
    m = 1 if sigma.ndim == 0 else sigma.shape[0]
    sigma = _as_matrix("noise_sigma", cfg.noise_sigma, m)
    if not np.allclose(sigma, sigma.T) or np.linalg.eigvalsh(sigma).min() <= 0:
        raise ValueError(f"noise_sigma must be symmetric positive definite, got {sigma.tolist()}")
    low = _float_array("action_low", cfg.action_low)
    high = _float_array("action_high", cfg.action_high)
    if np.any(np.broadcast_to(low, np.broadcast_shapes(low.shape, high.shape)) > high):
        raise ValueError(
            f"action_low must not exceed action_high, got {low.tolist()} > {high.tolist()}"
        )


def config_from_dict(cls: type[C], values: Mapping[str, Any], *, source: str = "config") -> C:
    """Build a config dataclass from a mapping, rejecting unknown keys by name and bad values
    with ``source.<field>`` in the message (:func:`check_field_types`, then the config's own
    checks).

    Lists (as TOML gives them) become tuples so the frozen dataclass stays hashable.
    """
    names = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
    unknown = sorted(set(values) - set(names))
    if unknown:
        raise ValueError(
            f"{source}: unknown key(s) {unknown} for {cls.__name__}; valid keys: {names}"
        )
    check_field_types(cls, values, source=source)
    try:
        return cls(**{k: _tupleize(v) for k, v in values.items()})
    except ValueError as err:  # the checks' messages start with the field's name
        raise ValueError(f"{source}.{err}") from err


def _tupleize(value: Any) -> Any:
    if isinstance(value, list):
        return tuple(_tupleize(v) for v in value)
    return value


def check_field_types(cls: type, values: Mapping[str, Any], *, source: str = "config") -> None:
    """``TypeError`` naming ``source.<field>`` and the expected type for the first value that
    does not match its field's annotation, ``ValueError`` listing the choices for a ``Literal``
    field (presets are TOML, so a quoted number or a boolean for a count would otherwise reach
    numpy or torch and fail there without the field's name).

    An ``int`` is accepted where a ``float`` is meant (TOML writes ``10`` for ``10.0``), a
    ``bool`` never counts as a number and lists stand for tuples."""
    hints = typing.get_type_hints(cls)
    for key, value in values.items():
        hint = hints.get(key)
        if hint is None or _matches(value, hint):
            continue
        if typing.get_origin(hint) is Literal:
            choices = list(typing.get_args(hint))
            raise ValueError(f"{source}.{key}: must be one of {choices}, got {value!r}")
        raise TypeError(
            f"{source}.{key}: expected {_describe(hint)}, got {value!r} ({type(value).__name__})"
        )


def _matches(value: Any, hint: Any) -> bool:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is Any:
        return True
    if origin is Literal:
        return any(value == a and type(value) is type(a) for a in args)
    if hint is type(None):
        return value is None
    if origin in (typing.Union, types.UnionType):
        return any(_matches(value, a) for a in args)
    if hint in (int, float):
        allowed = (int, np.integer) if hint is int else (int, float, np.integer, np.floating)
        return isinstance(value, allowed) and not isinstance(value, (bool, np.bool_))
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_matches(v, args[0]) for v in value)
        return len(value) == len(args) and all(
            _matches(v, a) for v, a in zip(value, args, strict=True)
        )
    if origin in (dict, Mapping):
        return isinstance(value, Mapping) and all(_matches(v, args[-1]) for v in value.values())
    cls = origin or hint
    return isinstance(value, cls) if isinstance(cls, type) else True


_NAMES = {
    float: ("a number", "numbers"),
    int: ("an integer", "integers"),
    bool: ("true or false", "booleans"),
}


def _describe(hint: Any, plural: bool = False) -> str:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is type(None):
        return "none"
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_describe(a, plural) for a in args)
    if hint in _NAMES:
        return _NAMES[hint][plural]
    if origin is tuple:
        lists = "lists" if plural else "a list"
        if len(args) == 2 and args[1] is Ellipsis:
            return f"{lists} of {_describe(args[0], plural=True)}"
        return f"{lists} of {len(args)} {_describe(args[0], plural=True)}"
    if origin in (dict, Mapping):
        return "tables" if plural else "a table"
    return str(getattr(hint, "__name__", hint))


__all__ = [
    "Integration",
    "MPPIConfig",
    "SMPPIConfig",
    "UpdateLaw",
    "check_field_types",
    "config_from_dict",
]
