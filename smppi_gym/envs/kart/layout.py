"""The kart circuit's layout: its pieces (:class:`Segment`), its corners and its closed loop.

The circuit stands in for the KART 2000 track of Kim et al. (RA-L 2022, section V): 1016 m long,
8 m wide, four sharp hairpins and two moderate corners. Three of its six straights are solved
(:func:`solve_straights`) so that the loop closes at that length; :func:`kart_segments` gives the
result, which :class:`~smppi_gym.envs.kart.track.Track` turns into geometry.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, TypeAlias

import numpy as np

Direction: TypeAlias = Literal["ccw", "cw"]
"""Driving sense: ``"ccw"`` the layout's own, ``"cw"`` the layout driven in reverse."""

TRACK_WIDTH = 8.0
"""Track width (m)."""
TRACK_LENGTH = 1016.0
"""Centre-line length of the kart circuit (m)."""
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
