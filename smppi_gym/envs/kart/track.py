"""The kart circuit of KartTrack-v0: geometry, projection, cost map, friction zones.

The circuit stands in for the KART 2000 track of Kim et al. (RA-L 2022, section V): 1016 m long,
8 m wide, four sharp hairpins and two moderate corners (DESIGN.md section 7, second layout). It is
pure data, a loop of straight and circular-arc :class:`Segment` s, so every quantity is exact:

- :meth:`Track.centerline` maps arc length ``s`` (m) to the centre line's pose and curvature;
- :meth:`Track.project` maps world ``(x, y)`` (m) to ``(s, lateral offset, heading)`` by the
  nearest point on every segment, computed in closed form;
- :meth:`Track.cost_map` is the paper's map M (1 outside the track, 0 inside) as a signed-distance
  grid with bilinear interpolation, for numpy and (through :meth:`CostMap.to_torch`) batched torch;
- :meth:`Track.mu_at` is the road friction by position, one zone per corner, for the named
  scenarios of :func:`friction_profile`.

Conventions: world frame x right, y up; headings in rad, counter-clockwise from +x, wrapped to
[-pi, pi); lateral offsets positive to the left of the driving direction; the signed distance is
negative inside the track and positive outside. ``Track.reversed()`` is the same circuit driven the
other way. :class:`Skidpad` is a flat open area with the same interface, for sliding manoeuvres.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal, TypeAlias

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:
    import torch
    from matplotlib.axes import Axes
    from matplotlib.cm import ScalarMappable

FloatArray: TypeAlias = NDArray[np.float64]
IntArray: TypeAlias = NDArray[np.int64]
Direction: TypeAlias = Literal["ccw", "cw"]

TRACK_WIDTH = 8.0
"""Track width (m)."""
TRACK_LENGTH = 1016.0
"""Centre-line length of the kart circuit (m)."""
N_CORNERS = 6
ZONE_RUN_IN = 15.0
"""Straight (m) included on each side of a corner's arc in its friction zone.

Both sides, not only before the corner, so that the braking run-in lies on the corner's surface in
either driving direction while the zones stay physical patches of road. The shortest straight is
45 m, so 15 m leaves at least 15 m of base friction between two zones.
"""
KART_CORNERS: tuple[tuple[int, float, float], ...] = (
    (1, 7.0, 170.0),
    (2, 8.0, 170.0),
    (3, 9.0, -160.0),
    (4, 28.0, 90.0),
    (5, 10.0, 150.0),
    (6, 30.0, -60.0),
)
"""(corner id, centre radius m, turn deg, + left) in driving order; ids follow friction order."""
KART_STRAIGHTS: tuple[float | None, ...] = (45.0, None, 45.0, 45.0, None, None)
"""Straight before each corner (m); ``None`` marks the three solved to close the loop at 1016 m."""

_TWO_PI = 2.0 * math.pi
# Points per chunk of the (points x segments) distance stage: small temporaries stay in cache.
_CHUNK = 8192


def wrap_angle(angle: ArrayLike) -> FloatArray:
    """Wrap angles (rad, any shape) to [-pi, pi)."""
    return np.mod(np.asarray(angle, dtype=np.float64) + math.pi, _TWO_PI) - math.pi


def unwrap_s(s_prev: Any, s_new: Any, length: float) -> Any:
    """Signed progress from ``s_prev`` to ``s_new`` on a loop of ``length`` (m), in (-L/2, L/2].

    Works elementwise on floats, numpy arrays and torch tensors (``%`` is a floor modulo for all
    three). On an open course (``length = inf``, the :class:`Skidpad`) it is the plain difference.
    """
    delta = s_new - s_prev
    if math.isinf(length):
        return delta
    half = 0.5 * length
    return half - (half - delta) % length


@dataclass(frozen=True)
class Segment:
    """One piece of the centre line.

    Attributes:
        kind: ``"straight"`` or ``"arc"``.
        length: arc length along the centre line (m), > 0.
        radius: signed centre radius (m), positive for a left turn; ``inf`` for a straight.
        corner_id: 1..6 for the arcs that are the circuit's corners, else ``None``.
    """

    kind: Literal["straight", "arc"]
    length: float
    radius: float = math.inf
    corner_id: int | None = None

    def __post_init__(self) -> None:
        if self.kind not in ("straight", "arc"):
            raise ValueError(f"kind must be 'straight' or 'arc', got {self.kind!r}")
        if not (math.isfinite(self.length) and self.length > 0.0):
            raise ValueError(f"length must be finite and > 0, got {self.length}")
        if self.kind == "straight" and not math.isinf(self.radius):
            raise ValueError(f"a straight has radius inf, got {self.radius}")
        if self.kind == "arc" and not (math.isfinite(self.radius) and self.radius != 0.0):
            raise ValueError(f"an arc needs a finite non-zero radius, got {self.radius}")

    @classmethod
    def straight(cls, length: float) -> Segment:
        """A straight of ``length`` m."""
        return cls("straight", float(length))

    @classmethod
    def arc(cls, radius: float, turn_deg: float, corner_id: int | None = None) -> Segment:
        """An arc of centre radius ``radius`` > 0 (m) turning ``turn_deg`` (deg, + left)."""
        if not radius > 0.0:
            raise ValueError(f"radius must be > 0 (the turn's sign gives the side), got {radius}")
        turn = math.radians(turn_deg)
        return cls("arc", radius * abs(turn), math.copysign(radius, turn), corner_id)

    @property
    def curvature(self) -> float:
        """Signed curvature (1/m), 0 on a straight."""
        return 0.0 if self.kind == "straight" else 1.0 / self.radius

    @property
    def turn(self) -> float:
        """Signed heading change over the segment (rad)."""
        return self.length * self.curvature

    def reversed(self) -> Segment:
        """The same piece of road driven the other way."""
        return Segment(self.kind, self.length, -self.radius, self.corner_id)


def solve_straights(
    corners: Sequence[Segment], straights: Sequence[float | None], total_length: float
) -> tuple[float, ...]:
    """Lengths of the straights that close a loop ``S0 C0 S1 C1 ...`` at ``total_length``.

    Args:
        corners: the arcs in driving order, starting heading +x after ``straights[0]``.
        straights: the straight before each corner (m); exactly three are ``None`` (unknown).
        total_length: the loop's centre-line length (m).

    The end position is linear in the straight lengths (their headings depend on the arcs only),
    so closure in x and y plus the total length is a 3x3 linear system.
    """
    if len(corners) != len(straights):
        raise ValueError("one straight before each corner expected")
    unknown = [i for i, length in enumerate(straights) if length is None]
    if len(unknown) != 3:
        raise ValueError(f"exactly 3 unknown straights expected, got {len(unknown)}")
    heading = 0.0
    rest = np.array([0.0, 0.0, total_length])
    columns = []
    for corner, length in zip(corners, straights, strict=True):
        direction = np.array([math.cos(heading), math.sin(heading), 1.0])
        if length is None:
            columns.append(direction)
        else:
            rest -= length * direction
        turned = heading + corner.turn
        rest -= (
            corner.radius * (math.sin(turned) - math.sin(heading)),
            corner.radius * (math.cos(heading) - math.cos(turned)),
            corner.length,
        )
        heading = turned
    solved = np.linalg.solve(np.column_stack(columns), rest)
    if np.any(solved <= 0.0):
        raise ValueError(f"no closing layout with positive straights: {solved}")
    lengths = list(straights)
    for i, value in zip(unknown, solved, strict=True):
        lengths[i] = float(value)
    return tuple(float(length) for length in lengths if length is not None)


def kart_segments() -> tuple[Segment, ...]:
    """The circuit's segments ``S0 C1 S1 C2 ... S5 C6`` (counter-clockwise sense)."""
    corners = [Segment.arc(radius, turn, cid) for cid, radius, turn in KART_CORNERS]
    straights = solve_straights(corners, KART_STRAIGHTS, TRACK_LENGTH)
    segments: list[Segment] = []
    for length, corner in zip(straights, corners, strict=True):
        segments += [Segment.straight(length), corner]
    return tuple(segments)


@dataclass(frozen=True)
class CornerZone:
    """A corner's arc and its friction zone, in the s of one driving direction (m).

    ``zone_start`` may be negative and ``zone_end`` may exceed the track length where the zone
    wraps past s = 0; membership is ``(s - zone_start) mod L < zone_end - zone_start``.
    """

    corner_id: int
    arc_start: float
    arc_end: float
    zone_start: float
    zone_end: float
    radius: float
    turn: float


@dataclass(frozen=True)
class FrictionProfile:
    """Road friction: one coefficient per corner zone and one elsewhere.

    Attributes:
        corner_mu: friction in the zones of corners 1..6 (6 floats > 0).
        base_mu: friction everywhere else (> 0).
        name: the scenario it came from.
    """

    corner_mu: tuple[float, ...]
    base_mu: float
    name: str = "custom"

    def __post_init__(self) -> None:
        corner_mu = tuple(float(mu) for mu in self.corner_mu)
        if len(corner_mu) != N_CORNERS:
            raise ValueError(f"corner_mu: {N_CORNERS} values expected, got {len(corner_mu)}")
        for i, mu in enumerate(corner_mu):
            _check_mu(f"corner_mu[{i}]", mu)
        _check_mu("base_mu", self.base_mu)
        object.__setattr__(self, "corner_mu", corner_mu)
        object.__setattr__(self, "base_mu", float(self.base_mu))

    @property
    def is_uniform(self) -> bool:
        """Whether every zone has the base friction."""
        return all(mu == self.base_mu for mu in self.corner_mu)

    def zone_mu(self) -> FloatArray:
        """Friction indexed by zone id, shape (7,): ``[base_mu, mu_C1, ..., mu_C6]``."""
        return np.array((self.base_mu, *self.corner_mu))


def _check_mu(name: str, mu: float) -> None:
    if not (math.isfinite(mu) and mu > 0.0):
        raise ValueError(f"{name} must be finite and > 0, got {mu}")


_PRESETS: dict[str, tuple[tuple[float, ...], float]] = {
    "validation": ((0.95, 0.85, 0.75, 0.65, 0.55, 0.45), 0.8),
    "appendix": ((1.0, 0.95, 0.9, 0.85, 0.8, 0.75), 0.9),
}
SCENARIOS: tuple[str, ...] = ("validation", "appendix", "uniform", "custom")


def friction_profile(
    scenario: str = "validation",
    *,
    mu: float | None = None,
    corner_mu: Sequence[float] | None = None,
    base_mu: float | None = None,
) -> FrictionProfile:
    """A named friction scenario.

    Args:
        scenario: ``"validation"`` (paper: corners [0.95, 0.85, 0.75, 0.65, 0.55, 0.45], 0.8
            elsewhere), ``"appendix"`` ([1.0, 0.95, 0.9, 0.85, 0.8, 0.75], 0.9 elsewhere),
            ``"uniform"`` (``mu`` everywhere) or ``"custom"`` (``corner_mu`` and ``base_mu``).
        mu: the single coefficient of ``"uniform"``; not accepted by the others.
        corner_mu: 6 corner coefficients; overrides a preset's, required by ``"custom"``.
        base_mu: the coefficient off the corners; overrides a preset's, required by ``"custom"``.

    Raises:
        ValueError: unknown scenario, missing or misplaced keyword, ``corner_mu`` not of length 6,
            or a coefficient that is not finite and > 0.
    """
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown friction scenario {scenario!r}; valid: {', '.join(SCENARIOS)}")
    if scenario == "uniform":
        if mu is None:
            raise ValueError("scenario 'uniform' needs the keyword mu")
        if corner_mu is not None or base_mu is not None:
            raise ValueError("scenario 'uniform' takes mu only, not corner_mu or base_mu")
        _check_mu("mu", mu)
        return FrictionProfile((mu,) * N_CORNERS, mu, "uniform")
    if mu is not None:
        raise ValueError(f"mu is for scenario 'uniform'; {scenario!r} takes corner_mu/base_mu")
    if scenario == "custom":
        if corner_mu is None or base_mu is None:
            raise ValueError("scenario 'custom' needs both corner_mu and base_mu")
        return FrictionProfile(tuple(corner_mu), base_mu, "custom")
    preset_corners, preset_base = _PRESETS[scenario]
    overridden = corner_mu is not None or base_mu is not None
    return FrictionProfile(
        tuple(preset_corners if corner_mu is None else corner_mu),
        preset_base if base_mu is None else base_mu,
        f"{scenario}+custom" if overridden else scenario,
    )


class Track:
    """A closed circuit of constant width built from segments.

    Args:
        segments: the centre line in driving order; it must close on itself.
        width: track width (m).
        start_pose: ``(x, y, heading)`` (m, m, rad) where s = 0.
        direction: ``"ccw"`` for the layout's own sense, ``"cw"`` for it driven in reverse (a label;
            :meth:`reversed` builds the reversed geometry).

    Attributes:
        segments, width, half_width, direction, length (m).
        poses: start pose of each segment plus the end pose, shape (n_segments + 1, 3); headings
            are accumulated, not wrapped, so the end heading is the start heading + total turn.
        segment_start: s at each segment's start, shape (n_segments,).
        corner_zones: one :class:`CornerZone` per corner, ordered by corner id.
    """

    def __init__(
        self,
        segments: Sequence[Segment],
        width: float = TRACK_WIDTH,
        start_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
        direction: Direction = "ccw",
    ) -> None:
        if not (math.isfinite(width) and width > 0.0):
            raise ValueError(f"width must be finite and > 0, got {width}")
        self.segments = tuple(segments)
        self.width = float(width)
        self.half_width = 0.5 * self.width
        self.direction: Direction = direction
        lengths = np.array([seg.length for seg in self.segments])
        self.length = float(lengths.sum())
        self.segment_start = np.concatenate(([0.0], np.cumsum(lengths)[:-1]))
        self._seg_length = lengths
        self._curvature = np.array([seg.curvature for seg in self.segments])
        self.poses = self._chain_poses(start_pose)
        self._check_closed()
        self._build_candidates()
        self.corner_zones = self._build_zones()
        self._cost_maps: dict[tuple[float, float], CostMap] = {}

    def _chain_poses(self, start_pose: tuple[float, float, float]) -> FloatArray:
        poses = np.empty((len(self.segments) + 1, 3))
        poses[0] = start_pose
        for i, seg in enumerate(self.segments):
            x, y, h = poses[i]
            turned = h + seg.turn
            if seg.kind == "straight":
                poses[i + 1] = (x + seg.length * math.cos(h), y + seg.length * math.sin(h), h)
            else:
                poses[i + 1] = (
                    x + seg.radius * (math.sin(turned) - math.sin(h)),
                    y - seg.radius * (math.cos(turned) - math.cos(h)),
                    turned,
                )
        return poses

    def _check_closed(self) -> None:
        gap = math.hypot(*(self.poses[-1, :2] - self.poses[0, :2]))
        turns = (self.poses[-1, 2] - self.poses[0, 2]) / _TWO_PI
        if gap > 1e-6 or abs(abs(turns) - 1.0) > 1e-9:
            raise ValueError(f"segments do not close a loop: gap {gap:.3g} m, {turns:.6f} turns")

    def _build_candidates(self) -> None:
        # Per-segment constants of the closed-form nearest point. Arcs: centre, |R|, turn sign and
        # the polar angle of the start point about the centre (zeros on straights).
        x0, y0, h0 = self.poses[:-1].T
        k = self._curvature
        arc = k != 0.0
        radius = np.divide(1.0, k, out=np.zeros_like(k), where=arc)
        self._is_arc = arc
        self._start_xy = (x0, y0)
        self._heading0 = h0
        self._dir = (np.cos(h0), np.sin(h0))
        self._centre = (x0 - radius * np.sin(h0), y0 + radius * np.cos(h0))
        self._abs_r = np.abs(radius)
        self._sign = np.sign(radius)
        self._phi0 = h0 - self._sign * 0.5 * math.pi
        self._straight_idx = np.flatnonzero(~arc)
        self._arc_idx = np.flatnonzero(arc)

    def _build_zones(self) -> tuple[CornerZone, ...]:
        zones = []
        for i, seg in enumerate(self.segments):
            if seg.corner_id is None:
                continue
            start = float(self.segment_start[i])
            end = start + seg.length
            zones.append(
                CornerZone(
                    seg.corner_id,
                    start,
                    end,
                    start - ZONE_RUN_IN,
                    end + ZONE_RUN_IN,
                    abs(seg.radius),
                    seg.turn,
                )
            )
        zones.sort(key=lambda zone: zone.corner_id)
        ids = [zone.corner_id for zone in zones]
        if ids != list(range(1, N_CORNERS + 1)):
            raise ValueError(f"corners 1..{N_CORNERS} expected once each, got {ids}")
        self._zone_start = np.array([zone.zone_start for zone in zones])
        self._zone_span = np.array([zone.zone_end - zone.zone_start for zone in zones])
        self._zone_id = np.array(ids)
        probe = np.linspace(0.0, self.length, int(self.length * 4), endpoint=False)
        if np.any(self._zone_mask(probe).sum(axis=-1) > 1):
            raise ValueError("corner friction zones overlap; shorten ZONE_RUN_IN")
        return tuple(zones)

    @property
    def start_pose(self) -> tuple[float, float, float]:
        """``(x, y, heading)`` at s = 0 (m, m, rad in [-pi, pi))."""
        x, y, h = self.poses[0]
        return float(x), float(y), float(wrap_angle(h))

    def reversed(self) -> Track:
        """The same circuit driven the other way, from the same start line.

        Its s runs the other way (s_reversed = L - s), lateral offsets change sign, headings turn by
        pi; corners keep their ids and friction zones cover the same road. The cost-map cache is
        shared, as the map is the same ground.
        """
        x, y, h = self.poses[0]
        twin = Track(
            [seg.reversed() for seg in reversed(self.segments)],
            self.width,
            (float(x), float(y), float(wrap_angle(h + math.pi))),
            "cw" if self.direction == "ccw" else "ccw",
        )
        twin._cost_maps = self._cost_maps
        return twin

    def centerline(self, s: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Centre line at arc length ``s`` (m, any shape, taken modulo the length).

        Returns:
            ``(x, y, heading, curvature)``, each of the shape of ``s``: m, m, rad in [-pi, pi),
            1/m (+ left).
        """
        s = np.mod(np.asarray(s, dtype=np.float64), self.length)
        i = np.clip(np.searchsorted(self.segment_start, s, side="right") - 1, 0, None)
        t = s - self.segment_start[i]
        x0, y0, h0 = self.poses[i, 0], self.poses[i, 1], self.poses[i, 2]
        k = self._curvature[i]
        h = h0 + k * t
        arc = k != 0.0
        radius = np.divide(1.0, k, out=np.zeros_like(k), where=arc)
        x = np.where(arc, x0 + radius * (np.sin(h) - np.sin(h0)), x0 + t * np.cos(h0))
        y = np.where(arc, y0 - radius * (np.cos(h) - np.cos(h0)), y0 + t * np.sin(h0))
        return x, y, wrap_angle(h), k

    def to_xy(self, s: ArrayLike, lateral: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """World position (m) of the point ``lateral`` m left of the centre line at ``s`` (m)."""
        x, y, h, _ = self.centerline(s)
        lateral = np.asarray(lateral, dtype=np.float64)
        return x - lateral * np.sin(h), y + lateral * np.cos(h)

    def project(
        self,
        x: ArrayLike,
        y: ArrayLike,
        s_hint: ArrayLike | None = None,
        hint_window: float = 50.0,
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Nearest point of the centre line to world points.

        Exact: the nearest point on each straight and each arc (clamped to its angular range) in
        closed form, then the nearest of those. Within the track (|lateral| <= half width) the
        result is unique and continuous, since every radius exceeds the half width and legs more
        than 60 m apart along s are more than 17 m apart.

        Args:
            x, y: world position (m), broadcastable shapes.
            s_hint: optional s (m, broadcastable) near the expected answer, e.g. last step's. Only
                centre-line points within ``hint_window`` m of it along the loop are candidates,
                so a point far off the track cannot jump to another leg.
            hint_window: half width of that window (m); with the hint, 2 * hint_window plus the
                longest segment must stay below the track length.

        Returns:
            ``(s, lateral, heading)`` of the broadcast shape: s in [0, L) (m), signed lateral
            offset (m, + left of the driving direction), centre-line heading (rad, [-pi, pi)).
        """
        s, lateral, heading, _ = self._nearest(x, y, s_hint, hint_window)
        return s, lateral, heading

    def off_track(
        self,
        x: ArrayLike,
        y: ArrayLike,
        s_hint: ArrayLike | None = None,
        hint_window: float = 50.0,
    ) -> NDArray[np.bool_]:
        """The exact rule for leaving the track: the point (the car's centre) lies more than half a
        width from the centre line. Boolean, broadcast shape; arguments as :meth:`project`."""
        _, _, _, distance = self._nearest(x, y, s_hint, hint_window)
        return distance > self.half_width

    def _nearest(
        self, x: ArrayLike, y: ArrayLike, s_hint: ArrayLike | None, hint_window: float
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        arrays = [np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)]
        if s_hint is not None:
            # The window clipped to a segment must be one interval: it may not reach round the
            # loop back into the segment it started in.
            if not 0.0 <= 2.0 * hint_window < self.length - self._seg_length.max():
                raise ValueError(f"hint_window {hint_window} m is negative or too wide")
            arrays.append(np.asarray(s_hint, dtype=np.float64))
        shape = np.broadcast_shapes(*(a.shape for a in arrays))
        arrays = [np.broadcast_to(a, shape).ravel() for a in arrays]
        out = np.empty((4, arrays[0].size))
        for lo in range(0, arrays[0].size, _CHUNK):
            chunk = [a[lo : lo + _CHUNK] for a in arrays]
            hint = chunk[2] if s_hint is not None else None
            out[:, lo : lo + _CHUNK] = self._nearest_flat(chunk[0], chunk[1], hint, hint_window)
        s, lateral, heading, distance = out.reshape((4, *shape))
        return s, lateral, heading, distance

    def _window(
        self, s_hint: FloatArray | None, hint_window: float
    ) -> tuple[FloatArray, FloatArray]:
        """Admissible stretch ``[lo, hi]`` (m from each segment's start) per point and segment,
        shape (points or 1, segments); ``lo > hi`` where the hint window misses the segment."""
        if s_hint is None:
            return np.zeros((1, self._seg_length.size)), self._seg_length[None, :]
        width = 2.0 * hint_window
        begin = np.mod(s_hint[:, None] - hint_window - self.segment_start, self.length)
        inside = begin <= self._seg_length
        # A window beginning past the segment's end (mod L) started before the segment.
        end = np.where(inside, begin, begin - self.length) + width
        return np.where(inside, begin, 0.0), np.minimum(end, self._seg_length)

    def _straight_foot(
        self, qx: FloatArray, qy: FloatArray, seg: IntArray, lo: FloatArray, hi: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Nearest point of straights ``seg`` between ``lo`` and ``hi`` m from their starts:
        ``(distance along, x, y, heading)``, broadcast over the arguments."""
        c, sn = self._dir[0][seg], self._dir[1][seg]
        x0, y0 = self._start_xy[0][seg], self._start_xy[1][seg]
        t = np.clip((qx - x0) * c + (qy - y0) * sn, lo, hi)
        return t, x0 + t * c, y0 + t * sn, np.broadcast_to(self._heading0[seg], t.shape)

    def _arc_angle(
        self, qx: FloatArray, qy: FloatArray, seg: IntArray, lo: FloatArray, hi: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Angle travelled along arcs ``seg`` to the query's polar angle, free and clamped to the
        stretch ``[lo, hi]`` (m from their starts), and the query's distance from the centres."""
        r, sign = self._abs_r[seg], self._sign[seg]
        vx, vy = qx - self._centre[0][seg], qy - self._centre[1][seg]
        u_lo, u_hi = lo / r, hi / r
        # Taken in the turn that puts the gap outside the stretch at its middle, so clamping picks
        # the nearer end.
        gap_middle = 0.5 * (u_lo + u_hi) - math.pi
        polar = sign * (np.arctan2(vy, vx) - self._phi0[seg])
        free = np.mod(polar - gap_middle, _TWO_PI) + gap_middle
        return free, np.clip(free, u_lo, u_hi), np.hypot(vx, vy)

    def _arc_foot(
        self, qx: FloatArray, qy: FloatArray, seg: IntArray, lo: FloatArray, hi: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """As :meth:`_straight_foot` for arcs ``seg``."""
        r, sign = self._abs_r[seg], self._sign[seg]
        _, u, _ = self._arc_angle(qx, qy, seg, lo, hi)
        phi = self._phi0[seg] + sign * u
        x = self._centre[0][seg] + r * np.cos(phi)
        y = self._centre[1][seg] + r * np.sin(phi)
        return r * u, x, y, phi + sign * 0.5 * math.pi

    def _segment_d2(
        self, qx: FloatArray, qy: FloatArray, lo: FloatArray, hi: FloatArray
    ) -> FloatArray:
        """Squared distance (m^2) from points ``qx, qy`` (n,) to every segment's stretch
        ``[lo, hi]`` (from :meth:`_window`), shape (n, segments)."""
        d2 = np.empty((qx.size, len(self.segments)))
        px, py = qx[:, None], qy[:, None]
        st = self._straight_idx
        _, fx, fy, _ = self._straight_foot(px, py, st, lo[:, st], hi[:, st])
        d2[:, st] = (px - fx) ** 2 + (py - fy) ** 2
        ar = self._arc_idx
        free, u, rho = self._arc_angle(px, py, ar, lo[:, ar], hi[:, ar])
        # Law of cosines about the centre, in the form without cancellation near the arc.
        r = self._abs_r[ar]
        d2[:, ar] = (rho - r) ** 2 + 4.0 * rho * r * np.sin(0.5 * (free - u)) ** 2
        return d2

    def _nearest_flat(
        self, qx: FloatArray, qy: FloatArray, s_hint: FloatArray | None, hint_window: float
    ) -> FloatArray:
        # Stage 1: squared distance to every segment. Stage 2: the foot point, lateral offset and
        # heading on the nearest segment only.
        lo, hi = self._window(s_hint, hint_window)
        d2 = self._segment_d2(qx, qy, lo, hi)
        if s_hint is not None:
            d2[lo > hi] = np.inf
        best = np.argmin(d2, axis=1)
        rows = np.arange(qx.size)
        distance = np.sqrt(d2[rows, best])
        row = rows if s_hint is not None else np.zeros_like(rows)
        lo, hi = lo[row, best], hi[row, best]
        along, fx, fy, heading = np.empty((4, qx.size))
        for mask, foot in (
            (~self._is_arc[best], self._straight_foot),
            (self._is_arc[best], self._arc_foot),
        ):
            pieces = foot(qx[mask], qy[mask], best[mask], lo[mask], hi[mask])
            along[mask], fx[mask], fy[mask], heading[mask] = pieces
        lateral = np.cos(heading) * (qy - fy) - np.sin(heading) * (qx - fx)
        s = np.mod(self.segment_start[best] + along, self.length)
        return np.stack((s, lateral, wrap_angle(heading), distance))

    def distance(self, x: ArrayLike, y: ArrayLike) -> FloatArray:
        """Distance (m) from world points (m, broadcastable) to the centre line; broadcast shape.

        The distance part of :meth:`project` alone, about twice as fast.
        """
        x, y = np.broadcast_arrays(np.asarray(x, np.float64), np.asarray(y, np.float64))
        qx, qy = x.ravel(), y.ravel()
        lo, hi = self._window(None, 0.0)
        out = np.empty(qx.size)
        for start in range(0, qx.size, _CHUNK):
            part = slice(start, start + _CHUNK)
            out[part] = self._segment_d2(qx[part], qy[part], lo, hi).min(axis=1)
        return np.sqrt(out).reshape(x.shape)

    def zone_at(self, s: ArrayLike) -> IntArray:
        """Friction zone at ``s`` (m, any shape): the corner id 1..6, or 0 off the corners."""
        return self._zone_mask(np.asarray(s, dtype=np.float64)) @ self._zone_id

    def _zone_mask(self, s: FloatArray) -> NDArray[np.bool_]:
        return np.mod(s[..., None] - self._zone_start, self.length) < self._zone_span

    def mu_at(self, s: ArrayLike, friction: FrictionProfile) -> FloatArray:
        """Road friction at ``s`` (m, any shape) under ``friction``; same shape."""
        return friction.zone_mu()[self.zone_at(s)]

    def mu_at_xy(
        self,
        x: ArrayLike,
        y: ArrayLike,
        friction: FrictionProfile,
        s_hint: ArrayLike | None = None,
    ) -> FloatArray:
        """Road friction at world points (m), through :meth:`project`; broadcast shape."""
        s, _, _ = self.project(x, y, s_hint)
        return self.mu_at(s, friction)

    def cost_map(self, resolution: float = 0.25, margin: float = 10.0) -> CostMap:
        """The map M as a signed-distance grid (built once per resolution and margin, cached).

        The grid covers the track plus ``margin`` m on every side; see :class:`CostMap`.
        """
        key = (float(resolution), float(margin))
        if key not in self._cost_maps:
            self._cost_maps[key] = self._build_cost_map(*key)
        return self._cost_maps[key]

    def _build_cost_map(self, resolution: float, margin: float) -> CostMap:
        if not (resolution > 0.0 and margin >= 0.0):
            raise ValueError(f"need resolution > 0 and margin >= 0, got {resolution}, {margin}")
        x, y, _, _ = self.centerline(np.arange(0.0, self.length, 0.1))
        pad = self.half_width + margin
        x_lo = math.floor((x.min() - pad) / resolution) * resolution
        y_lo = math.floor((y.min() - pad) / resolution) * resolution
        nx = math.ceil((x.max() + pad - x_lo) / resolution) + 1
        ny = math.ceil((y.max() + pad - y_lo) / resolution) + 1
        gx = x_lo + resolution * np.arange(nx)
        gy = y_lo + resolution * np.arange(ny)
        # The track is the centre line dilated by the half width, so the distance to it (outside)
        # or to its edges (inside) is the distance to the centre line minus the half width.
        sdf = self.distance(gx[None, :], gy[:, None]) - self.half_width
        sdf.setflags(write=False)  # shared through the cache
        return CostMap(sdf, (x_lo, y_lo), resolution)


@numba.njit(cache=True, inline="always")
def signed_distance_at(
    x: float, y: float, sdf: FloatArray, x0: float, y0: float, resolution: float
) -> float:
    """:meth:`CostMap.signed_distance` at one point (m): bilinear inside the grid, the nearest
    grid value plus the distance to it beyond, ``+inf`` for a non-finite position. Compiled, so
    numpy callers and the kart cost's CPU kernel share this one interpolation."""
    ny, nx = sdf.shape
    gx, gy = (x - x0) / resolution, (y - y0) / resolution
    # A NaN position becomes infinitely far off the grid, so it counts as off the track.
    gx = -np.inf if np.isnan(gx) else gx
    gy = -np.inf if np.isnan(gy) else gy
    cx, cy = min(max(gx, 0.0), nx - 1.0), min(max(gy, 0.0), ny - 1.0)
    i, j = min(math.floor(cx), nx - 2.0), min(math.floor(cy), ny - 2.0)
    fx, fy = cx - i, cy - j
    ii, jj = int(i), int(j)
    value = (1.0 - fy) * ((1.0 - fx) * sdf[jj, ii] + fx * sdf[jj, ii + 1]) + fy * (
        (1.0 - fx) * sdf[jj + 1, ii] + fx * sdf[jj + 1, ii + 1]
    )
    if gx == cx and gy == cy:  # inside the grid: hypot(0, 0) = 0, a libm call saved
        return value
    return value + resolution * math.hypot(gx - cx, gy - cy)


@numba.njit(cache=True)
def _signed_distances(
    x: FloatArray,
    y: FloatArray,
    out: FloatArray,
    sdf: FloatArray,
    x0: float,
    y0: float,
    resolution: float,
) -> None:
    for n in range(x.shape[0]):
        out[n] = signed_distance_at(x[n], y[n], sdf, x0, y0, resolution)


@dataclass(frozen=True, eq=False)
class CostMap:
    """The map M (1 outside the track, 0 inside) from a signed-distance grid.

    Attributes:
        sdf: signed distance to the nearest track edge (m), negative inside, shape (ny, nx);
            ``sdf[j, i]`` belongs to the point ``(origin[0] + i * resolution,
            origin[1] + j * resolution)``.
        origin: world position of ``sdf[0, 0]`` (m).
        resolution: grid spacing (m).
        open_area: no boundaries at all (the :class:`Skidpad`): the distance is -inf everywhere.

    Between grid points the distance is interpolated bilinearly; beyond the grid it is the value
    at the nearest grid point plus the distance to it, so it stays positive (off the track), and a
    non-finite position is infinitely far. M = 1 where the interpolated distance is > 0.
    """

    sdf: FloatArray
    origin: tuple[float, float]
    resolution: float
    open_area: bool = False

    def signed_distance(self, x: ArrayLike, y: ArrayLike) -> FloatArray:
        """Interpolated signed distance (m) at world points (m); broadcast shape."""
        x, y = np.broadcast_arrays(np.asarray(x, np.float64), np.asarray(y, np.float64))
        if self.open_area:
            return np.full(x.shape, -np.inf)
        out = np.empty(x.shape)
        _signed_distances(
            x.ravel(), y.ravel(), out.reshape(-1), self.sdf, *self.origin, self.resolution
        )
        return out

    def lookup(self, x: ArrayLike, y: ArrayLike) -> FloatArray:
        """M at world points (m): 1.0 outside the track, 0.0 inside; broadcast shape."""
        return (self.signed_distance(x, y) > 0.0).astype(np.float64)

    def to_torch(
        self, device: torch.device | str | None = None, dtype: torch.dtype | None = None
    ) -> TorchCostMap:
        """A batched torch copy on ``device`` in ``dtype`` (default float32)."""
        import torch

        return TorchCostMap(
            torch.tensor(self.sdf, dtype=dtype or torch.float32, device=device),
            self.origin,
            self.resolution,
            self.open_area,
        )


class TorchCostMap:
    """:class:`CostMap` on a torch device: the same interpolation in pure tensor ops.

    Inputs of any shape (broadcast together) are cast to the map's dtype and must be on its device.
    """

    def __init__(
        self,
        sdf: torch.Tensor,
        origin: tuple[float, float],
        resolution: float,
        open_area: bool = False,
    ) -> None:
        self.sdf = sdf
        self.origin = (float(origin[0]), float(origin[1]))
        self.resolution = float(resolution)
        self.open_area = open_area
        self._flat = sdf.reshape(-1)

    @property
    def device(self) -> torch.device:
        """Where the grid lives."""
        return self.sdf.device

    @property
    def dtype(self) -> torch.dtype:
        """The grid's (and the results') dtype."""
        return self.sdf.dtype

    def signed_distance(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Interpolated signed distance (m, negative inside) at world points (m)."""
        import torch

        x, y = torch.broadcast_tensors(x.to(self.dtype), y.to(self.dtype))
        if self.open_area:
            return torch.full_like(x, -math.inf)
        ny, nx = self.sdf.shape
        gx, gy = (
            torch.nan_to_num(
                (v - o) / self.resolution, nan=-math.inf, posinf=math.inf, neginf=-math.inf
            )
            for v, o in ((x, self.origin[0]), (y, self.origin[1]))
        )
        cx, cy = gx.clamp(0.0, nx - 1), gy.clamp(0.0, ny - 1)
        i = cx.floor().clamp(max=nx - 2)
        j = cy.floor().clamp(max=ny - 2)
        fx, fy = cx - i, cy - j
        k = j.long() * nx + i.long()
        flat = self._flat
        value = (1.0 - fy) * ((1.0 - fx) * flat[k] + fx * flat[k + 1]) + fy * (
            (1.0 - fx) * flat[k + nx] + fx * flat[k + nx + 1]
        )
        return value + self.resolution * torch.hypot(gx - cx, gy - cy)

    def lookup(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """M at world points (m): 1.0 outside the track, 0.0 inside, in the map's dtype."""
        return (self.signed_distance(x, y) > 0.0).to(self.dtype)


@dataclass(frozen=True)
class CostMapError:
    """Classification error of a cost map against the exact rule, on points near the edges.

    Attributes:
        n_points: points tested; band: they lie within ``band`` m of an edge (m).
        misclassified: count where M disagrees with ``|lateral| > half width``; fraction of all.
        max_edge_distance: largest distance to the edge of a misclassified point (m), 0 if none.
    """

    n_points: int
    band: float
    misclassified: int
    fraction: float
    max_edge_distance: float


def cost_map_error(
    track: Track,
    cost_map: CostMap | None = None,
    n_points: int = 200_000,
    band: float = 1.0,
    seed: int = 0,
) -> CostMapError:
    """Measure ``cost_map`` (default: the track's default map) against the exact projection on
    points at uniform s and lateral offset within ``band`` m of either edge."""
    cmap = track.cost_map() if cost_map is None else cost_map
    rng = np.random.default_rng(seed)
    s = rng.uniform(0.0, track.length, n_points)
    side = rng.choice((-1.0, 1.0), n_points)
    lateral = side * (track.half_width + rng.uniform(-band, band, n_points))
    x, y = track.to_xy(s, lateral)
    _, exact_lateral, _ = track.project(x, y)
    edge_distance = np.abs(exact_lateral) - track.half_width
    wrong = cmap.lookup(x, y) != (edge_distance > 0.0)
    count = int(wrong.sum())
    return CostMapError(
        n_points,
        band,
        count,
        count / n_points,
        float(np.abs(edge_distance[wrong]).max()) if count else 0.0,
    )


@dataclass(frozen=True)
class CornerDifficulty:
    """One row of the difficulty check (section 1 of the KartTrack issue).

    Attributes:
        corner_id; radius: centre radius (m); turn_deg: signed turn (deg, + left).
        line_radius: radius of the widest line, tangent to the outer edge before and after the
            corner and touching the inner edge at the apex (m).
        mu: the corner zone's friction; v_max: grip-limited speed sqrt(mu g R_line) (m/s).
        v_ref: reference speed (m/s); needs_braking: ``v_max < v_ref``.
    """

    corner_id: int
    radius: float
    turn_deg: float
    line_radius: float
    mu: float
    v_max: float
    v_ref: float
    needs_braking: bool


def widest_line_radius(radius: float, half_width: float, turn: float) -> float:
    """R - b + 2 b / (1 - cos(theta / 2)) for centre radius R, half width b, turn theta (rad)."""
    return radius - half_width + 2.0 * half_width / (1.0 - math.cos(0.5 * abs(turn)))


def difficulty_table(
    track: Track,
    friction: FrictionProfile,
    v_ref: float = 40.0 / 3.6,
    g: float = 9.81,
) -> tuple[CornerDifficulty, ...]:
    """Per corner (by id) the widest line's grip-limited speed and whether ``v_ref`` (m/s) must be
    shed; ``g`` in m/s^2."""
    rows = []
    for zone in track.corner_zones:
        line = widest_line_radius(zone.radius, track.half_width, zone.turn)
        mu = friction.corner_mu[zone.corner_id - 1]
        v_max = math.sqrt(mu * g * line)
        rows.append(
            CornerDifficulty(
                zone.corner_id,
                zone.radius,
                math.degrees(zone.turn),
                line,
                mu,
                v_max,
                v_ref,
                v_max < v_ref,
            )
        )
    return tuple(rows)


def format_difficulty_table(rows: Sequence[CornerDifficulty]) -> str:
    """The difficulty check as a markdown table."""
    lines = [
        "| corner | R m | turn ° | widest-line R m | μ | v_max m/s | v_max km/h | braking |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        lines.append(
            f"| C{row.corner_id} | {row.radius:g} | {row.turn_deg:+.0f} | {row.line_radius:.1f} "
            f"| {row.mu:.2f} | {row.v_max:.1f} | {row.v_max * 3.6:.1f} "
            f"| {'yes' if row.needs_braking else 'no'} |"
        )
    return "\n".join(lines)


class Skidpad:
    """A flat open area with no boundaries and one friction, for sliding manoeuvres.

    It mirrors :class:`Track`'s interface so the same env code runs on it: s is the world x and
    the lateral offset the world y (the "centre line" is the x axis, driven towards +x), the
    length and width are infinite, nothing is off the track, and the cost map is 0 everywhere.
    """

    length = math.inf
    width = math.inf
    half_width = math.inf
    direction: Direction = "ccw"
    corner_zones: tuple[CornerZone, ...] = ()

    @property
    def start_pose(self) -> tuple[float, float, float]:
        """``(0, 0, 0)``: the origin, heading +x."""
        return 0.0, 0.0, 0.0

    def reversed(self) -> Skidpad:
        """An open area has no driving direction: itself."""
        return self

    def centerline(self, s: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """The x axis: ``(s, 0, 0, 0)`` of the shape of ``s``."""
        s = np.asarray(s, dtype=np.float64)
        zero = np.zeros_like(s)
        return s.copy(), zero, zero.copy(), zero.copy()

    def to_xy(self, s: ArrayLike, lateral: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """``(s, lateral)`` as world ``(x, y)``."""
        s, lateral = np.broadcast_arrays(np.asarray(s, np.float64), np.asarray(lateral, np.float64))
        return s.copy(), lateral.copy()

    def project(
        self,
        x: ArrayLike,
        y: ArrayLike,
        s_hint: ArrayLike | None = None,
        hint_window: float = 50.0,
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(s, lateral, heading) = (x, y, 0)``; the hint is irrelevant on open ground."""
        x, y = np.broadcast_arrays(np.asarray(x, np.float64), np.asarray(y, np.float64))
        return x.copy(), y.copy(), np.zeros(x.shape)

    def off_track(
        self,
        x: ArrayLike,
        y: ArrayLike,
        s_hint: ArrayLike | None = None,
        hint_window: float = 50.0,
    ) -> NDArray[np.bool_]:
        """Never: all ``False``, broadcast shape."""
        return np.zeros(np.broadcast_shapes(np.shape(x), np.shape(y)), dtype=bool)

    def distance(self, x: ArrayLike, y: ArrayLike) -> FloatArray:
        """Distance (m) to the x axis, ``|y|``, of the broadcast shape."""
        return np.abs(np.broadcast_arrays(np.asarray(x, np.float64), np.asarray(y, np.float64))[1])

    def zone_at(self, s: ArrayLike) -> IntArray:
        """No corner zones: 0 everywhere."""
        return np.zeros(np.shape(s), dtype=np.int64)

    def mu_at(self, s: ArrayLike, friction: FrictionProfile) -> FloatArray:
        """``friction.base_mu`` everywhere; ``friction`` must be uniform (there are no corners to
        give the corner values to, so a cornered profile here is a mistake)."""
        if not friction.is_uniform:
            raise ValueError(
                f"a Skidpad has one friction; got profile {friction.name!r} with corner values, "
                "use friction_profile('uniform', mu=...)"
            )
        return np.full(np.shape(s), friction.base_mu)

    def mu_at_xy(
        self,
        x: ArrayLike,
        y: ArrayLike,
        friction: FrictionProfile,
        s_hint: ArrayLike | None = None,
    ) -> FloatArray:
        """As :meth:`mu_at`, of the broadcast shape of ``x, y``."""
        return self.mu_at(np.broadcast_arrays(np.asarray(x), np.asarray(y))[0], friction)

    def cost_map(self, resolution: float = 0.25, margin: float = 10.0) -> CostMap:
        """M = 0 everywhere (an open-area :class:`CostMap`)."""
        return CostMap(np.full((2, 2), -np.inf), (0.0, 0.0), resolution, open_area=True)


Course: TypeAlias = Track | Skidpad
"""Anything the kart env can drive on."""


def make_track(direction: Direction = "ccw") -> Track:
    """The 1016 m kart circuit in ``direction`` (``"ccw"``: the layout's sense, start at the
    origin heading +x; ``"cw"``: driven in reverse from the same start line, heading -x).

    Cached, so envs share one instance per direction and one set of cost maps.
    """
    if direction not in ("ccw", "cw"):
        raise ValueError(f"direction must be 'ccw' or 'cw', got {direction!r}")
    return _cached_track(direction)


@functools.cache
def _cached_track(direction: Direction) -> Track:
    if direction == "cw":
        return _cached_track("ccw").reversed()
    return Track(kart_segments(), TRACK_WIDTH)


def plot_track(
    ax: Axes,
    track: Track,
    friction: FrictionProfile | None = None,
    *,
    cmap: str = "viridis",
    mu_range: tuple[float, float] = (0.4, 1.0),
    labels: bool = True,
    start: bool = True,
) -> ScalarMappable:
    """Draw ``track`` on matplotlib axes: the surface coloured by friction (default: the
    validation scenario), the edges, corner labels C1..C6 and the start line with the driving
    direction. Returns the colour mapping, for ``fig.colorbar``."""
    import matplotlib as mpl

    friction = friction_profile("validation") if friction is None else friction
    norm = mpl.colors.Normalize(*mu_range)
    colormap = mpl.colormaps[cmap]
    s = np.linspace(0.0, track.length, int(track.length / 0.5) + 1)
    zone_id = track.zone_at(0.5 * (s[:-1] + s[1:]))
    mu = friction.zone_mu()[zone_id]
    left = np.column_stack(track.to_xy(s, track.half_width))
    right = np.column_stack(track.to_xy(s, -track.half_width))
    # One patch per stretch of one zone (not of one mu, so equal neighbours stay distinct).
    cuts = np.concatenate(([0], np.flatnonzero(np.diff(zone_id)) + 1, [zone_id.size]))
    for a, b in itertools.pairwise(cuts):
        patch = np.concatenate((left[a : b + 1], right[a : b + 1][::-1]))
        ax.fill(*patch.T, color=colormap(norm(mu[a])), linewidth=0)
    for edge in (left, right):
        ax.plot(*edge.T, color="black", linewidth=0.8)
    if labels:
        for zone in track.corner_zones:
            mid = 0.5 * (zone.arc_start + zone.arc_end)
            # Outside the turn, clear of the edge.
            x, y = track.to_xy(mid, -math.copysign(track.half_width + 10.0, zone.turn))
            ax.text(float(x), float(y), f"C{zone.corner_id}", ha="center", va="center")
    if start:
        x0, y0, h0 = track.start_pose
        across = np.array([-math.sin(h0), math.cos(h0)]) * track.half_width
        line = np.array([x0, y0]) + np.outer((-1.0, 1.0), across)
        ax.plot(*line.T, color="red", linewidth=2)
        tip = np.array([x0, y0]) + 20.0 * np.array([math.cos(h0), math.sin(h0)])
        ax.annotate(
            "", xy=tuple(tip), xytext=(x0, y0), arrowprops={"arrowstyle": "->", "color": "red"}
        )
        label = np.array([x0, y0]) - 2.5 * across
        ax.text(float(label[0]), float(label[1]), "start", color="red", ha="center", va="center")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    return mpl.cm.ScalarMappable(norm=norm, cmap=colormap)
