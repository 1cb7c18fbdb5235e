"""The highway-env ``rgb_array`` backend of KartTrack-v0 (optional: the ``bench`` extra).

Imported lazily by :meth:`KartTrackEnv.render <smppi_gym.envs.kart.env.KartTrackEnv.render>` only:
importing this module imports pygame and highway-env (~0.65 s; highway-env also imports
matplotlib.pyplot and pandas and registers its own gymnasium ids). ``SDL_VIDEODRIVER`` defaults to
``dummy`` first, and nothing here opens a window or calls ``pygame.init()``: everything is drawn
on off-screen surfaces.

The road is the track's segments as highway-env lanes (:func:`track_lanes`): a ``StraightLane`` per
straight piece and a ``CircularLane`` per arc piece of at most 90 degrees (highway-env's arcs of
180 degrees or more project wrongly), 8 m wide with continuous lines on both edges, cut also at
every friction-zone boundary so that each piece lies in one zone. Each piece's ground is filled
with its zone's friction colour (viridis over mu in [0.4, 1.0], the colours of
:func:`~smppi_gym.envs.kart.track_plot.plot_track`): our own polygon through ``lane.position`` at
the lane's edges, under the lanes. The edge lines are then drawn over it by ``LaneGraphics.display``
(the lane loop of ``RoadGraphics.display``, without its grey fill, which would cover the
shading), and the car by ``VehicleGraphics.display`` from a minimal vehicle-like object.

highway-env's screen y points down, so the lanes are built in the mirrored frame ``(x, -y)``:
the frame has world +y up, as the numpy backend's.
"""

from __future__ import annotations

import itertools
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import pygame
from highway_env.road.graphics import LaneGraphics, WorldSurface
from highway_env.road.lane import CircularLane, LineType, StraightLane
from highway_env.road.road import RoadNetwork
from highway_env.vehicle.graphics import VehicleGraphics

from smppi_gym.envs.kart.friction import FrictionProfile
from smppi_gym.envs.kart.render_numpy import frame_extent
from smppi_gym.envs.kart.skidpad import Course
from smppi_gym.envs.kart.track import Track
from smppi_gym.envs.kart.vehicle import VehicleParams

MAX_ARC = 0.5 * math.pi
"""Longest arc piece (rad) given to one ``CircularLane``."""
BACKGROUND = (100, 100, 100)
"""Off-road colour (highway-env's ``WorldSurface.GREY``)."""
CAR_COLOR = (20, 60, 200)
PATH_COLOR = (220, 30, 30)
START_COLOR = (255, 40, 40)
MU_RANGE = (0.4, 1.0)
OPEN_SPAN = 120.0
"""m, side of the window round the car on the open area."""


class _EdgeGraphics(LaneGraphics):
    """``LaneGraphics`` with a finer polyline (2 m pieces) and no short-piece gap at lane ends.

    highway-env skips a stroke shorter than half ``STRIPE_LENGTH``, which leaves gaps of up to
    1.5 m at each lane's ends on a continuous edge.
    """

    STRIPE_SPACING = 2.0
    STRIPE_LENGTH = 1.0e-3
    STRIPE_WIDTH = 0.6


@dataclass(frozen=True)
class LanePiece:
    """One lane of the road: its highway-env lane (mirrored frame), its s span and its zone."""

    lane: Any
    s_start: float
    length: float
    zone: int


def track_lanes(track: Track) -> list[LanePiece]:
    """The track as highway-env lanes in the mirrored frame ``(x, -y)``, in driving order.

    Cuts: segment ends, friction-zone boundaries and arcs into pieces of at most ``MAX_ARC``.
    ``lane.position(s - s_start, lateral)`` is the world point ``(x, -y)`` of
    ``track.to_xy(s, -lateral)`` (the mirror swaps left and right).
    """
    width = track.width
    lines = (LineType.CONTINUOUS, LineType.CONTINUOUS)
    bounds = []
    for zone in track.corner_zones:
        bounds += [zone.zone_start % track.length, zone.zone_end % track.length]
    pieces: list[LanePiece] = []
    for i, seg in enumerate(track.segments):
        s0 = float(track.segment_start[i])
        cuts = {0.0, seg.length}
        cuts.update(b - s0 for b in bounds if 1e-9 < b - s0 < seg.length - 1e-9)
        if seg.kind == "arc":
            n = math.ceil(abs(seg.turn) / MAX_ARC - 1e-9)
            cuts.update(seg.length * k / n for k in range(1, n))
        ordered = sorted(cuts)
        x0, y0, h0 = (float(v) for v in track.poses[i])
        for a, b in itertools.pairwise(ordered):
            zone_id = int(track.zone_at(s0 + 0.5 * (a + b)))
            if seg.kind == "straight":
                c, s = math.cos(h0), math.sin(h0)
                start = (x0 + a * c, -(y0 + a * s))
                end = (x0 + b * c, -(y0 + b * s))
                lane: Any = StraightLane(start, end, width=width, line_types=lines)
            else:
                sign = math.copysign(1.0, seg.radius)
                r = abs(seg.radius)
                cx, cy = x0 - seg.radius * math.sin(h0), y0 + seg.radius * math.cos(h0)
                phi0 = h0 - sign * 0.5 * math.pi
                # World polar angle phi0 + sign * t / r; mirrored: its negative.
                lane = CircularLane(
                    (cx, -cy),
                    r,
                    -(phi0 + sign * a / r),
                    -(phi0 + sign * b / r),
                    clockwise=sign < 0.0,
                    width=width,
                    line_types=lines,
                )
            pieces.append(LanePiece(lane, s0 + a, b - a, zone_id))
    return pieces


def _mu_colors(friction: FrictionProfile) -> list[tuple[int, int, int]]:
    import matplotlib as mpl

    norm = mpl.colors.Normalize(*MU_RANGE)
    cmap = mpl.colormaps["viridis"]
    out = []
    for mu in friction.zone_mu():
        r, g, b = (round(255 * float(c)) for c in cmap(norm(mu))[:3])
        out.append((r, g, b))
    return out


def _world_surface(size: tuple[int, int], scale: float, origin: tuple[float, float]) -> Any:
    surface = WorldSurface(size, 0, pygame.Surface(size))
    surface.scaling = scale
    surface.origin = np.array(origin, dtype=np.float64)
    return surface


@dataclass
class _Road:
    surface: Any
    affine: np.ndarray
    network: Any


_ROADS: dict[tuple[Any, ...], _Road] = {}


def _draw_road(track: Track, friction: FrictionProfile, size: int) -> _Road:
    """The static road surface (cached per direction, friction and size)."""
    key = (track.direction, friction.name, friction.corner_mu, friction.base_mu, size)
    if key in _ROADS:
        return _ROADS[key]
    x_lo, x_hi, y_lo, y_hi, scale = frame_extent(track, size)
    w, h = round((x_hi - x_lo) * scale), round((y_hi - y_lo) * scale)
    surface = _world_surface((w, h), scale, (x_lo, -y_hi))
    surface.fill(BACKGROUND)
    pieces = track_lanes(track)
    network = RoadNetwork()
    for k, piece in enumerate(pieces):
        network.add_lane(f"n{k}", f"n{(k + 1) % len(pieces)}", piece.lane)
    colors = _mu_colors(friction)
    for piece in pieces:
        _fill_ground(surface, piece, colors[piece.zone], 0.5 * track.width)
    for piece in pieces:
        _EdgeGraphics.display(piece.lane, surface)
    _draw_start(surface, track)
    _draw_labels(surface, track)
    affine = np.array([[scale, 0.0, -x_lo * scale], [0.0, -scale, y_hi * scale]])
    road = _Road(surface, affine, network)
    _ROADS[key] = road
    return road


def _fill_ground(surface: Any, piece: LanePiece, color: tuple[int, int, int], half: float) -> None:
    """Fill a lane piece's ground, sampled every metre or less along ``lane.position``.

    (``LaneGraphics.draw_ground`` samples a window sized by the whole view on every lane, ~80 ms
    for this track; this is ~5 ms.)
    """
    along = np.linspace(0.0, piece.length, max(math.ceil(piece.length), 1) + 1)
    left = [surface.vec2pix(piece.lane.position(a, half)) for a in along]
    right = [surface.vec2pix(piece.lane.position(a, -half)) for a in along[::-1]]
    pygame.draw.polygon(surface, color, left + right, 0)


def _draw_start(surface: Any, track: Track) -> None:
    x0, y0, h0 = track.start_pose
    nx, ny = -math.sin(h0) * track.half_width, math.cos(h0) * track.half_width
    a = surface.pos2pix(x0 - nx, -(y0 - ny))
    b = surface.pos2pix(x0 + nx, -(y0 + ny))
    pygame.draw.line(surface, START_COLOR, a, b, max(surface.pix(0.8), 2))
    tip = surface.pos2pix(x0 + 20.0 * math.cos(h0), -(y0 + 20.0 * math.sin(h0)))
    pygame.draw.line(surface, START_COLOR, surface.pos2pix(x0, -y0), tip, 1)


def _draw_labels(surface: Any, track: Track) -> None:
    try:
        pygame.font.init()
        font = pygame.font.Font(None, 18)
    except (pygame.error, AttributeError, OSError):  # no font module: no labels
        return
    for zone in track.corner_zones:
        mid = 0.5 * (zone.arc_start + zone.arc_end)
        x, y = track.to_xy(mid, -math.copysign(track.half_width + 10.0, zone.turn))
        text = font.render(f"C{zone.corner_id}", True, (255, 255, 255))
        col, row = surface.pos2pix(float(x), -float(y))
        surface.blit(text, text.get_rect(center=(col, row)))


@dataclass
class _Car:
    """The minimal vehicle-like object ``VehicleGraphics.display`` reads (mirrored frame)."""

    position: np.ndarray
    heading: float
    LENGTH: float
    WIDTH: float
    color: tuple[int, int, int] = CAR_COLOR
    crashed: bool = False


class HighwayRenderer:
    """Frames of the whole track through highway-env's graphics (or, on the open area, a 120 m
    window round the car over a 10 m grid). The road surface is drawn once and cached; a frame
    blits it and draws the path and the car."""

    backend = "highway"

    def __init__(self, course: Course, friction: FrictionProfile, size: int = 600) -> None:
        self.course = course
        self.size = size
        self.road: _Road | None = None
        if isinstance(course, Track):
            self.road = _draw_road(course, friction, size)
            self.affine = self.road.affine
            self._frame = _world_surface(
                self.road.surface.get_size(), self.road.surface.scaling, self.road.surface.origin
            )
        else:
            scale = size / OPEN_SPAN
            self.affine = np.array([[scale, 0.0, 0.0], [0.0, -scale, 0.0]])
            self._frame = _world_surface((size, size), scale, (0.0, 0.0))

    def _open_background(self, cx: float, cy: float) -> None:
        surface, half = self._frame, 0.5 * OPEN_SPAN
        surface.origin = np.array([cx - half, -cy - half])
        scale = surface.scaling
        self.affine = np.array(
            [[scale, 0.0, (half - cx) * scale], [0.0, -scale, (half + cy) * scale]]
        )
        surface.fill((235, 235, 235))
        for k in range(math.floor((cx - half) / 10), math.ceil((cx + half) / 10) + 1):
            col = surface.pos2pix(10.0 * k, 0.0)[0]
            pygame.draw.line(surface, (200, 200, 200), (col, 0), (col, self.size - 1))
        for k in range(math.floor((cy - half) / 10), math.ceil((cy + half) / 10) + 1):
            row = surface.pos2pix(0.0, -10.0 * k)[1]
            pygame.draw.line(surface, (200, 200, 200), (0, row), (self.size - 1, row))

    def frame(
        self, state: np.ndarray, path: Sequence[tuple[float, float]], params: VehicleParams
    ) -> np.ndarray:
        x, y, psi = float(state[0]), float(state[1]), float(state[2])
        surface = self._frame
        if self.road is not None:
            surface.blit(self.road.surface, (0, 0))
        else:
            self._open_background(x, y)
        # The path, broken at NaN rows (off-track resets).
        run: list[tuple[int, int]] = []
        for px, py in (*path, (math.nan, math.nan)):
            if math.isfinite(px) and math.isfinite(py):
                run.append(surface.pos2pix(px, -py))
            else:
                if len(run) >= 2:
                    pygame.draw.lines(surface, PATH_COLOR, False, run, 2)
                run = []
        # The car: XC90-sized (4.95 m x 2.0 m), drawn at least 12 x 6 px.
        scale = surface.scaling
        car = _Car(
            np.array([x, -y]),
            -psi,
            max(4.95, 12.0 / scale),
            max(2.0, 6.0 / scale),
        )
        VehicleGraphics.display(car, surface, offscreen=True)
        # pixels3d is a locked (W, H, 3) view: copy it row-major (~0.85 ms; array3d takes ~2.3).
        view = pygame.surfarray.pixels3d(surface)
        try:
            return np.ascontiguousarray(view.transpose(1, 0, 2))
        finally:
            del view
