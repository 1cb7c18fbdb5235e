"""The kart's MPC task: the paper's cost (section V-C) and the planning state from observations.

``c(x) = alpha_track Track + alpha_speed Speed + alpha_slip Slip`` with

- ``Track = 0.9^t * 10000 * M(X, Y)``, M = 1 outside the track and 0 inside (the signed-distance
  cost map of :mod:`smppi_gym.envs.kart.cost_map`, bilinear, thresholded at the edge);
- ``Speed = (v_x - v_ref)^2``;
- ``Slip = sigma^2 + 10000 * I(|sigma| > 0.2)``, ``sigma = -atan(v_y / |v_x|)``.

Like every running cost of the sampling core it scores the post-step state. Every planning state
this task sees starts with ``[X, Y, psi, v_x, v_y, r]``: the learned model's (followed by its
history) and the oracle twin's full plant state alike, so one cost serves both models.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np
import torch

from smppi_gym.envs.kart.cost_map import signed_distance_at
from smppi_gym.envs.kart.skidpad import Course
from smppi_gym.envs.kart.spaces import LOOKAHEAD
from smppi_gym.envs.kart.track import Track
from smppi_gym.models.friction_estimator import FrictionSource
from smppi_gym.parallel import threads_for


@dataclass(frozen=True)
class KartCostWeights:
    """Weights and constants of the paper's cost (the paper does not publish the alphas; 1 each).

    Attributes:
        v_ref: reference speed (m/s), 40 km/h in the validation runs.
        track, speed, slip: alpha_1..alpha_3.
        track_penalty: the 10000 of Track.
        track_discount: the 0.9 of Track, per horizon step.
        slip_limit: |sigma| above which a sample is rejected (rad).
        slip_penalty: the 10000 of Slip.
        min_speed: floor of |v_x| inside atan, so a standing car has a finite slip angle (m/s).
        track_margin: how far inside the edge Track already counts a state as off (m). 0 is the
            paper's form (M = 1 beyond the edge only). The binary term is indifferent between
            the centre line and the edge, so plans through an imperfect model ride the edge
            and any model error takes the car off; a margin keeps the plans that far inside.
            A departure from the paper, named in every preset that sets it.
    """

    v_ref: float = 40.0 / 3.6
    track: float = 1.0
    speed: float = 1.0
    slip: float = 1.0
    track_penalty: float = 10000.0
    track_discount: float = 0.9
    slip_limit: float = 0.2
    slip_penalty: float = 10000.0
    min_speed: float = 0.5
    track_margin: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.track_margin) and self.track_margin >= 0.0):
            raise ValueError(f"track_margin must be a distance >= 0 m, got {self.track_margin}")


class KartCost:
    """Batched running cost ``(states (K, n >= 6), actions (K, 2), t) -> (K,)``.

    On the CPU the whole cost is one compiled pass over the K states
    (:func:`_kart_cost_into`, numba, in float64 whatever the states' dtype), instead of some
    forty tensor ops with four gathers for the map; on other devices it is the same formula in
    tensor ops (:meth:`cost_tensor`). The two agree to float32 rounding (a test holds them
    equal), except for a state within rounding of the edge or the slip limit.
    """

    def __init__(
        self,
        course: Course,
        weights: KartCostWeights = KartCostWeights(),
        *,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float32,
    ) -> None:
        half_width = getattr(course, "half_width", math.inf)
        if weights.track_margin >= half_width:
            raise ValueError(
                f"track_margin must be less than the track's half width ({half_width} m), "
                f"got {weights.track_margin}"
            )
        self.weights = weights
        cmap = course.cost_map()
        self.cost_map = cmap.to_torch(device=device, dtype=dtype)
        self._fused = torch.device(device).type == "cpu"
        self._sdf, self._origin, self._resolution = cmap.sdf, cmap.origin, cmap.resolution
        self._open_area = cmap.open_area

    def __call__(self, states: torch.Tensor, actions: torch.Tensor, t: int) -> torch.Tensor:
        if not self._fused or states.requires_grad:
            return self.cost_tensor(states, t)
        out = torch.empty(states.shape[0], dtype=states.dtype)
        parallel = threads_for(states.shape[0]) > 1
        kernel = _kart_cost_into_parallel if parallel else _kart_cost_into
        kernel(states.detach().numpy(), out.numpy(), self._params(t))
        return out

    def _params(self, t: int) -> tuple[Any, ...]:
        """The kernel's constants at horizon index ``t``: alpha_track * discount^t * penalty,
        the map (sdf, origin x and y, resolution, open area), the track margin, v_ref and the
        other weights."""
        w = self.weights
        return (
            w.track * w.track_discount**t * w.track_penalty,
            self._sdf,
            *self._origin,
            self._resolution,
            self._open_area,
            w.track_margin,
            w.v_ref,
            w.speed,
            w.slip,
            w.slip_limit,
            w.slip_penalty,
            w.min_speed,
        )

    def cost_tensor(self, states: torch.Tensor, t: int) -> torch.Tensor:
        """The cost in tensor ops (any device; the CPU's compiled pass computes the same)."""
        w = self.weights
        x, y, v_x, v_y = states[:, 0], states[:, 1], states[:, 3], states[:, 4]
        off = self.cost_map.signed_distance(x, y) > -w.track_margin
        track = (w.track_discount**t * w.track_penalty) * off.to(states.dtype)
        speed = (v_x - w.v_ref) ** 2
        sigma = -torch.atan(v_y / v_x.abs().clamp_min(w.min_speed))
        slip = sigma**2 + w.slip_penalty * (sigma.abs() > w.slip_limit).to(states.dtype)
        return w.track * track + w.speed * speed + w.slip * slip


# Cephes' double-precision arctangent (atan.c): the rational approximation after reduction to
# |x| <= 0.66, with the same coefficients and the low bits of pi/2 and pi/4 added back.
_ATAN_P = (
    -8.750608600031904122785e-1,
    -1.615753718733365076637e1,
    -7.500855792314704667340e1,
    -1.228866684490136173410e2,
    -6.485021904942025371773e1,
)
_ATAN_Q = (
    2.485846490142306297962e1,
    1.650270098316988542046e2,
    4.328810604912902668951e2,
    4.853903996359136964868e2,
    1.945506571482613964425e2,
)
_TAN_3PI_8 = 2.41421356237309504880
_PI_2_LOW = 6.123233995736765886130e-17


@numba.njit(cache=True, inline="always")
def _atan(x: float) -> float:
    """``math.atan(x)`` to within one ulp (float64), without a libm call: selects instead of
    branches and no call, so the cost pass spends 40 % less time on the slip angle (the libm
    call was half of the pass)."""
    p0, p1, p2, p3, p4 = _ATAN_P
    q0, q1, q2, q3, q4 = _ATAN_Q
    a = abs(x)
    big = a > _TAN_3PI_8
    mid = not big and a > 0.66
    r = -1.0 / a if big else ((a - 1.0) / (a + 1.0) if mid else a)
    base = math.pi / 2 if big else (math.pi / 4 if mid else 0.0)
    low = _PI_2_LOW if big else (0.5 * _PI_2_LOW if mid else 0.0)
    z = r * r
    num = (((p0 * z + p1) * z + p2) * z + p3) * z + p4
    den = ((((z + q0) * z + q1) * z + q2) * z + q3) * z + q4
    y = base + ((r * (z * num / den) + r) + low)
    return -y if x < 0.0 else y


@numba.njit(cache=True, inline="always", error_model="numpy")
def _off_track_at(states: np.ndarray, k: int, params: tuple[Any, ...]) -> float:
    """1.0 where row ``k`` of ``states`` ``(K, n >= 6)`` is off the track (within the margin
    of an edge, or beyond it), else 0.0; ``params``: see :meth:`KartCost._params`."""
    sdf, x0, y0, resolution, open_area, margin = params[1:7]
    if open_area:
        return 0.0
    distance = signed_distance_at(states[k, 0], states[k, 1], sdf, x0, y0, resolution)
    return 1.0 if distance > -margin else 0.0


@numba.njit(cache=True, inline="always", error_model="numpy")
def _kart_cost_of(states: np.ndarray, k: int, params: tuple[Any, ...], off: float) -> float:
    """:meth:`KartCost.cost_tensor` of row ``k`` of ``states`` ``(K, n >= 6)``, given
    :func:`_off_track_at` of it as ``off``; ``params``: see :meth:`KartCost._params`.

    Branch-free and without a call, so LLVM runs a loop of it four samples at a time; numba's
    numpy error model (no ZeroDivisionError check: every divisor here is > 0) is what lets it.
    """
    track_weight = params[0]
    v_ref, speed_weight, slip_weight, slip_limit, slip_penalty, min_speed = params[7:]
    v_x, v_y = states[k, 3], states[k, 4]
    sigma = -_atan(v_y / max(abs(v_x), min_speed))
    slip = sigma * sigma + (slip_penalty if abs(sigma) > slip_limit else 0.0)
    speed = (v_x - v_ref) * (v_x - v_ref)
    return (track_weight if off != 0.0 else 0.0) + speed_weight * speed + slip_weight * slip


# Two passes over the rows: the map lookup (a gather, scalar) writes the off-track flag into
# `out`, then the rest of the cost reads it back in a vectorised pass (2.4x faster than one
# scalar pass, with the same arithmetic in the same order, so bit for bit the same costs).
@numba.njit(cache=True, nogil=True, error_model="numpy")
def _kart_cost_into(states: np.ndarray, out: np.ndarray, params: tuple[Any, ...]) -> None:
    """The cost of each row of ``states`` ``(K, n >= 6)`` into ``out`` ``(K,)``."""
    for k in range(states.shape[0]):
        out[k] = _off_track_at(states, k, params)
    for k in range(states.shape[0]):
        out[k] = _kart_cost_of(states, k, params, out[k])


@numba.njit(cache=True, parallel=True, error_model="numpy")
def _kart_cost_into_parallel(states: np.ndarray, out: np.ndarray, params: tuple[Any, ...]) -> None:
    """:func:`_kart_cost_into` with the rows split over numba's threads."""
    for k in numba.prange(states.shape[0]):
        out[k] = _off_track_at(states, k, params)
    for k in numba.prange(states.shape[0]):
        out[k] = _kart_cost_of(states, k, params, out[k])


class KartHistoryTask:
    """Planning state for a history model from the default ``paper`` observation.

    Observation ``[v_x, v_y, r, X, Y, psi]``; planning state ``[X, Y, psi, v_x, v_y, r]`` followed
    by the last ``history - 1`` pairs ``(v_x, v_y, r, steering, v_des)``, oldest first. Until that
    many actions were applied, the history repeats the first observed state with the action that
    holds it (zero steering, the current speed). The history restarts when the env reports that
    the car was put back at the start (``info["off_track"]``) or, without info, when the car
    jumps farther than ``jump_distance`` in one step.

    ``friction`` (a friction-aware model, beyond the paper): the ``paper_mu`` observation, whose
    last four values are the road friction at ``LOOKAHEAD`` (0, 10, 20, 40 m ahead); the
    planning state then ends in those four values and the distance travelled, 0 (the layout of
    :class:`~smppi_gym.models.learned_vehicle.LearnedVehicleModel`).
    """

    action_dim: int = 2

    def __init__(
        self,
        history: int,
        *,
        dt: float = 0.1,
        jump_distance: float = 5.0,
        friction: bool = False,
    ) -> None:
        self.history = history
        self.dt = dt
        self.jump_distance = jump_distance
        self.friction = friction
        self.observation_shape: tuple[int, ...] = (6 + len(LOOKAHEAD) * friction,)
        self.reset()

    def reset(self) -> None:
        self._pairs: list[np.ndarray] = []
        self._last_xy: np.ndarray | None = None
        self._last_velocity: np.ndarray | None = None

    def state_from(self, obs: np.ndarray, info: dict[str, Any] | None = None) -> np.ndarray:
        velocity, pose = np.asarray(obs[:3], np.float64), np.asarray(obs[3:6], np.float64)
        moved_back = bool(info.get("off_track", False)) if info is not None else False
        if self._last_xy is not None and np.hypot(*(pose[:2] - self._last_xy)) > self.jump_distance:
            moved_back = True
        if moved_back:
            self._pairs.clear()
        self._last_xy, self._last_velocity = pose[:2].copy(), velocity
        need = self.history - 1
        past = self._pairs[-need:] if need else []
        if len(past) < need:
            filler = np.concatenate([velocity, [0.0, velocity[0]]])
            past = [filler] * (need - len(past)) + past
        flat = np.concatenate(past) if past else np.zeros(0)
        if not self.friction:
            return np.concatenate([pose, velocity, flat])
        ahead = np.asarray(obs[6 : 6 + len(LOOKAHEAD)], np.float64)
        if ahead.shape != (len(LOOKAHEAD),):
            raise ValueError(
                f"a friction-aware task needs the paper_mu observation ({6 + len(LOOKAHEAD)} "
                f"values: the paper's six, then the friction ahead), got {len(obs)} values"
            )
        return np.concatenate([pose, velocity, flat, ahead, [0.0]])

    def record(self, action: np.ndarray) -> None:
        """Append the applied action with the state it was applied in."""
        if self._last_velocity is None:
            raise RuntimeError("record() before state_from(): no state to pair the action with")
        self._pairs.append(np.concatenate([self._last_velocity, np.asarray(action, np.float64)]))
        del self._pairs[: max(0, len(self._pairs) - self.history)]


class KartEstimatedFrictionTask:
    """Planning state for a friction-aware history model whose friction is *estimated*: from the
    ``paper`` observation ``[v_x, v_y, r, X, Y, psi]`` alone, the applied actions and the known
    centre line.

    Each observation is projected onto the centre line (s, with the last step's s as the hint),
    fed to ``estimator`` with the action applied since the previous one, and the friction the
    estimator's map holds at ``LOOKAHEAD`` (0, 10, 20, 40 m ahead) takes the place of the
    ``paper_mu`` observation's: the planning state is :class:`KartHistoryTask`'s with
    ``friction=True``. The task holds no friction profile, so it cannot read the road's.
    ``estimator`` is any :class:`~smppi_gym.models.friction_estimator.FrictionSource`: the
    online :class:`~smppi_gym.models.friction_estimator.FrictionEstimator`, or
    :class:`~smppi_gym.models.friction_estimator.AssumedFriction` (one value everywhere).

    :meth:`reset` followed by an observation whose info reports ``off_track`` (the env put the
    car back at the start, which :class:`~smppi_gym.agents.mpc.MPCAgent` answers with a reset)
    keeps the map and drops only what spans the jump, as does a jump of more than
    ``jump_distance`` m; any other first observation after :meth:`reset` starts a new episode,
    with the map back at the estimator's prior.
    """

    action_dim: int = 2
    observation_shape: tuple[int, ...] = (6,)

    def __init__(
        self,
        history: int,
        estimator: FrictionSource,
        course: Course,
        *,
        dt: float = 0.1,
        jump_distance: float = 5.0,
    ) -> None:
        if not isinstance(course, Track):
            raise ValueError("friction estimation needs the circuit (a Track), not the open area")
        if abs(estimator.track_length - course.length) > 1e-6:
            raise ValueError(
                f"the estimator's track_length ({estimator.track_length} m) must be the "
                f"course's length ({course.length} m)"
            )
        self.inner = KartHistoryTask(history, dt=dt, jump_distance=jump_distance, friction=True)
        self.estimator = estimator
        self.course = course
        self.jump_distance = jump_distance
        self._new_episode = True
        self._s: float | None = None
        self._xy: np.ndarray | None = None
        self._action: np.ndarray | None = None

    @property
    def history(self) -> int:
        return self.inner.history

    def reset(self) -> None:
        self.inner.reset()
        self._new_episode = True
        self._restart()

    def _restart(self) -> None:
        self.estimator.restart()
        self._s, self._xy, self._action = None, None, None

    def state_from(self, obs: np.ndarray, info: dict[str, Any] | None = None) -> np.ndarray:
        if len(obs) != 6:
            raise ValueError(
                f"an estimated-friction task plans from the paper observation (6 values: "
                f"v_x, v_y, r, X, Y, psi), got {len(obs)} values; the friction must not be "
                f"handed to it"
            )
        paper = np.asarray(obs, np.float64)
        moved_back = bool(info.get("off_track", False)) if info is not None else False
        if self._new_episode and not moved_back:
            self.estimator.reset()
        self._new_episode = False
        xy = paper[3:5]
        if moved_back or (self._xy is not None and np.hypot(*(xy - self._xy)) > self.jump_distance):
            self._restart()
        s, _, _ = self.course.project(xy[0], xy[1], self._s)
        self._s, self._xy = float(s), xy.copy()
        self.estimator.observe(self._s, paper[:3], self._action)
        ahead = self.estimator.ahead(self._s, LOOKAHEAD)
        return self.inner.state_from(np.concatenate([paper, ahead]), info)

    def trace(self) -> dict[str, float]:
        """The friction the estimator's map holds under the car at the last observation (what
        the plan read at 0 m ahead), for the episode record; NaN before the first one."""
        s = self._s
        return {"friction_estimate": math.nan if s is None else self.estimator.value_at(s)}

    def record(self, action: np.ndarray) -> None:
        """Append the applied action to the history; the estimator sees it with the next
        observation."""
        self.inner.record(action)
        self._action = np.asarray(action, np.float64).copy()


class KartFullStateTask:
    """Planning state for the oracle twin (:class:`~smppi_gym.envs.kart.oracle.OracleKartModel`):
    the env's ``full`` observation as it is, ``[X, Y, psi, v_x, v_y, r, delta, integrator, gear,
    shift timer]`` (psi wrapped; the twin only takes its sine and cosine). It keeps no history,
    so ``reset`` and ``record`` do nothing."""

    observation_shape: tuple[int, ...] = (10,)
    action_dim: int = 2

    def reset(self) -> None:
        pass

    def state_from(self, obs: np.ndarray, info: dict[str, Any] | None = None) -> np.ndarray:
        return np.asarray(obs, dtype=np.float64).copy()

    def record(self, action: np.ndarray) -> None:
        pass
