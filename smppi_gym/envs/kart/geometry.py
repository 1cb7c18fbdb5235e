"""The kart circuit packed into arrays, and the numba kernels that read it.

:class:`TrackGeometry` holds a course (:class:`Track` or :class:`Skidpad`) as a per-segment table;
:func:`project_point` is the exact closed-form projection of :meth:`Track.project` (with its hint
window), one point at a time, and :func:`curvature_at`, :func:`zone_at` and
:func:`features_into` give the look-ahead features of the ``"track"`` observation. The env core
(:mod:`smppi_gym.envs.kart.core`) and the reference driver call these.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np
from numpy.typing import NDArray

from smppi_gym.envs.kart.friction import FrictionProfile
from smppi_gym.envs.kart.layout import TRACK_LENGTH
from smppi_gym.envs.kart.skidpad import Course, Skidpad

FloatArray = NDArray[np.float64]

HINT_WINDOW = 50.0
"""Half width (m) of the s window the projection searches around the last step's s."""

_TWO_PI = 2.0 * math.pi
# Columns of the packed segment table (one row per segment).
_G_START, _G_LEN, _G_ARC, _G_X0, _G_Y0, _G_H0, _G_COS, _G_SIN = range(8)
_G_CX, _G_CY, _G_R, _G_SIGN, _G_PHI0, _G_K = range(8, 14)
_G_COLS = 14
G_CURVATURE = _G_K
"""Column of the segment table holding the curvature (1/m)."""

jit = numba.njit(cache=True)


@jit
def wrap_angle(angle: float) -> float:
    """``angle`` (rad) wrapped to ``[-pi, pi)``."""
    return (angle + math.pi) % _TWO_PI - math.pi


@jit
def _closest_on_segment(
    g: FloatArray, i: int, x: float, y: float, lo: float, hi: float
) -> tuple[float, float, float, float, float]:
    """Nearest point of segment ``i`` of ``g`` within arc length ``[lo, hi]`` of its start:
    ``(squared distance, arc length along it, foot x, foot y, heading there)``."""
    if g[i, _G_ARC] == 0.0:
        c, sn = g[i, _G_COS], g[i, _G_SIN]
        x0, y0 = g[i, _G_X0], g[i, _G_Y0]
        along = min(max((x - x0) * c + (y - y0) * sn, lo), hi)
        fx, fy = x0 + along * c, y0 + along * sn
        return (x - fx) ** 2 + (y - fy) ** 2, along, fx, fy, g[i, _G_H0]
    r, sign = g[i, _G_R], g[i, _G_SIGN]
    vx, vy = x - g[i, _G_CX], y - g[i, _G_CY]
    u_lo, u_hi = lo / r, hi / r
    gap_middle = 0.5 * (u_lo + u_hi) - math.pi
    polar = sign * (math.atan2(vy, vx) - g[i, _G_PHI0])
    free = (polar - gap_middle) % _TWO_PI + gap_middle
    u = min(max(free, u_lo), u_hi)
    rho = math.hypot(vx, vy)
    # The law of cosines in this form stays accurate when the point is near the arc.
    d2 = (rho - r) ** 2 + 4.0 * rho * r * math.sin(0.5 * (free - u)) ** 2
    phi = g[i, _G_PHI0] + sign * u
    fx, fy = g[i, _G_CX] + r * math.cos(phi), g[i, _G_CY] + r * math.sin(phi)
    return d2, r * u, fx, fy, phi + sign * 0.5 * math.pi


@jit
def project_point(
    x: float, y: float, s_hint: float, use_hint: bool, window: float, g: FloatArray, length: float
) -> tuple[float, float, float, float]:
    """Nearest centre-line point of ``(x, y)``: ``(s, lateral, heading, distance)``.

    The same closed form as :meth:`Track.project` (and its hint window), for one point in numba;
    ``g`` is :attr:`TrackGeometry.table`. An empty table is the open area: ``(x, y, 0, |y|)``.
    """
    n = g.shape[0]
    if n == 0:
        return x, y, 0.0, abs(y)
    best = -1
    best_d2 = math.inf
    best_along = best_fx = best_fy = best_heading = 0.0
    for i in range(n):
        seg_len = g[i, _G_LEN]
        if use_hint:
            begin = (s_hint - window - g[i, _G_START]) % length
            inside = begin <= seg_len
            end = (begin if inside else begin - length) + 2.0 * window
            lo = begin if inside else 0.0
            hi = min(end, seg_len)
            if lo > hi:
                continue
        else:
            lo = 0.0
            hi = seg_len
        d2, along, fx, fy, heading = _closest_on_segment(g, i, x, y, lo, hi)
        if d2 < best_d2:
            best_d2, best = d2, i
            best_along, best_fx, best_fy, best_heading = along, fx, fy, heading
    lateral = math.cos(best_heading) * (y - best_fy) - math.sin(best_heading) * (x - best_fx)
    s = (g[best, _G_START] + best_along) % length
    return s, lateral, wrap_angle(best_heading), math.sqrt(best_d2)


@jit
def curvature_at(s: float, g: FloatArray, length: float) -> float:
    """Centre-line curvature (1/m) at ``s`` (m, taken mod the length); 0 on the open area."""
    n = g.shape[0]
    if n == 0:
        return 0.0
    s = s % length
    i = 0
    for j in range(1, n):
        if g[j, _G_START] <= s:
            i = j
    return g[i, _G_K]


@jit
def zone_at(s: float, zones: FloatArray, length: float) -> int:
    """Friction zone (corner id 1..6, 0 elsewhere) at ``s``; ``zones`` is (n, 2) start/span."""
    for j in range(zones.shape[0]):
        if (s - zones[j, 0]) % length < zones[j, 1]:
            return j + 1
    return 0


@jit
def features_into(
    s: float,
    g: FloatArray,
    zones: FloatArray,
    zone_mu: FloatArray,
    length: float,
    lookahead: FloatArray,
    out: FloatArray,
) -> None:
    """Curvature then friction at ``s + lookahead`` ``(m,)`` into ``out`` ``(2m,)``."""
    m = lookahead.shape[0]
    for j in range(m):
        sj = s + lookahead[j]
        out[j] = curvature_at(sj, g, length)
        out[m + j] = zone_mu[zone_at(sj, zones, length)]


@dataclass(frozen=True, eq=False)
class TrackGeometry:
    """A course (:class:`Track` or :class:`Skidpad`) packed into arrays for the numba kernels.

    Attributes:
        course: the course it was built from.
        table: ``(n_segments, 14)`` per-segment constants (empty for the open area).
        zones: ``(6, 2)`` friction-zone start and span (m; empty for the open area).
        zone_mu: ``(7,)`` friction by zone id ``[base, C1..C6]``.
        length: loop length (m); the open area uses 1016 m for lap counting and the table has
            no rows.
    """

    course: Course
    friction: FrictionProfile
    table: FloatArray = field(init=False)
    zones: FloatArray = field(init=False)
    zone_mu: FloatArray = field(init=False)
    length: float = field(init=False)

    def __post_init__(self) -> None:
        course = self.course
        if isinstance(course, Skidpad):
            table = np.empty((0, _G_COLS))
            zones = np.empty((0, 2))
            length = TRACK_LENGTH
        else:
            rows = []
            for i, seg in enumerate(course.segments):
                x0, y0, h0 = (float(v) for v in course.poses[i])
                k = seg.curvature
                radius = 1.0 / k if k != 0.0 else 0.0
                sign = math.copysign(1.0, radius) if k != 0.0 else 0.0
                rows.append(
                    [
                        float(course.segment_start[i]),
                        seg.length,
                        1.0 if k != 0.0 else 0.0,
                        x0,
                        y0,
                        h0,
                        math.cos(h0),
                        math.sin(h0),
                        x0 - radius * math.sin(h0),
                        y0 + radius * math.cos(h0),
                        abs(radius),
                        sign,
                        h0 - sign * 0.5 * math.pi,
                        k,
                    ]
                )
            table = np.array(rows, dtype=np.float64)
            zones = np.array(
                [[z.zone_start, z.zone_end - z.zone_start] for z in course.corner_zones]
            )
            length = course.length
        object.__setattr__(self, "table", np.ascontiguousarray(table))
        object.__setattr__(self, "zones", np.ascontiguousarray(zones, dtype=np.float64))
        object.__setattr__(self, "zone_mu", self.friction.zone_mu().astype(np.float64))
        object.__setattr__(self, "length", float(length))

    @property
    def open_area(self) -> bool:
        """Whether this is the boundless :class:`Skidpad`."""
        return self.table.shape[0] == 0

    def project(
        self, x: float, y: float, s_hint: float | None = None
    ) -> tuple[float, float, float, float]:
        """``(s, lateral, heading, distance)`` of one point; equals :meth:`Track.project` (and
        its distance) with ``hint_window = HINT_WINDOW``."""
        use = s_hint is not None
        hint = float(s_hint) if s_hint is not None else 0.0
        return project_point(float(x), float(y), hint, use, HINT_WINDOW, self.table, self.length)

    def curvature(self, s: float) -> float:
        """Centre-line curvature (1/m) at ``s``."""
        return curvature_at(float(s), self.table, self.length)

    def zone(self, s: float) -> int:
        """Friction zone id at ``s`` (0 off the corners)."""
        if self.open_area:
            return 0
        return zone_at(float(s), self.zones, self.length)

    def mu(self, s: float) -> float:
        """Road friction at ``s``."""
        return float(self.zone_mu[self.zone(s)])
