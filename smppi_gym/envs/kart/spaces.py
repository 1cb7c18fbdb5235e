"""The action and observation spaces of KartTrack-v0, its start states and its reset options.

The observation bounds are the admissible set of the plant (its own clipping bounds) and the
track's bounding box plus a margin; :func:`reset_request` rejects reset options that would put
the car outside them, so the first observation always lies in the observation space.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from smppi_gym.envs.kart import vehicle as V
from smppi_gym.envs.kart.checks import check_real
from smppi_gym.envs.kart.geometry import G_CURVATURE, TrackGeometry
from smppi_gym.envs.kart.skidpad import Course
from smppi_gym.envs.kart.vehicle import VehicleParams
from smppi_gym.envs.kart.vehicle_reference import make_state

FloatArray = NDArray[np.float64]

LOOKAHEAD = (0.0, 10.0, 20.0, 40.0)
"""Look-ahead distances (m along s) of the curvature and friction features of ``"track"`` (and
the friction of ``"paper_mu"``)."""
HISTORY_STEPS = 4
"""Steps ``"track_history"`` stacks: its friction-blind track features now and at the last three
control steps (0.3 s), so that a policy can read the grip from how the car answered its actions."""
RESET_OPTIONS = ("s", "lateral", "heading", "speed", "state")
POSITION_MARGIN = 20.0
"""m beyond the track edges that the observation bounds on positions allow."""
OPEN_AREA_EXTENT = 1.0e5
"""m, bound on positions (and the lateral offset) in the observation on the open area."""


def observation_space(
    mode: str, params: VehicleParams, geometry: TrackGeometry, normalize: bool = False
) -> spaces.Box:
    """The float32 Box of observation ``mode`` (``"paper"``, ``"track"``, ``"full"``,
    ``"paper_mu"`` or ``"track_history"``).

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
        kmax = float(np.abs(geometry.table[:, G_CURVATURE]).max())
    if mode in ("paper", "paper_mu"):
        m = len(LOOKAHEAD) if mode == "paper_mu" else 0
        low = [0.0, -vmax, -rmax, x_lo, y_lo, -pi, *([0.0] * m)]
        high = [vmax, vmax, rmax, x_hi, y_hi, pi, *([params.mu_max] * m)]
    elif mode in ("track", "track_history"):
        m = len(LOOKAHEAD)
        a_lo, a_hi = (
            ([-1.0, -1.0], [1.0, 1.0]) if normalize else (params.action_low, params.action_high)
        )
        mu_lo, mu_hi = ([0.0] * m, [params.mu_max] * m) if mode == "track" else ([], [])
        low = [lat_lo, -pi, 0.0, -vmax, -rmax, *([-kmax] * m), *mu_lo, *a_lo]
        high = [lat_hi, pi, vmax, vmax, rmax, *([kmax] * m), *mu_hi, *a_hi]
        if mode == "track_history":
            low, high = low * HISTORY_STEPS, high * HISTORY_STEPS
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
    return make_state(float(px), float(py), float(h) + heading, speed, params)


def _state_ranges(params: VehicleParams) -> dict[int, tuple[float, float, str]]:
    """Admissible ``(low, high, unit)`` of the plant state's entries after the pose (the plant's
    own clipping bounds, those of the ``"full"`` observation)."""
    vmax, rmax = params.speed_max, params.yaw_rate_max
    return {
        V.IVX: (0.0, vmax, "m/s"),
        V.IVY: (-vmax, vmax, "m/s"),
        V.IR: (-rmax, rmax, "rad/s"),
        V.IDELTA: (-params.road_wheel_lock, params.road_wheel_lock, "rad"),
        V.IPI: (-params.integrator_max, params.integrator_max, ""),
        V.IGEAR: (1.0, float(params.n_gears), "(an integer)"),
        V.ITIMER: (0.0, params.shift_time, "s"),
    }


def check_start_state(value: Any, geometry: TrackGeometry, params: VehicleParams) -> FloatArray:
    """The reset option ``state`` as a ``(10,)`` float64 array, or ``ValueError``/``TypeError``
    naming the entry and its valid range: 10 finite numbers, the car's centre on the track
    (within ``OPEN_AREA_EXTENT`` on the open area), every other entry inside the plant's
    admissible set (gear an integer in ``1 .. n_gears``)."""
    if isinstance(value, str | bytes) or not np.iterable(value):
        raise TypeError(f"reset option state must be a sequence of {V.N_STATE} numbers")
    try:
        state = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"reset option state must hold {V.N_STATE} numbers ({exc})") from None
    if state.shape != (V.N_STATE,) or not np.all(np.isfinite(state)):
        raise ValueError(f"reset option state must be {V.N_STATE} finite values, got {state}")
    x, y = float(state[0]), float(state[1])
    if geometry.open_area:
        if max(abs(x), abs(y)) > OPEN_AREA_EXTENT:
            raise ValueError(
                f"reset option state: X, Y must lie within +-{OPEN_AREA_EXTENT:g} m, got {x}, {y}"
            )
    else:
        dist = geometry.project(x, y)[3]
        half = geometry.course.half_width
        if not dist < half:
            raise ValueError(
                f"reset option state: X, Y = ({x}, {y}) lies {dist:.3g} m from the centre line; "
                f"the car must be on the track (< {half} m)"
            )
    for i, (lo, hi, unit) in _state_ranges(params).items():
        v = float(state[i])
        integral = i != V.IGEAR or v == math.floor(v)
        if not (lo <= v <= hi and integral):
            raise ValueError(
                f"reset option state[{i}] ({V.STATE_NAMES[i]}) must lie in [{lo:g}, {hi:g}] "
                f"{unit}, got {v}"
            )
    return state


@dataclass(frozen=True)
class ResetRequest:
    """Checked reset options: the start pose and speed, or a whole ``state``; ``lateral`` is
    ``None`` when not given (``start_noise`` may then draw it)."""

    s: float = 0.0
    lateral: float | None = None
    heading: float = 0.0
    speed: float = 0.0
    state: FloatArray | None = None


def reset_request(
    options: Mapping[str, Any] | None,
    geometry: TrackGeometry,
    params: VehicleParams,
    valid: tuple[str, ...] = RESET_OPTIONS,
) -> ResetRequest:
    """Check ``reset(options=...)`` against the ``valid`` option names and ranges (each error
    names the option and its range; nothing is changed): ``s`` (m), ``heading`` (rad) finite;
    ``lateral`` (m) on the track, ``|lateral| < half width``; ``speed`` in
    ``[0, speed_command_max]`` m/s; ``state`` by :func:`check_start_state`."""
    if options is None:
        return ResetRequest()
    if not isinstance(options, Mapping):
        raise TypeError(f"reset options must be a dict or None, got {type(options).__name__}")
    unknown = set(options) - set(valid)
    if unknown:
        raise ValueError(f"unknown reset option(s) {sorted(map(str, unknown))}; valid: {valid}")
    if "state" in options:
        if len(options) > 1:
            raise ValueError("reset option state sets the whole start; pass it alone")
        return ResetRequest(state=check_start_state(options["state"], geometry, params))
    values = {k: check_real(f"reset option {k}", v) for k, v in options.items()}
    open_area = geometry.open_area
    half = OPEN_AREA_EXTENT if open_area else geometry.course.half_width
    if open_area and abs(values.get("s", 0.0)) > OPEN_AREA_EXTENT:
        raise ValueError(
            f"reset option s must lie within +-{OPEN_AREA_EXTENT:g} m on the open area"
        )
    lateral = values.get("lateral")
    if lateral is not None and not abs(lateral) < half:
        raise ValueError(f"reset option lateral {lateral} m lies off the track (|.| >= {half:g})")
    speed = values.get("speed", 0.0)
    if not 0.0 <= speed <= params.speed_command_max:
        raise ValueError(
            f"reset option speed must lie in [0, {params.speed_command_max}] m/s, got {speed}"
        )
    return ResetRequest(values.get("s", 0.0), lateral, values.get("heading", 0.0), speed)
