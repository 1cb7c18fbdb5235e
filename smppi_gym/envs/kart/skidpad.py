"""The flat open area (:class:`Skidpad`) and :data:`Course`, anything the kart env drives on."""

from __future__ import annotations

import math
from typing import TypeAlias

import numpy as np
from numpy.typing import ArrayLike, NDArray

from smppi_gym.envs.kart.cost_map import CostMap
from smppi_gym.envs.kart.friction import CornerZone, FrictionProfile
from smppi_gym.envs.kart.layout import Direction
from smppi_gym.envs.kart.track import Track

FloatArray: TypeAlias = NDArray[np.float64]
IntArray: TypeAlias = NDArray[np.int64]


class Skidpad:
    """A flat open area with no boundaries and one friction, for sliding manoeuvres.

    It mirrors :class:`Track`'s interface so the same env code runs on it: s is the world x and
    the lateral offset the world y (the "centre line" is the x axis, driven towards +x), the
    length and width are infinite, nothing is off the track, and the cost map is 0 everywhere.
    """

    length = math.inf
    width = math.inf
    half_width = math.inf
    direction: Direction = "ccw"
    corner_zones: tuple[CornerZone, ...] = ()

    @property
    def start_pose(self) -> tuple[float, float, float]:
        """``(0, 0, 0)``: the origin, heading +x."""
        return 0.0, 0.0, 0.0

    def reversed(self) -> Skidpad:
        """An open area has no driving direction: itself."""
        return self

    def centerline(self, s: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """The x axis: ``(s, 0, 0, 0)`` of the shape of ``s``."""
        s = np.asarray(s, dtype=np.float64)
        zero = np.zeros_like(s)
        return s.copy(), zero, zero.copy(), zero.copy()

    def to_xy(self, s: ArrayLike, lateral: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """``(s, lateral)`` as world ``(x, y)``."""
        s, lateral = np.broadcast_arrays(np.asarray(s, np.float64), np.asarray(lateral, np.float64))
        return s.copy(), lateral.copy()

    def project(
        self,
        x: ArrayLike,
        y: ArrayLike,
        s_hint: ArrayLike | None = None,
        hint_window: float = 50.0,
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(s, lateral, heading) = (x, y, 0)``; the hint is irrelevant on open ground."""
        x, y = np.broadcast_arrays(np.asarray(x, np.float64), np.asarray(y, np.float64))
        return x.copy(), y.copy(), np.zeros(x.shape)

    def off_track(
        self,
        x: ArrayLike,
        y: ArrayLike,
        s_hint: ArrayLike | None = None,
        hint_window: float = 50.0,
    ) -> NDArray[np.bool_]:
        """Never: all ``False``, broadcast shape."""
        return np.zeros(np.broadcast_shapes(np.shape(x), np.shape(y)), dtype=bool)

    def distance(self, x: ArrayLike, y: ArrayLike) -> FloatArray:
        """Distance (m) to the x axis, ``|y|``, of the broadcast shape."""
        return np.abs(np.broadcast_arrays(np.asarray(x, np.float64), np.asarray(y, np.float64))[1])

    def zone_at(self, s: ArrayLike) -> IntArray:
        """No corner zones: 0 everywhere."""
        return np.zeros(np.shape(s), dtype=np.int64)

    def mu_at(self, s: ArrayLike, friction: FrictionProfile) -> FloatArray:
        """``friction.base_mu`` everywhere; ``friction`` must be uniform (there are no corners to
        give the corner values to, so a cornered profile here is a mistake)."""
        if not friction.is_uniform:
            raise ValueError(
                f"a Skidpad has one friction; got profile {friction.name!r} with corner values, "
                "use friction_profile('uniform', mu=...)"
            )
        return np.full(np.shape(s), friction.base_mu)

    def mu_at_xy(
        self,
        x: ArrayLike,
        y: ArrayLike,
        friction: FrictionProfile,
        s_hint: ArrayLike | None = None,
    ) -> FloatArray:
        """As :meth:`mu_at`, of the broadcast shape of ``x, y``."""
        return self.mu_at(np.broadcast_arrays(np.asarray(x), np.asarray(y))[0], friction)

    def cost_map(self, resolution: float = 0.25, margin: float = 10.0) -> CostMap:
        """M = 0 everywhere (an open-area :class:`CostMap`)."""
        return CostMap(np.full((2, 2), -np.inf), (0.0, 0.0), resolution, open_area=True)


Course: TypeAlias = Track | Skidpad
"""Anything the kart env can drive on."""
