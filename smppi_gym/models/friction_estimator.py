"""Online road-friction estimation from the car's own motion, for planners that take the friction
as an input (the friction-aware history model of :mod:`smppi_gym.models.vehicle_mlp`).

What it sees is what a car measures: the body-frame velocities ``[v_x, v_y, r]`` each control
step, the action it applied, and its position along the track ``s`` (the caller projects the
measured X, Y onto the known centre line). It never sees the road's friction.

Three pieces (docs/friction_estimation.md gives the reasons and the numbers):

- **A bank of friction hypotheses** ``mu_1 < ... < mu_H`` scored by the friction-conditioned
  model's own one-step error: each measured transition is predicted once per hypothesis (one
  batched forward pass of ``H`` rows) and its squared error, in units of the model's output
  scale, is kept for the last ``window`` steps. A transition counts only when the hypotheses
  *disagree* about it (their predictions spread by more than ``disagreement``): below the grip
  limit every hypothesis predicts the same motion and the data say nothing. Over the informative
  transitions of the window, the hypotheses whose mean error lies within ``tolerance`` of the
  best are the *consistent interval* ``[lo, hi]``. Below the limit only the low hypotheses are
  refuted (``lo`` rises, ``hi`` stays at the top of the bank); at the limit both ends close in.
- **A hard lower bound from the measured acceleration**: the grip the car has used exists,
  ``mu >= sqrt(a_x^2 + a_y^2) / g`` with ``a_x = dv_x/dt - r v_y`` and ``a_y = dv_y/dt + r v_x``
  (the body frame rotates), less ``accel_margin`` for drag and rolling resistance, which
  decelerate the car beyond its tyres.
- **A friction map over s** in bins of ``bin_length``: each informative window *projects* the
  values of the bins its informative transitions lie in onto ``[lo, hi]`` (raised to ``lo``,
  lowered to ``hi``, else held), so a value only moves on evidence and is kept lap to lap. A
  bin nothing has informed reads the *live* value, the last window's projection (at the start,
  the declared ``prior``): the road just driven is the best guess for road not yet measured.
  A drop is noticed when ``drop_votes`` windows in a row, at the limit, estimate less than
  ``drop_ratio`` times what an earlier pass wrote there: every bin an earlier pass wrote is then
  scaled by their median ratio (a wet track loses grip everywhere) and stays subject to the
  next passes' evidence.

The planner reads the map ahead of the car (:meth:`FrictionEstimator.ahead`) at the look-ahead
points of the ``paper_mu`` observation, in its place.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import torch
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

STATE_DIM = 3
"""``[v_x, v_y, r]``, the model's state."""


class FrictionModel(Protocol):
    """The friction-conditioned one-step model the hypotheses are scored with: raw features
    ``(B, 5 h + 1)`` (the last ``h`` pairs ``(v_x, v_y, r, steering, v_des)``, oldest first,
    then the step's friction) -> raw state change ``(B, 3)`` over one control step; as
    :class:`~smppi_gym.models.vehicle_mlp.VehicleMLP` with ``friction=True``."""

    history: int
    friction: bool
    output_std: torch.Tensor

    def __call__(self, raw_inputs: torch.Tensor) -> torch.Tensor: ...


@dataclass(frozen=True)
class FrictionEstimatorConfig:
    """Settings of :class:`FrictionEstimator` (the preset's ``friction_estimator`` table).

    Attributes:
        hypotheses: the friction values scored, increasing (default 0.30, 0.35, ..., 1.00).
        prior: the friction assumed where nothing has been measured yet.
        window: control steps whose transitions are scored together.
        min_informative: informative transitions the window needs before it updates anything.
        disagreement: a transition is informative when the hypotheses' predicted changes spread
            by more than this, in units of the model's output scale (its ``output_std``).
        tolerance: hypotheses whose mean window error is within this of the best one are
            consistent with the data (squared output-scale units, summed over v_x, v_y, r).
        bin_length: m of track per map bin.
        drop_ratio: a window estimate below this share of an earlier pass's value votes for a
            drop.
        drop_votes: consecutive votes (windows at the limit) that make a drop.
        pass_gap: steps after which a bin's value counts as an earlier pass's.
        accel_margin: subtracted from the acceleration bound (g units): drag and rolling
            resistance decelerate the car beyond its tyres.
        min_speed: m/s; a transition that starts or ends slower neither scores the hypotheses
            nor bounds the friction: at walking pace a car rolls without tyre slip (the kart's
            model turns kinematic below 3 m/s, where v_y and r relax to their no-slip values
            faster than any tyre force could move them: differenced velocities there have shown
            1 g on a road of 0.4), and the learned model's one-step errors are largest.
        limit_share: the model's verdict is trusted only near the grip the car measurably
            used, ``g`` (the window's largest): the window counts as at the limit (its best
            hypothesis an estimate, not a bound) only when ``best <= g / limit_share`` (a car
            that used 0.3 g cannot have refuted mu = 0.5 from above), and a lower end raises
            the map no further than ``g / limit_share`` (a car that used 0.3 g cannot have
            proved mu >= 0.9 either). 0: the model's interval as it is.
        gravity: m/s^2.
        dt: s, the control step.
    """

    hypotheses: tuple[float, ...] = tuple(round(0.30 + 0.05 * i, 2) for i in range(15))
    prior: float = 0.8
    window: int = 10
    min_informative: int = 3
    disagreement: float = 0.5
    tolerance: float = 0.05
    bin_length: float = 2.0
    drop_ratio: float = 0.9
    drop_votes: int = 10
    pass_gap: int = 300
    accel_margin: float = 0.06
    min_speed: float = 4.0
    limit_share: float = 0.8
    gravity: float = 9.81
    dt: float = 0.1

    def __post_init__(self) -> None:
        h = np.asarray(self.hypotheses, np.float64)
        if h.ndim != 1 or h.size < 2 or not np.all(np.isfinite(h)) or np.any(np.diff(h) <= 0):
            raise ValueError(
                f"hypotheses must be at least 2 increasing finite values, got {self.hypotheses}"
            )
        if not h[0] <= self.prior <= h[-1]:
            raise ValueError(
                f"prior must lie within the hypotheses [{h[0]}, {h[-1]}], got {self.prior}"
            )
        if self.window < 1 or not 1 <= self.min_informative <= self.window:
            raise ValueError(
                f"window must be >= 1 and min_informative in 1..window, got window="
                f"{self.window}, min_informative={self.min_informative}"
            )
        for name in ("disagreement", "tolerance", "accel_margin", "min_speed"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value}")
        for name in ("bin_length", "gravity", "dt"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a finite number > 0, got {value}")
        if not 0.0 <= self.limit_share <= 1.0:
            raise ValueError(f"limit_share must lie in [0, 1], got {self.limit_share}")
        if not 0.0 < self.drop_ratio <= 1.0:
            raise ValueError(f"drop_ratio must lie in (0, 1], got {self.drop_ratio}")
        if self.drop_votes < 1:
            raise ValueError(f"drop_votes must be >= 1, got {self.drop_votes}")
        if self.pass_gap < 1:
            raise ValueError(f"pass_gap must be >= 1 step, got {self.pass_gap}")


@dataclass
class _Transition:
    """One scored transition: its map bin, its error per hypothesis ``(H,)``, whether the
    hypotheses disagreed about it and the grip it measurably used (g units)."""

    bin: int
    errors: FloatArray
    informative: bool
    grip: float


@dataclass
class WindowVerdict:
    """What the last informative window said: the consistent interval of the hypotheses, the
    best one (refined between grid points) and the bins it informs."""

    lo: float
    hi: float
    best: float
    bins: list[int] = field(default_factory=list)

    def bounded(self, hypotheses: FloatArray) -> bool:
        """Whether the data refute hypotheses at both ends of the bank (the car is at the
        limit): then ``best`` is the estimate, otherwise only a bound."""
        return bool(self.lo > hypotheses[0] and self.hi < hypotheses[-1])


class FrictionSource(Protocol):
    """What a planning task reads the friction ahead from: fed each control step with
    :meth:`observe`, read with :meth:`ahead` and :meth:`value_at`; :meth:`restart` after the car
    was moved, :meth:`reset` for a new episode. :class:`FrictionEstimator` and
    :class:`AssumedFriction` are the two."""

    track_length: float

    def reset(self) -> None: ...

    def restart(self) -> None: ...

    def observe(self, s: float, velocity: FloatArray, action: FloatArray | None) -> None: ...

    def value_at(self, s: float) -> float: ...

    def ahead(self, s: float, offsets: tuple[float, ...] | FloatArray) -> FloatArray: ...


class AssumedFriction:
    """One friction assumed everywhere and never revised: the naive use of a friction-aware
    model on a road whose friction nobody measured (the baseline the estimator must beat).
    Reads nothing; what it is fed is ignored."""

    def __init__(self, mu: float, track_length: float) -> None:
        if not (math.isfinite(mu) and mu > 0.0):
            raise ValueError(f"assumed_friction must be a finite number > 0, got {mu}")
        if not (math.isfinite(track_length) and track_length > 0.0):
            raise ValueError(f"track_length must be a finite number > 0 m, got {track_length}")
        self.mu = float(mu)
        self.track_length = float(track_length)

    def reset(self) -> None:
        pass

    def restart(self) -> None:
        pass

    def observe(self, s: float, velocity: FloatArray, action: FloatArray | None) -> None:
        pass

    def value_at(self, s: float) -> float:
        return self.mu

    def ahead(self, s: float, offsets: tuple[float, ...] | FloatArray) -> FloatArray:
        """``(len(offsets),)`` the assumed friction."""
        return np.full(len(offsets), self.mu)


class FrictionEstimator:
    """The friction map of one car on one loop of ``track_length`` m (see the module docstring).

    Feed it each control step with :meth:`observe` (``s``, the measured ``[v_x, v_y, r]`` and
    the action applied since the previous call), read it with :meth:`ahead`. :meth:`restart`
    after the car was moved (nothing spans the jump; the map stays), :meth:`reset` for a new
    episode (the map returns to the prior).
    """

    def __init__(
        self,
        model: FrictionModel,
        track_length: float,
        config: FrictionEstimatorConfig = FrictionEstimatorConfig(),
    ) -> None:
        if not model.friction:
            raise ValueError("the friction estimator needs a friction-aware model (friction=True)")
        if not (math.isfinite(track_length) and track_length > 0.0):
            raise ValueError(f"track_length must be a finite number > 0 m, got {track_length}")
        self.model = model
        self.config = config
        self.track_length = float(track_length)
        self.n_bins = max(1, math.ceil(self.track_length / config.bin_length - 1e-9))
        self._hyp = np.asarray(config.hypotheses, np.float64)
        self._dtype = model.output_std.dtype  # the model's own
        self._scale = model.output_std.detach().cpu().double().numpy()
        self.reset()

    def reset(self) -> None:
        """A new episode: every bin unmeasured, the live value at the prior."""
        self.values = np.full(self.n_bins, self.config.prior)
        self.written = np.full(self.n_bins, -1, dtype=np.int64)
        """Step at which each bin was last written, -1: never."""
        self.estimated = np.full(self.n_bins, -1, dtype=np.int64)
        """Step at which a window at the limit last wrote each bin (an estimate, not a
        bound), -1: never."""
        self.floor = np.zeros(self.n_bins)
        """The acceleration bound measured in each bin on its latest pass."""
        self.floor_step = np.full(self.n_bins, -1, dtype=np.int64)
        self.live = self.config.prior
        self.step = 0
        self.last_verdict: WindowVerdict | None = None
        self._votes: list[float] = []  # the ratios of the current run of drop votes
        self._vote_start = 0  # the step of its first vote
        self.restart()

    def restart(self) -> None:
        """The car was moved (put back at the start): drop the history and the window, keep the
        map."""
        self._pairs: deque[FloatArray] = deque(maxlen=self.model.history)
        self._window: deque[_Transition] = deque(maxlen=self.config.window)
        self._last: tuple[float, FloatArray] | None = None

    def bin_of(self, s: float) -> int:
        return int((s % self.track_length) / self.config.bin_length) % self.n_bins

    def measured(self) -> NDArray[np.bool_]:
        """``(n_bins,)`` whether evidence has written each bin."""
        return self.written >= 0

    def value_at(self, s: float) -> float:
        """The map's friction at ``s``: the bin's value where measured, else the live value."""
        b = self.bin_of(s)
        return float(self.values[b]) if self.written[b] >= 0 else self.live

    def ahead(self, s: float, offsets: tuple[float, ...] | FloatArray) -> FloatArray:
        """The friction ``(len(offsets),)`` at ``s + offsets`` (m along the track)."""
        return np.array([self.value_at(s + float(d)) for d in offsets])

    def observe(self, s: float, velocity: FloatArray, action: FloatArray | None) -> None:
        """The car is at ``s`` with body velocities ``velocity`` ``(3,)``; ``action`` ``(2,)``
        was applied since the previous call (``None``: none, as at the start or after
        :meth:`restart`)."""
        velocity = np.asarray(velocity, np.float64).reshape(STATE_DIM)
        self.step += 1
        last = self._last
        self._last = (float(s), velocity.copy())
        if last is None or action is None:
            self._pairs.clear()
            return
        s_prev, v_prev = last
        self._pairs.append(np.concatenate([v_prev, np.asarray(action, np.float64).reshape(2)]))
        if min(v_prev[0], velocity[0]) < self.config.min_speed:
            return  # neither a bound nor a score (see min_speed)
        grip = self._grip(v_prev, velocity)
        self._raise_to(self.bin_of(s_prev), grip - self.config.accel_margin)
        if len(self._pairs) < self.model.history:
            return
        scored = self._score(np.concatenate(self._pairs), velocity - v_prev, s_prev, grip)
        self._window.append(scored)
        self._update_map()

    def _raise_to(self, b: int, bound: float) -> None:
        """The hard bound, bin by bin (a window spans several bins, and the grip used in one
        says nothing of the next): bin ``b`` holds at least the largest ``bound`` of its
        latest pass (capped at the bank's top)."""
        if self.step - self.floor_step[b] > self.config.pass_gap:
            self.floor[b] = bound
        self.floor[b] = max(self.floor[b], bound)
        self.floor_step[b] = self.step
        if bound > self.value_at(b * self.config.bin_length):
            self.values[b] = min(bound, float(self._hyp[-1]))
            self.written[b] = self.step

    def _grip(self, v_prev: FloatArray, v_next: FloatArray) -> float:
        """The step's measured acceleration (g units): the friction it needs, drag aside."""
        c = self.config
        mid = 0.5 * (v_prev + v_next)
        dv = (v_next - v_prev) / c.dt
        a_x = dv[0] - mid[2] * mid[1]
        a_y = dv[1] + mid[2] * mid[0]
        return math.hypot(a_x, a_y) / c.gravity

    @torch.no_grad()
    def _score(self, pairs: FloatArray, change: FloatArray, s: float, grip: float) -> _Transition:
        """Predict the transition once per hypothesis, one batch ``(H, 5 h + 1)``."""
        features = np.empty((self._hyp.size, pairs.size + 1))
        features[:, :-1] = pairs
        features[:, -1] = self._hyp
        pred = self.model(torch.as_tensor(features, dtype=self._dtype)).double().numpy()
        scaled = pred / self._scale
        errors = np.sum((scaled - change / self._scale) ** 2, axis=1)
        spread = float(np.max(scaled.max(axis=0) - scaled.min(axis=0)))
        return _Transition(self.bin_of(s), errors, spread > self.config.disagreement, grip)

    def _verdict(self) -> WindowVerdict | None:
        """The consistent interval of the window's informative transitions, or ``None`` when
        the window has fewer than ``min_informative``."""
        c = self.config
        scored = [t for t in self._window if t.informative]
        if len(scored) < c.min_informative:
            return None
        mean = np.mean([t.errors for t in scored], axis=0)
        consistent = np.flatnonzero(mean <= mean.min() + c.tolerance)
        lo, hi = float(self._hyp[consistent[0]]), float(self._hyp[consistent[-1]])
        best = float(np.clip(_vertex(self._hyp, mean), lo, hi))
        if c.limit_share > 0.0:
            cap = max(t.grip for t in scored) / c.limit_share
            if best > cap:  # not at the limit of best: its upper end is not refuted
                hi = float(self._hyp[-1])
            if lo > self._hyp[0]:  # raise no further than the used grip vouches for
                lo = min(lo, cap)
        return WindowVerdict(lo, hi, best, sorted({t.bin for t in scored}))

    def _vote_for_a_drop(self, verdict: WindowVerdict, bins: NDArray[np.int64]) -> None:
        """A window at the limit whose estimate lies below ``drop_ratio`` times what an earlier
        pass estimated at the limit in its bins votes for a drop (a bound written there says
        too little: a window across a change of friction can refute every hypothesis but the
        top one); ``drop_votes`` votes in a row make one: every
        bin an earlier pass wrote is scaled by their median ratio (whatever those passes
        measured overstates the road now). One window's estimate alone is too noisy for that.
        "Earlier" for the scaling means written before the run of votes began, less a window:
        the corner before the start line was written moments before the first wet corner of
        the next lap, and it is as stale as the rest."""
        c = self.config
        estimated = (self.estimated >= 0) & (self.estimated < self.step - c.pass_gap)
        earlier = bins[estimated[bins]]
        if not (earlier.size and verdict.bounded(self._hyp)):
            return
        ratio = verdict.best / float(np.mean(self.values[earlier]))
        if ratio >= c.drop_ratio:
            self._votes.clear()
            return
        if not self._votes:
            self._vote_start = self.step
        self._votes.append(ratio)
        if len(self._votes) >= c.drop_votes:
            scale = float(np.median(self._votes))
            old = (self.written >= 0) & (self.written < self._vote_start - c.window)
            self.values[old] = np.maximum(self.values[old] * scale, self._hyp[0])
            self._votes.clear()

    def _update_map(self) -> None:
        verdict = self._verdict()
        if verdict is None:
            return
        self.last_verdict = verdict
        bins = np.asarray(verdict.bins)
        self._vote_for_a_drop(verdict, bins)
        if verdict.bounded(self._hyp):
            self.values[bins] = verdict.best
            self.estimated[bins] = self.step
        else:  # a bound only: move what lies outside it, hold the rest
            current = self.values[bins].copy()
            current[self.written[bins] < 0] = self.live
            self.values[bins] = np.clip(current, verdict.lo, verdict.hi)
        recent = self.step - self.floor_step[bins] <= self.config.pass_gap
        self.values[bins] = np.where(
            recent,
            np.maximum(self.values[bins], np.minimum(self.floor[bins], self._hyp[-1])),
            self.values[bins],
        )
        self.written[bins] = self.step
        self.live = float(self.values[bins[-1]])


def _vertex(points: FloatArray, errors: FloatArray) -> float:
    """The minimum of ``errors`` ``(H,)`` over ``points`` ``(H,)``, refined between grid points
    by the parabola through the best point and its neighbours (the best point itself at an end
    of the grid or where the three do not curve upwards)."""
    i = int(np.argmin(errors))
    if 0 < i < len(points) - 1:
        e0, e1, e2 = errors[i - 1], errors[i], errors[i + 1]
        curve = e0 - 2.0 * e1 + e2
        if curve > 0.0:
            step = 0.5 * (points[i + 1] - points[i - 1])
            return float(points[i] + 0.5 * step * (e0 - e2) / curve)
    return float(points[i])
