"""Lap and corner timing of one KartTrack car: lap times, corner traversals, the episode summary.

The rules (see :mod:`smppi_gym.envs.kart.env`): a lap completes when the progress since the lap's
start reaches the track length; a corner *traversal* is entering a friction zone at its start and
leaving it forward at its end; lap and corner times are interpolated linearly inside the step. With
a change of friction from lap N on, the time lap N started (the line crossing that completed lap
N - 1) is recorded as ``friction_change_time``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from smppi_gym.envs.kart.geometry import TrackGeometry, jit

SLIP_SPEED_FLOOR = 0.5
"""m/s, floor of |v_x| in the reported slip angle ``-atan2(v_y, max(|v_x|, floor))``: the
kart cost's ``KartCostWeights.min_speed``, so that a car at rest reads 0, not about 90 deg."""


@jit
def slip_angle(v_x: float, v_y: float) -> float:
    """The body slip angle (rad) ``-atan2(v_y, max(|v_x|, SLIP_SPEED_FLOOR))``."""
    return -math.atan2(v_y, max(abs(v_x), SLIP_SPEED_FLOOR))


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


class EpisodeTiming:
    """Lap times, corner traversals, the largest slip, the off-track events of one car and the
    time its friction changed.

    Args:
        geometry: the course's :class:`TrackGeometry`.
        dt: control step (s).
        change_lap: the lap (from 1) whose start switches the friction, ``None``: no change.
    """

    def __init__(self, geometry: TrackGeometry, dt: float, change_lap: int | None = None) -> None:
        self.geometry = geometry
        self.dt = dt
        self.change_lap = change_lap
        self.start(0)

    def start(self, zone: int) -> None:
        """A new episode at time 0 with the car in friction ``zone``."""
        self.lap_times: list[float] = []
        self.traversals: list[Traversal] = []
        self.off_track_events: list[dict[str, float]] = []
        self.max_slip = 0.0
        self.friction_change_time: float | None = None
        self.restart_lap(zone, 0.0)

    def restart_lap(self, zone: int, time: float) -> None:
        """The lap restarts at ``time`` (s) in ``zone`` (the off-track rule); no traversal is
        open."""
        self._zone = zone
        self._trav: list[float] | None = None
        self._lap_start = time

    def record(
        self,
        t_prev: float,
        time: float,
        s_prev: float,
        arrived: Sequence[float],
        laps_before: int,
        off: bool,
        lap_rest: float | None,
    ) -> None:
        """One step from ``t_prev`` to ``time`` (s) and from ``s_prev`` (m) to ``arrived`` =
        ``(s, lateral, delta, v_x, v_y)``, where the car left the track if ``off``.
        ``laps_before``: laps done before the step; ``lap_rest``: the progress (m) into the next
        lap when the step completed one, else ``None``. An off-track step abandons the open
        traversal; the caller restarts the lap if the car is put back."""
        s, lat, delta, v_x, v_y = arrived
        slip = abs(slip_angle(v_x, v_y))
        if slip > self.max_slip:
            self.max_slip = slip
        g = self.geometry
        if off:
            event = {"time": time, "s": s, "lateral": lat, "corner": float(g.zone(s))}
            self.off_track_events.append(event)
            self.restart_lap(g.zone(s), self._lap_start)
            return
        self._corners(s_prev, s, delta, t_prev, math.hypot(v_x, v_y), slip, laps_before)
        if lap_rest is not None:
            frac = 1.0 - lap_rest / delta if delta > 0.0 else 1.0
            t_line = t_prev + frac * self.dt
            self.lap_times.append(t_line - self._lap_start)
            self._lap_start = t_line
            if self.change_lap is not None and len(self.lap_times) == self.change_lap - 1:
                self.friction_change_time = t_line

    def _corners(
        self,
        s_prev: float,
        s: float,
        delta: float,
        t_prev: float,
        speed: float,
        slip: float,
        lap: int,
    ) -> None:
        g = self.geometry
        if g.open_area:
            return
        zone = g.zone(s)
        if zone == self._zone:
            if self._trav is not None:
                self._trav[1] = min(self._trav[1], speed)
                self._trav[2] = max(self._trav[2], slip)
            return
        length = g.length
        old, self._zone = self._zone, zone
        if old != 0 and self._trav is not None:
            start, span = g.zones[old - 1]
            if span <= (s - start) % length < span + 0.5 * length and delta > 0.0:
                end = (start + span) % length
                frac = (0.5 * length - (0.5 * length - (end - s_prev)) % length) / delta
                entry, min_v, max_slip = self._trav
                exit_time = t_prev + min(max(frac, 0.0), 1.0) * self.dt
                self.traversals.append(Traversal(old, lap, entry, exit_time, min_v, max_slip))
        self._trav = None
        if zone != 0:
            start, span = g.zones[zone - 1]
            into = (s - start) % length
            if into < 0.5 * span and delta > 0.0:
                frac = 1.0 - into / delta
                self._trav = [t_prev + min(max(frac, 0.0), 1.0) * self.dt, speed, slip]

    def summary(self, laps: int, resets: int, time: float) -> dict[str, Any]:
        """:func:`summarize` of the episode so far, with the ``off_track_events`` and the
        ``friction_change_time`` (s; ``None`` without a change or before it)."""
        out = summarize(laps, self.lap_times, self.traversals, resets, self.max_slip, time)
        out["off_track_events"] = [dict(e) for e in self.off_track_events]
        out["friction_change_time"] = self.friction_change_time
        return out
