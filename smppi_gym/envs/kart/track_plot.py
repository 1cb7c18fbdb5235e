"""Drawing of the kart circuit on matplotlib axes, coloured by friction."""

from __future__ import annotations

import itertools
import math
from typing import TYPE_CHECKING

import numpy as np

from smppi_gym.envs.kart.friction import FrictionProfile, friction_profile
from smppi_gym.envs.kart.track import Track

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.cm import ScalarMappable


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
