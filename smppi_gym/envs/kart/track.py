"""The kart circuit of KartTrack-v0 as geometry: projection, friction zones, cost map.

The circuit stands in for the KART 2000 track of Kim et al. (RA-L 2022, section V): 1016 m long,
8 m wide, four sharp hairpins and two moderate corners (the layout in docs/track.md). It is
pure data, a loop of straight and circular-arc :class:`~smppi_gym.envs.kart.layout.Segment` s
(:mod:`smppi_gym.envs.kart.layout`), so every quantity is exact:

- :meth:`Track.centerline` maps arc length ``s`` (m) to the centre line's pose and curvature;
- :meth:`Track.project` maps world ``(x, y)`` (m) to ``(s, lateral offset, heading)`` by the
  nearest point on every segment, computed in closed form;
- :meth:`Track.cost_map` is the paper's map M (1 outside the track, 0 inside) as a signed-distance
  grid with bilinear interpolation, for numpy and (through
  :meth:`~smppi_gym.envs.kart.cost_map.CostMap.to_torch`) batched torch;
- :meth:`Track.mu_at` is the road friction by position, one zone per corner, for the named
  scenarios of :func:`~smppi_gym.envs.kart.friction.friction_profile`.

Conventions: world frame x right, y up; headings in rad, counter-clockwise from +x, wrapped to
[-pi, pi); lateral offsets positive to the left of the driving direction; the signed distance is
negative inside the track and positive outside. ``Track.reversed()`` is the same circuit driven the
other way. :class:`~smppi_gym.envs.kart.skidpad.Skidpad` is a flat open area with the same
interface, for sliding manoeuvres.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import Any, TypeAlias

import numpy as np
from numpy.typing import ArrayLike, NDArray

from smppi_gym.envs.kart.cost_map import CostMap
from smppi_gym.envs.kart.friction import N_CORNERS, CornerZone, FrictionProfile
from smppi_gym.envs.kart.layout import TRACK_WIDTH, Direction, Segment, kart_segments

FloatArray: TypeAlias = NDArray[np.float64]
IntArray: TypeAlias = NDArray[np.int64]

ZONE_RUN_IN = 15.0
"""Straight (m) included on each side of a corner's arc in its friction zone.

Both sides, not only before the corner, so that the braking run-in lies on the corner's surface in
either driving direction while the zones stay physical patches of road. The shortest straight is
45 m, so 15 m leaves at least 15 m of base friction between two zones.
"""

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
