"""The numpy ``rgb_array`` backend of KartTrack-v0 and the trajectory plot of the reports.

The track is drawn once per (course, friction, size) by matplotlib (Agg) into a cached background;
each frame then paints the recent path and the car with numpy. :func:`frame_extent` is the world
window both render backends share, so their frames match.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from smppi_gym.envs.kart.friction import FrictionProfile
from smppi_gym.envs.kart.skidpad import Course
from smppi_gym.envs.kart.track import Track
from smppi_gym.envs.kart.track_plot import plot_track
from smppi_gym.envs.kart.vehicle import VehicleParams

if TYPE_CHECKING:
    from matplotlib.axes import Axes

FloatArray = NDArray[np.float64]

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


class NumpyRenderer:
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
