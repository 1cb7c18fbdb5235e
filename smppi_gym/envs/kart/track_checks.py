"""Checks of the kart circuit: the cost map's error against the exact off-track rule, and the
difficulty table (per corner, the grip-limited speed of the widest line)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from smppi_gym.envs.kart.cost_map import CostMap
from smppi_gym.envs.kart.friction import FrictionProfile
from smppi_gym.envs.kart.track import Track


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
    """One row of the difficulty check (docs/track.md, "Difficulty check").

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
