"""KartTrack-v0: a Volvo-XC90-like car on the 1016 m friction-cornered kart circuit.

The car world of Kim et al. (RA-L 2022, section V), standing in for CarMaker. The plant is the
dynamic single-track model of :mod:`smppi_gym.envs.kart.vehicle` (10 RK4 substeps per 0.1 s
step, numba); the circuit and its friction zones are :mod:`smppi_gym.envs.kart.track`.

## Action space

| Num | Action | Min | Max | Unit |
|-----|--------|-----|-----|------|
| 0 | steering-wheel angle | -8.0 | 8.0 | rad (+ left) |
| 1 | desired speed | 0.0 | 30.0 | m/s |

The steering command is the *steering-wheel* angle (CarMaker's convention): the road-wheel
angle follows it divided by the steering ratio 16 (lock 0.5 rad at the road wheel = 8 rad at the
wheel), through a rate-limited servo; ``info["road_wheel_angle"]`` exposes it. The desired speed
feeds the plant's PI speed loop, which commands drive or brake within the powertrain's and the
road's limits. Bounds come from :class:`VehicleParams` (``action_low`` / ``action_high``).
``normalize_actions=True`` gives a ``[-1, 1]^2`` Box mapped affinely onto these bounds.

Bad input: an action of the wrong shape or with a non-finite entry raises ``ValueError`` and
leaves the env untouched. A finite action outside the Box is **clipped** to it (in normalized
mode: to [-1, 1] before the mapping).

## Observation space (float32)

``observation="paper"`` (default), the paper's state:

| Num | Observation | Unit |
|-----|-------------|------|
| 0 | v_x, longitudinal speed (body frame) | m/s |
| 1 | v_y, lateral speed (body frame, + left) | m/s |
| 2 | r, yaw rate | rad/s |
| 3 | X | m |
| 4 | Y | m |
| 5 | psi, heading, wrapped to [-pi, pi) | rad |

``observation="track"``, track-relative features for RL (15 values): lateral offset (m, + left),
heading error psi - track heading (rad, wrapped), v_x, v_y, r, the centre-line curvature (1/m, +
left) at 0, 10, 20, 40 m ahead along s, the road friction at the same look-ahead points, and the
previous action (in the action space's units; zeros after a reset).

``observation="full"``, the whole plant state (10 values, the layout of
:data:`~smppi_gym.envs.kart.vehicle.STATE_NAMES`): X, Y, psi (wrapped), v_x, v_y, r, road-wheel
angle delta, PI integrator, gear, shift timer. With it an MPC using the oracle twin
(:class:`~smppi_gym.envs.kart.vehicle_torch.VehicleTwin`) can plan from the observation alone.

## Info

Every ``reset`` and ``step`` returns a fresh dict: ``state`` (the full float64 plant state, psi
not wrapped), ``s`` (m), ``lateral`` (m, + left), ``mu`` (friction under the car), ``slip_angle``
(rad, ``-atan2(v_y, |v_x|)``), ``gear``, ``road_wheel_angle`` (rad), ``lap`` (laps completed),
``corner`` (the friction zone under the car: 0 none, 1..6), ``off_track`` (this step left the
track), ``resets`` (off-track resets so far), ``progress`` (m counted towards the laps, see below),
``time`` (s). After the episode terminates, ``info["episode_summary"]`` holds
:meth:`KartTrackEnv.episode_summary` (also callable at any time, e.g. after a truncation).

## Rewards

``reward = progress along the centre line this step (m, signed, unwrapped across s = 0)
- OFF_TRACK_PENALTY (100) if the step left the track``.

## Leaving the track

The car is off the track when its centre lies more than half a width (4 m) from the centre line:
the exact rule of :meth:`Track.off_track`, evaluated with the last step's s as the hint. With
``off_track="reset"`` (the paper's rule, default) the car is put back at the start in a standing
start, the current lap restarts (its time and progress from zero; completed laps stay),
``info["off_track"]`` is ``True`` for that step and ``info["resets"]`` counts it. With
``off_track="terminate"`` the episode terminates instead (the returned observation shows the car
where it left the track).

## Laps and corner timing

Laps are counted by cumulative progress (``unwrap_s`` of successive s), so driving back and forth
over the line or a reset never counts a lap; a lap completes when the progress since the lap's
start reaches the track length. Lap and corner times are interpolated linearly inside the step.

A corner *traversal* is entering the corner's friction zone (its arc plus 15 m of straight each
side, ``ZONE_RUN_IN``) at its start and leaving it forward at its end; leaving backwards or an
off-track reset abandons it. Each traversal records entry and exit times, the minimum speed
``hypot(v_x, v_y)`` and the maximum ``|slip_angle|`` over the steps inside. The zone of C6 runs
15 m past the start line, so the start (and every off-track reset) lies inside it: that partial
pass is not a traversal, and an episode ending on the line after ``n_laps`` laps completes
``n_laps - 1`` traversals of C6 (``n_laps`` of the others).

## Episode end

Terminated after ``n_laps`` laps (default 5, the paper's protocol), or on leaving the track with
``off_track="terminate"``. The registered id truncates at 5000 steps (500 s).

## Starting state

A standing start at s = 0 on the centre line, heading along it, in first gear. ``reset(options=)``
may set ``s`` (m), ``lateral`` (m, |lateral| < 4), ``heading`` (rad, relative to the centre line),
``speed`` (m/s, a straight-line trim state from ``make_state``) or a whole ``state`` (10 values).
``start_noise`` (m, default 0) draws a lateral offset ``N(0, start_noise^2)`` (clipped to +-2 m)
from ``self.np_random``.

## Arguments

``gymnasium.make("smppi_gym/KartTrack-v0", scenario="validation", mu=None, corner_mu=None,
base_mu=None, direction="ccw", observation="paper", normalize_actions=False, n_laps=5,
off_track="reset", open_area=False, render_mode=None, render_backend="auto", params=VehicleParams(),
start_noise=0.0)``

- ``scenario``, ``mu``, ``corner_mu``, ``base_mu``: the friction, by
  :func:`~smppi_gym.envs.kart.track.friction_profile` (``ValueError`` naming the valid choices).
- ``direction``: ``"ccw"`` or ``"cw"`` (the paper collects data both ways).
- ``open_area=True``: a flat :class:`~smppi_gym.envs.kart.track.Skidpad` with no boundaries and
  one friction ``mu`` (default 1.0), for sliding manoeuvres; s = X, lateral = Y, nothing is
  off the track and laps are 1016 m of progress along +X.
- The road friction used over a step is the one under the car at the step's start (exact zones).
- ``render_mode="rgb_array"`` (``"human"`` through gymnasium's wrapper): the whole track shaded
  by mu, the car and its recent path (400 steps), 600 px on the longer side.
  ``render_backend``: ``"highway"`` draws with highway-env's lane and vehicle graphics on pygame
  (:mod:`~smppi_gym.envs.kart.render_highway`, the ``bench`` extra, imported at the first
  ``render`` only), ``"numpy"`` with a cached matplotlib background and numpy, ``"auto"`` (default)
  the first when highway-env and pygame are installed, else the second. Both give frames of the
  same size and layout (world +y up); ``env.render_backend`` says which is used.

## Version history

- v0: initial version.
"""

from __future__ import annotations

import importlib.util
import math
import warnings
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import gymnasium as gym
import numba
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from smppi_gym.envs.kart import vehicle as V
from smppi_gym.envs.kart.scenario import make_course
from smppi_gym.envs.kart.track import (
    TRACK_LENGTH,
    Course,
    FrictionProfile,
    Skidpad,
    Track,
    plot_track,
)
from smppi_gym.envs.kart.vehicle import VehicleParams

if TYPE_CHECKING:
    from matplotlib.axes import Axes

FloatArray = NDArray[np.float64]

OFF_TRACK_PENALTY = 100.0
"""Reward penalty for a step that leaves the track."""
LOOKAHEAD = (0.0, 10.0, 20.0, 40.0)
"""Look-ahead distances (m along s) of the curvature and friction features of ``"track"``."""
HINT_WINDOW = 50.0
"""Half width (m) of the s window the projection searches around the last step's s."""
OBSERVATION_MODES = ("paper", "track", "full")
OFF_TRACK_MODES = ("reset", "terminate")
RENDER_BACKENDS = ("auto", "highway", "numpy")
RESET_OPTIONS = ("s", "lateral", "heading", "speed", "state")
POSITION_MARGIN = 20.0
"""m beyond the track edges that the observation bounds on positions allow."""
OPEN_AREA_EXTENT = 1.0e5
"""m, bound on positions (and the lateral offset) in the observation on the open area."""

_TWO_PI = 2.0 * math.pi
# Columns of the packed segment table (one row per segment).
_G_START, _G_LEN, _G_ARC, _G_X0, _G_Y0, _G_H0, _G_COS, _G_SIN = range(8)
_G_CX, _G_CY, _G_R, _G_SIGN, _G_PHI0, _G_K = range(8, 14)
_G_COLS = 14


# --------------------------------------------------------------------------------------------
# Compiled geometry: the exact projection of Track.project, one point at a time, with a hint.
# --------------------------------------------------------------------------------------------

_jit = numba.njit(cache=True)


@_jit
def _wrap(angle: float) -> float:
    return (angle + math.pi) % _TWO_PI - math.pi


@_jit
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


@_jit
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
    return s, lateral, _wrap(best_heading), math.sqrt(best_d2)


@_jit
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


@_jit
def zone_at(s: float, zones: FloatArray, length: float) -> int:
    """Friction zone (corner id 1..6, 0 elsewhere) at ``s``; ``zones`` is (n, 2) start/span."""
    for j in range(zones.shape[0]):
        if (s - zones[j, 0]) % length < zones[j, 1]:
            return j + 1
    return 0


@_jit
def _features_into(
    s: float,
    g: FloatArray,
    zones: FloatArray,
    zone_mu: FloatArray,
    length: float,
    lookahead: FloatArray,
    out: FloatArray,
) -> None:
    m = lookahead.shape[0]
    for j in range(m):
        sj = s + lookahead[j]
        out[j] = curvature_at(sj, g, length)
        out[m + j] = zone_mu[zone_at(sj, zones, length)]


@_jit
def _advance(
    state: FloatArray,
    action: FloatArray,
    mu: float,
    params: FloatArray,
    s_hint: float,
    g: FloatArray,
    length: float,
) -> tuple[FloatArray, float, float, float, float]:
    new = V.step(state, action, mu, params)
    s, lat, head, dist = project_point(new[0], new[1], s_hint, True, HINT_WINDOW, g, length)
    return new, s, lat, head, dist


@_jit
def advance_batch(
    states: FloatArray,
    actions: FloatArray,
    mu: FloatArray,
    params: FloatArray,
    s_hint: FloatArray,
    g: FloatArray,
    length: float,
    proj: FloatArray,
) -> FloatArray:
    """Step ``N`` cars and project them: new states ``(N, 10)``; ``proj`` ``(N, 4)`` receives
    ``(s, lateral, heading, distance)`` of each (hint: ``s_hint``)."""
    new = V.step_batch(states, actions, mu, params)
    for k in range(new.shape[0]):
        s, lat, head, dist = project_point(
            new[k, 0], new[k, 1], s_hint[k], True, HINT_WINDOW, g, length
        )
        proj[k, 0] = s
        proj[k, 1] = lat
        proj[k, 2] = head
        proj[k, 3] = dist
    return new


@_jit
def features_batch(
    s: FloatArray,
    g: FloatArray,
    zones: FloatArray,
    zone_mu: FloatArray,
    length: float,
    lookahead: FloatArray,
    out: FloatArray,
) -> None:
    """Curvature then friction at ``s + lookahead`` for each car into ``out`` ``(N, 2m)``."""
    for k in range(s.shape[0]):
        _features_into(s[k], g, zones, zone_mu, length, lookahead, out[k])


@_jit
def zone_batch(s: FloatArray, zones: FloatArray, length: float) -> NDArray[np.int64]:
    """:func:`zone_at` of each ``s``."""
    out = np.empty(s.shape[0], dtype=np.int64)
    for k in range(s.shape[0]):
        out[k] = zone_at(s[k], zones, length)
    return out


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


# --------------------------------------------------------------------------------------------
# Construction helpers shared with the vector env.
# --------------------------------------------------------------------------------------------


def check_choice(name: str, value: str, valid: Sequence[str]) -> None:
    """``ValueError`` naming the valid choices unless ``value`` is one of them."""
    if value not in valid:
        raise ValueError(f"{name} must be one of {', '.join(map(repr, valid))}; got {value!r}")


def check_episode_options(
    observation: str, off_track: str, n_laps: int, start_noise: float
) -> None:
    """The constructor checks the single and the vector env share, each naming its field."""
    check_choice("observation", observation, OBSERVATION_MODES)
    check_choice("off_track", off_track, OFF_TRACK_MODES)
    if not (isinstance(n_laps, int | np.integer) and n_laps >= 1):
        raise ValueError(f"n_laps must be an integer >= 1, got {n_laps!r}")
    if not (math.isfinite(start_noise) and start_noise >= 0.0):
        raise ValueError(f"start_noise must be finite and >= 0, got {start_noise}")


def observation_space(
    mode: str, params: VehicleParams, geometry: TrackGeometry, normalize: bool = False
) -> spaces.Box:
    """The float32 Box of observation ``mode`` (``"paper"``, ``"track"`` or ``"full"``).

    All bounds are finite: positions lie within the track's bounding box plus a margin (the car
    is put back or the episode ends once its centre is 4 m off the centre line), or within
    +-``OPEN_AREA_EXTENT`` on the open area; speeds, yaw rate, steering, integrator, gear and
    timer within the plant's own clipping bounds. ``normalize``: the previous action of
    ``"track"`` is in [-1, 1].
    """
    vmax, rmax, pi = params.speed_max, params.yaw_rate_max, np.float32(math.pi)
    if geometry.open_area:
        x_lo = y_lo = lat_lo = -OPEN_AREA_EXTENT
        x_hi = y_hi = lat_hi = OPEN_AREA_EXTENT
        kmax = 1.0
    else:
        track = geometry.course
        xs, ys, _, _ = track.centerline(np.linspace(0.0, track.length, 4000))
        pad = track.half_width + POSITION_MARGIN
        x_lo, x_hi = float(xs.min()) - pad, float(xs.max()) + pad
        y_lo, y_hi = float(ys.min()) - pad, float(ys.max()) + pad
        lat_lo, lat_hi = -pad, pad
        kmax = float(np.abs(geometry.table[:, _G_K]).max())
    if mode == "paper":
        low = [0.0, -vmax, -rmax, x_lo, y_lo, -pi]
        high = [vmax, vmax, rmax, x_hi, y_hi, pi]
    elif mode == "track":
        m = len(LOOKAHEAD)
        a_lo, a_hi = (
            ([-1.0, -1.0], [1.0, 1.0]) if normalize else (params.action_low, params.action_high)
        )
        low = [lat_lo, -pi, 0.0, -vmax, -rmax, *([-kmax] * m), *([0.0] * m), *a_lo]
        high = [lat_hi, pi, vmax, vmax, rmax, *([kmax] * m), *([params.mu_max] * m), *a_hi]
    else:
        lock, imax = params.road_wheel_lock, params.integrator_max
        low = [x_lo, y_lo, -pi, 0.0, -vmax, -rmax, -lock, -imax, 1.0, 0.0]
        high = [x_hi, y_hi, pi, vmax, vmax, rmax, lock, imax, params.n_gears, params.shift_time]
    return spaces.Box(np.array(low, np.float32), np.array(high, np.float32), dtype=np.float32)


def action_space(params: VehicleParams, normalize: bool) -> spaces.Box:
    """The action Box: physical bounds, or ``[-1, 1]^2`` when ``normalize``."""
    if normalize:
        return spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
    return spaces.Box(
        params.action_low.astype(np.float32),
        params.action_high.astype(np.float32),
        dtype=np.float32,
    )


def start_state(
    course: Course,
    params: VehicleParams,
    s: float = 0.0,
    lateral: float = 0.0,
    heading: float = 0.0,
    speed: float = 0.0,
) -> FloatArray:
    """A trim state at ``s`` (m), ``lateral`` (m), heading offset (rad) and ``speed`` (m/s)."""
    _, _, h, _ = course.centerline(s)
    px, py = course.to_xy(s, lateral)
    return V.make_state(float(px), float(py), float(h) + heading, speed, params)


# --------------------------------------------------------------------------------------------
# Lap and corner bookkeeping (single env).
# --------------------------------------------------------------------------------------------


@dataclass
class Traversal:
    """One completed pass through a corner's friction zone (times in s, speeds in m/s)."""

    corner: int
    lap: int
    entry_time: float
    exit_time: float
    min_speed: float
    max_slip: float

    @property
    def time(self) -> float:
        """Traversal time (s)."""
        return self.exit_time - self.entry_time


def summarize(
    laps: int,
    lap_times: Sequence[float],
    traversals: Sequence[Traversal],
    resets: int,
    max_slip: float,
    time: float,
    n_corners: int = 6,
) -> dict[str, Any]:
    """The episode summary dict (see :meth:`KartTrackEnv.episode_summary`)."""
    corner_time: dict[int, float | None] = {}
    corner_min_speed: dict[int, float | None] = {}
    corner_max_slip: dict[int, float | None] = {}
    corner_count: dict[int, int] = {}
    for c in range(1, n_corners + 1):
        mine = [t for t in traversals if t.corner == c]
        corner_count[c] = len(mine)
        corner_time[c] = float(np.mean([t.time for t in mine])) if mine else None
        corner_min_speed[c] = min(t.min_speed for t in mine) if mine else None
        corner_max_slip[c] = max(t.max_slip for t in mine) if mine else None
    speeds = [t.min_speed for t in traversals]
    return {
        "laps": int(laps),
        "lap_times": [float(t) for t in lap_times],
        "mean_lap_time": float(np.mean(lap_times)) if lap_times else None,
        "corner_times": corner_time,
        "corner_traversals": corner_count,
        "corner_min_speed": corner_min_speed,
        "corner_max_slip": corner_max_slip,
        "min_speed": min(speeds) if speeds else None,
        "max_slip": float(max_slip),
        "resets": int(resets),
        "time": float(time),
        "traversals": [
            {
                "corner": t.corner,
                "lap": t.lap,
                "entry_time": t.entry_time,
                "exit_time": t.exit_time,
                "time": t.time,
                "min_speed": t.min_speed,
                "max_slip": t.max_slip,
            }
            for t in traversals
        ],
    }


# --------------------------------------------------------------------------------------------
# The env.
# --------------------------------------------------------------------------------------------


class KartTrackEnv(gym.Env[np.ndarray, np.ndarray]):
    """The kart circuit env; see the module docstring for the tables and rules."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}  # noqa: RUF012

    def __init__(
        self,
        scenario: str = "validation",
        *,
        mu: float | None = None,
        corner_mu: Sequence[float] | None = None,
        base_mu: float | None = None,
        direction: Literal["ccw", "cw"] = "ccw",
        observation: Literal["paper", "track", "full"] = "paper",
        normalize_actions: bool = False,
        n_laps: int = 5,
        off_track: Literal["reset", "terminate"] = "reset",
        open_area: bool = False,
        render_mode: str | None = None,
        render_backend: Literal["auto", "highway", "numpy"] = "auto",
        params: VehicleParams | None = None,
        start_noise: float = 0.0,
    ) -> None:
        check_episode_options(observation, off_track, n_laps, start_noise)
        check_choice("render_backend", render_backend, RENDER_BACKENDS)
        if render_mode is not None:
            check_choice("render_mode", render_mode, self.metadata["render_modes"])
        self.params = params if params is not None else VehicleParams()
        self.course, self.friction = make_course(
            scenario, mu, corner_mu, base_mu, direction, open_area
        )
        self.geometry = TrackGeometry(self.course, self.friction)
        self.observation_mode = observation
        self.normalize_actions = bool(normalize_actions)
        self.n_laps = int(n_laps)
        self.off_track_mode = off_track
        self.open_area = bool(open_area)
        self.render_mode = render_mode
        self._render_request = render_backend
        self.render_backend = resolve_render_backend(render_backend, render_mode is not None)
        self.start_noise = float(start_noise)
        self.dt = self.params.control_dt
        self.action_space = action_space(self.params, self.normalize_actions)
        self.observation_space = observation_space(
            observation, self.params, self.geometry, self.normalize_actions
        )
        self._packed = self.params.pack()
        self._low = self.params.action_low
        self._high = self.params.action_high
        self._lookahead = np.array(LOOKAHEAD)
        self._features = np.zeros(2 * len(LOOKAHEAD))
        self._path: deque[tuple[float, float]] = deque(maxlen=400)
        self._renderer: Any = None
        self._start = (0.0, 0.0, 0.0, 0.0)
        self._reset_run(start_state(self.course, self.params))

    # ---- episode state ----------------------------------------------------------------------

    def _reset_run(self, state: FloatArray) -> None:
        g = self.geometry
        self.state = np.array(state, dtype=np.float64)
        self._s, self._lat, self._head, self._dist = g.project(self.state[0], self.state[1])
        self._zone = g.zone(self._s)
        self._trav: list[float] | None = None
        self._prev_action = np.zeros(2)
        self.time = 0.0
        self._steps = 0
        self.laps = 0
        self.resets = 0
        self.lap_times: list[float] = []
        self.traversals: list[Traversal] = []
        self.off_track_events: list[dict[str, float]] = []
        self._lap_progress = 0.0
        self._lap_start = 0.0
        self._max_slip = 0.0
        self._done = False
        self._path.clear()
        self._path.append((float(self.state[0]), float(self.state[1])))

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - set(RESET_OPTIONS)
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; valid: {RESET_OPTIONS}")
        if "state" in options:
            state = np.asarray(options["state"], dtype=np.float64)
            if state.shape != (V.N_STATE,) or not np.all(np.isfinite(state)):
                raise ValueError(f"reset option state must be 10 finite values, got {state}")
            self._start = (0.0, 0.0, 0.0, 0.0)
            self._reset_run(state)
        else:
            values = {k: float(options.get(k, 0.0)) for k in ("s", "lateral", "heading", "speed")}
            if not all(math.isfinite(v) for v in values.values()):
                raise ValueError(f"reset options must be finite, got {values}")
            if self.start_noise > 0.0 and "lateral" not in options:
                noise = float(self.np_random.normal(0.0, self.start_noise))
                values["lateral"] = min(max(noise, -2.0), 2.0)
            if abs(values["lateral"]) >= self.course.half_width:
                raise ValueError(f"lateral {values['lateral']} m lies off the track (|.| >= 4)")
            if not 0.0 <= values["speed"] <= self.params.speed_command_max:
                raise ValueError(f"speed must lie in [0, {self.params.speed_command_max}] m/s")
            self._start = (values["s"], values["lateral"], values["heading"], values["speed"])
            self._reset_run(start_state(self.course, self.params, *self._start))
        return self._obs(), self._info(False)

    # ---- stepping ---------------------------------------------------------------------------

    def physical_action(self, action: Any) -> FloatArray:
        """Validate ``action`` and return it clipped, in physical units ``(2,)`` float64.

        Raises ``ValueError`` for a wrong shape or a non-finite entry.
        """
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (2,):
            a = a.reshape(-1)
            if a.shape != (2,):
                raise ValueError(
                    "action must have shape (2,) [steering-wheel angle rad, desired speed m/s], "
                    f"got {np.shape(action)}"
                )
        a0, a1 = float(a[0]), float(a[1])
        if not (math.isfinite(a0) and math.isfinite(a1)):
            raise ValueError(f"action must be finite, got {[a0, a1]}; the state was not changed")
        low, high = self._low, self._high
        if self.normalize_actions:
            a0 = min(max(a0, -1.0), 1.0)
            a1 = min(max(a1, -1.0), 1.0)
            a0 = low[0] + 0.5 * (a0 + 1.0) * (high[0] - low[0])
            a1 = low[1] + 0.5 * (a1 + 1.0) * (high[1] - low[1])
        else:
            a0 = min(max(a0, low[0]), high[0])
            a1 = min(max(a1, low[1]), high[1])
        return np.array([a0, a1])

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        phys = self.physical_action(action)
        g = self.geometry
        mu = float(g.zone_mu[self._zone])
        s_prev, t_prev = self._s, self.time
        new, s, lat, head, dist = _advance(
            self.state, phys, mu, self._packed, s_prev, g.table, g.length
        )
        self.state = new
        self._s, self._lat, self._head, self._dist = s, lat, head, dist
        self._steps += 1
        self.time = self._steps * self.dt
        if self.normalize_actions:
            self._prev_action = 2.0 * (phys - self._low) / (self._high - self._low) - 1.0
        else:
            self._prev_action = phys
        if self.render_mode is not None:
            self._path.append((float(new[0]), float(new[1])))

        delta = s - s_prev
        if not g.open_area:
            half = 0.5 * g.length
            delta = half - (half - delta) % g.length
        reward = delta
        v_x, v_y = float(new[3]), float(new[4])
        slip = abs(math.atan2(v_y, abs(v_x)))
        if slip > self._max_slip:
            self._max_slip = slip

        off = dist > self.course.half_width
        terminated = False
        if off:
            reward -= OFF_TRACK_PENALTY
            self.resets += 1
            self.off_track_events.append(
                {"time": self.time, "s": s, "lateral": lat, "corner": float(g.zone(s))}
            )
            if self.off_track_mode == "terminate":
                terminated = True
                self._trav = None
                self._zone = g.zone(s)
            else:
                self._put_back()
        else:
            self._corners(s_prev, s, delta, t_prev, math.hypot(v_x, v_y), slip)
            self._lap_progress += delta
            if self._lap_progress >= g.length:
                frac = 1.0 - (self._lap_progress - g.length) / delta if delta > 0.0 else 1.0
                t_line = t_prev + frac * self.dt
                self.lap_times.append(t_line - self._lap_start)
                self._lap_start = t_line
                self._lap_progress -= g.length
                self.laps += 1
                if self.laps >= self.n_laps:
                    terminated = True
        self._done = terminated
        info = self._info(bool(off))
        if terminated:
            info["episode_summary"] = self.episode_summary()
        return self._obs(), float(reward), terminated, False, info

    def _put_back(self) -> None:
        """The paper's rule: back to the start in a standing start; the lap restarts."""
        g = self.geometry
        s0, lat0, head0, _ = self._start
        self.state = start_state(self.course, self.params, s0, lat0, head0, 0.0)
        self._s, self._lat, self._head, self._dist = g.project(self.state[0], self.state[1])
        self._zone = g.zone(self._s)
        self._trav = None
        self._lap_progress = 0.0
        self._lap_start = self.time
        self._prev_action = np.zeros(2)
        if self.render_mode is not None:
            self._path.append((math.nan, math.nan))
            self._path.append((float(self.state[0]), float(self.state[1])))

    def _corners(
        self, s_prev: float, s: float, delta: float, t_prev: float, speed: float, slip: float
    ) -> None:
        g = self.geometry
        if g.open_area:
            return
        zone = g.zone(s)
        length = g.length
        if zone != self._zone:
            old = self._zone
            if old != 0 and self._trav is not None:
                start, span = g.zones[old - 1]
                if span <= (s - start) % length < span + 0.5 * length and delta > 0.0:
                    end = (start + span) % length
                    frac = (0.5 * length - (0.5 * length - (end - s_prev)) % length) / delta
                    entry, min_v, max_slip = self._trav
                    self.traversals.append(
                        Traversal(
                            old,
                            self.laps,
                            entry,
                            t_prev + min(max(frac, 0.0), 1.0) * self.dt,
                            min_v,
                            max_slip,
                        )
                    )
            self._trav = None
            if zone != 0:
                start, span = g.zones[zone - 1]
                if (s - start) % length < 0.5 * span and delta > 0.0:
                    into = (s - start) % length
                    frac = 1.0 - into / delta
                    self._trav = [t_prev + min(max(frac, 0.0), 1.0) * self.dt, speed, slip]
            self._zone = zone
        elif self._trav is not None:
            if speed < self._trav[1]:
                self._trav[1] = speed
            if slip > self._trav[2]:
                self._trav[2] = slip

    # ---- observations -----------------------------------------------------------------------

    def _obs(self) -> np.ndarray:
        x = self.state
        mode = self.observation_mode
        psi = _wrap(float(x[2]))
        if mode == "paper":
            return np.array([x[3], x[4], x[5], x[0], x[1], psi], dtype=np.float32)
        if mode == "full":
            out = x.astype(np.float32)
            out[2] = psi
            return out
        g = self.geometry
        _features_into(
            self._s, g.table, g.zones, g.zone_mu, g.length, self._lookahead, self._features
        )
        head_err = _wrap(psi - self._head)
        return np.concatenate(
            ([self._lat, head_err, x[3], x[4], x[5]], self._features, self._prev_action)
        ).astype(np.float32)

    def _info(self, off: bool) -> dict[str, Any]:
        x = self.state
        return {
            "state": x.copy(),
            "s": float(self._s),
            "lateral": float(self._lat),
            "mu": float(self.geometry.zone_mu[self._zone]),
            "slip_angle": -math.atan2(float(x[4]), abs(float(x[3]))),
            "gear": int(x[8]),
            "road_wheel_angle": float(x[6]),
            "lap": int(self.laps),
            "corner": int(self._zone),
            "off_track": bool(off),
            "resets": int(self.resets),
            "progress": float(self.laps * self.geometry.length + self._lap_progress),
            "time": float(self.time),
        }

    def episode_summary(self) -> dict[str, Any]:
        """The episode so far: ``laps``, ``lap_times`` (s), ``mean_lap_time``, per corner 1..6
        ``corner_times`` (mean traversal time over completed traversals, ``None`` = N/A when
        none was completed), ``corner_traversals`` (counts), ``corner_min_speed`` and
        ``corner_max_slip`` (over the completed traversals, ``None`` when none), ``min_speed``
        (the slowest completed corner, m/s), ``max_slip`` (max |slip angle| over the episode,
        rad), ``resets``, ``time`` (s), the list of ``traversals`` and ``off_track_events``
        (time, s, lateral and corner zone where the car left the track)."""
        summary = summarize(
            self.laps, self.lap_times, self.traversals, self.resets, self._max_slip, self.time
        )
        summary["off_track_events"] = [dict(e) for e in self.off_track_events]
        return summary

    # ---- rendering --------------------------------------------------------------------------

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            self._renderer = make_renderer(self._render_request, self.course, self.friction)
            self.render_backend = self._renderer.backend
        return self._renderer.frame(self.state, self._path, self.params)


# --------------------------------------------------------------------------------------------
# Rendering. Two backends of the same frame: highway-env's road and vehicle graphics on pygame
# (render_highway, imported lazily) or a matplotlib (Agg) background drawn once with the car and
# path rasterised in numpy (the fallback without highway-env).
# --------------------------------------------------------------------------------------------


def _importable(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        return False


def resolve_render_backend(backend: str, rendering: bool = True) -> str:
    """``"highway"`` or ``"numpy"`` for the ``render_backend`` argument, without importing.

    ``"auto"`` is ``"highway"`` when highway-env and pygame can be found, else ``"numpy"``.
    ``"highway"`` when they cannot be found raises ``ImportError`` if ``rendering``.
    """
    check_choice("render_backend", backend, RENDER_BACKENDS)
    found = _importable("highway_env") and _importable("pygame")
    if backend == "auto":
        return "highway" if found else "numpy"
    if backend == "highway" and rendering and not found:
        raise ImportError(
            "render_backend='highway' needs highway-env and pygame "
            "(pip install 'smppi-gym[bench]'); use render_backend='numpy' or 'auto'"
        )
    return backend


def make_renderer(backend: str, course: Course, friction: FrictionProfile, size: int = 600) -> Any:
    """A renderer with ``frame(state, path, params) -> (H, W, 3) uint8`` and ``backend``.

    ``backend`` is a ``render_backend`` argument (``"auto"`` resolved by
    :func:`resolve_render_backend`). ``"highway"`` imports
    :mod:`smppi_gym.envs.kart.render_highway` (pygame, highway-env) here, not before; if that
    import fails under ``"auto"`` the numpy renderer is used, with a warning.
    """
    if resolve_render_backend(backend) == "highway":
        try:
            from smppi_gym.envs.kart.render_highway import HighwayRenderer
        except ImportError as exc:
            if backend == "highway":
                raise
            warnings.warn(
                f"highway-env rendering unavailable ({exc}); using the numpy renderer",
                stacklevel=3,
            )
        else:
            return HighwayRenderer(course, friction, size)
    return _Renderer(course, friction, size)


_BACKGROUNDS: dict[tuple[str, str, tuple[float, ...], float], tuple[np.ndarray, FloatArray]] = {}


def frame_extent(track: Track, size: int) -> tuple[float, float, float, float, float]:
    """World window ``(x_lo, x_hi, y_lo, y_hi)`` (m) of a whole-track frame whose longer side is
    ``size`` px, and its scale (px/m); both render backends use it, so their frames match."""
    xs, ys, _, _ = track.centerline(np.linspace(0.0, track.length, 2000))
    pad = track.half_width + 18.0  # room for the corner labels
    x_lo, x_hi = float(xs.min()) - pad, float(xs.max()) + pad
    y_lo, y_hi = float(ys.min()) - pad, float(ys.max()) + pad
    return x_lo, x_hi, y_lo, y_hi, size / max(x_hi - x_lo, y_hi - y_lo)


def _track_background(
    track: Track, friction: FrictionProfile, size: int
) -> tuple[np.ndarray, FloatArray]:
    """An ``(h, w, 3)`` uint8 image of the track and the affine map world -> pixel ``(2, 3)``."""
    key = (track.direction, friction.name, friction.corner_mu, friction.base_mu)
    cache_key = (*key[:2], (*key[2], key[3]), float(size))
    if cache_key in _BACKGROUNDS:
        return _BACKGROUNDS[cache_key]
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    x_lo, x_hi, y_lo, y_hi, scale = frame_extent(track, size)
    w, h = round((x_hi - x_lo) * scale), round((y_hi - y_lo) * scale)
    fig = Figure(figsize=(w / 100, h / 100), dpi=100)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    plot_track(ax, track, friction, start=True, labels=True)
    ax.set_xlim(x_lo, x_hi)
    ax.set_ylim(y_lo, y_hi)
    ax.set_aspect("auto")
    ax.set_axis_off()
    canvas.draw()
    img = np.asarray(canvas.buffer_rgba())[..., :3].copy()
    ih, iw = img.shape[:2]
    # Pixel column = (x - x_lo) / (x_hi - x_lo) * iw; row from the top.
    affine = np.array(
        [
            [iw / (x_hi - x_lo), 0.0, -x_lo * iw / (x_hi - x_lo)],
            [0.0, -ih / (y_hi - y_lo), y_hi * ih / (y_hi - y_lo)],
        ]
    )
    img.setflags(write=False)
    _BACKGROUNDS[cache_key] = (img, affine)
    return img, affine


class _Renderer:
    """Frames of the whole track (or, on the open area, a 120 m window round the car): the
    numpy backend."""

    backend = "numpy"

    def __init__(self, course: Course, friction: FrictionProfile, size: int = 600) -> None:
        self.course = course
        self.size = size
        if isinstance(course, Track):
            self.background, self.affine = _track_background(course, friction, size)
        else:
            self.background, self.affine = np.empty((0, 0, 3), np.uint8), np.zeros((2, 3))

    def _open_background(self, cx: float, cy: float) -> tuple[np.ndarray, FloatArray]:
        size, span = self.size, 120.0
        scale = size / span
        affine = np.array(
            [[scale, 0.0, size / 2 - cx * scale], [0.0, -scale, size / 2 + cy * scale]]
        )
        img = np.full((size, size, 3), 235, np.uint8)
        # Grid lines every 10 m.
        for k in range(math.floor((cx - span / 2) / 10), math.ceil((cx + span / 2) / 10) + 1):
            col = round(affine[0, 0] * 10 * k + affine[0, 2])
            if 0 <= col < size:
                img[:, col] = 200
        for k in range(math.floor((cy - span / 2) / 10), math.ceil((cy + span / 2) / 10) + 1):
            row = round(affine[1, 1] * 10 * k + affine[1, 2])
            if 0 <= row < size:
                img[row, :] = 200
        return img, affine

    def frame(
        self, state: FloatArray, path: Sequence[tuple[float, float]], params: VehicleParams
    ) -> np.ndarray:
        x, y, psi = float(state[0]), float(state[1]), float(state[2])
        if isinstance(self.course, Track):
            img, affine = self.background.copy(), self.affine
        else:
            img, affine = self._open_background(x, y)
        h, w = img.shape[:2]
        pts = np.array(path, dtype=np.float64).reshape(-1, 2)
        if len(pts) >= 2:
            # Densify each path segment so the path reads as a line, then paint its pixels.
            a, b = pts[:-1], pts[1:]
            ok = np.all(np.isfinite(a) & np.isfinite(b), axis=1)
            a, b = a[ok], b[ok]
            t = np.linspace(0.0, 1.0, 6)[None, :, None]
            dense = (a[:, None, :] + t * (b - a)[:, None, :]).reshape(-1, 2)
            cols = np.round(affine[0, 0] * dense[:, 0] + affine[0, 2]).astype(np.int64)
            rows = np.round(affine[1, 1] * dense[:, 1] + affine[1, 2]).astype(np.int64)
            inside = (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)
            img[rows[inside], cols[inside]] = (220, 30, 30)
        # The car: a 4.95 m x 2.0 m rectangle (XC90-sized), drawn at least 12 x 6 px.
        scale = abs(affine[0, 0])
        half_l = max(2.475, 6.0 / scale)
        half_w = max(1.0, 3.0 / scale)
        col_c = affine[0, 0] * x + affine[0, 2]
        row_c = affine[1, 1] * y + affine[1, 2]
        reach = math.ceil(math.hypot(half_l, half_w) * scale) + 1
        r0, r1 = max(int(row_c) - reach, 0), min(int(row_c) + reach + 1, h)
        c0, c1 = max(int(col_c) - reach, 0), min(int(col_c) + reach + 1, w)
        if r0 < r1 and c0 < c1:
            rr, cc = np.mgrid[r0:r1, c0:c1]
            dx = (cc - col_c) / scale
            dy = -(rr - row_c) / scale
            along = dx * math.cos(psi) + dy * math.sin(psi)
            across = -dx * math.sin(psi) + dy * math.cos(psi)
            body = (np.abs(along) <= half_l) & (np.abs(across) <= half_w)
            nose = body & (along > 0.4 * half_l)
            img[r0:r1, c0:c1][body] = (20, 60, 200)
            img[r0:r1, c0:c1][nose] = (255, 200, 0)
        return img


# --------------------------------------------------------------------------------------------
# Reports.
# --------------------------------------------------------------------------------------------


def plot_trajectories(
    ax: Axes,
    track: Course,
    trajectories: Mapping[str, Any],
    friction: FrictionProfile | None = None,
    *,
    colors: Sequence[str] | None = None,
    linewidth: float = 1.2,
    mark_ends: bool = True,
    **track_kwargs: Any,
) -> Any:
    """Draw ``trajectories`` (label -> ``(N, 2)`` world xy, m) over the track on ``ax``.

    A NaN row breaks a line (e.g. at an off-track reset). On a :class:`Track` the surface is
    shaded by ``friction`` (default validation) through :func:`plot_track`; on the open area
    only the paths are drawn. Returns the colour mapping of the track (or ``None``), for
    ``fig.colorbar``. ``track_kwargs`` go to :func:`plot_track`.
    """
    mappable = None
    if isinstance(track, Track):
        mappable = plot_track(ax, track, friction, **track_kwargs)
    else:
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    palette = list(colors) if colors is not None else ["C3", "C1", "C0", "C4", "C5", "C6"]
    for i, (label, xy) in enumerate(trajectories.items()):
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        color = palette[i % len(palette)]
        ax.plot(xy[:, 0], xy[:, 1], color=color, linewidth=linewidth, label=label)
        if mark_ends and len(xy):
            finite = xy[np.all(np.isfinite(xy), axis=1)]
            if len(finite):
                ax.plot(*finite[-1], marker="x", color=color, markersize=8)
    if trajectories:
        ax.legend(loc="best", fontsize="small")
    return mappable
