"""The paper's cost map M (1 outside the track, 0 inside) as a signed-distance grid.

:class:`CostMap` interpolates the grid bilinearly in numpy (through the compiled
:func:`signed_distance_at`, which the kart cost's CPU kernel calls too), :class:`TorchCostMap` does
the same in batched torch. :meth:`smppi_gym.envs.kart.track.Track.cost_map` builds and caches them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, TypeAlias

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:
    import torch

FloatArray: TypeAlias = NDArray[np.float64]


@numba.njit(cache=True, inline="always")
def signed_distance_at(
    x: float, y: float, sdf: FloatArray, x0: float, y0: float, resolution: float
) -> float:
    """:meth:`CostMap.signed_distance` at one point (m): bilinear inside the grid, the nearest
    grid value plus the distance to it beyond, ``+inf`` for a non-finite position. Compiled, so
    numpy callers and the kart cost's CPU kernel share this one interpolation."""
    ny, nx = sdf.shape
    gx, gy = (x - x0) / resolution, (y - y0) / resolution
    # A NaN position becomes infinitely far off the grid, so it counts as off the track.
    gx = -np.inf if np.isnan(gx) else gx
    gy = -np.inf if np.isnan(gy) else gy
    cx, cy = min(max(gx, 0.0), nx - 1.0), min(max(gy, 0.0), ny - 1.0)
    i, j = min(math.floor(cx), nx - 2.0), min(math.floor(cy), ny - 2.0)
    fx, fy = cx - i, cy - j
    ii, jj = int(i), int(j)
    value = (1.0 - fy) * ((1.0 - fx) * sdf[jj, ii] + fx * sdf[jj, ii + 1]) + fy * (
        (1.0 - fx) * sdf[jj + 1, ii] + fx * sdf[jj + 1, ii + 1]
    )
    if gx == cx and gy == cy:  # inside the grid: hypot(0, 0) = 0, a libm call saved
        return value
    return value + resolution * math.hypot(gx - cx, gy - cy)


@numba.njit(cache=True)
def _signed_distances(
    x: FloatArray,
    y: FloatArray,
    out: FloatArray,
    sdf: FloatArray,
    x0: float,
    y0: float,
    resolution: float,
) -> None:
    for n in range(x.shape[0]):
        out[n] = signed_distance_at(x[n], y[n], sdf, x0, y0, resolution)


@dataclass(frozen=True, eq=False)
class CostMap:
    """The map M (1 outside the track, 0 inside) from a signed-distance grid.

    Attributes:
        sdf: signed distance to the nearest track edge (m), negative inside, shape (ny, nx);
            ``sdf[j, i]`` belongs to the point ``(origin[0] + i * resolution,
            origin[1] + j * resolution)``.
        origin: world position of ``sdf[0, 0]`` (m).
        resolution: grid spacing (m).
        open_area: no boundaries at all (the :class:`Skidpad`): the distance is -inf everywhere.

    Between grid points the distance is interpolated bilinearly; beyond the grid it is the value
    at the nearest grid point plus the distance to it, so it stays positive (off the track), and a
    non-finite position is infinitely far. M = 1 where the interpolated distance is > 0.
    """

    sdf: FloatArray
    origin: tuple[float, float]
    resolution: float
    open_area: bool = False

    def signed_distance(self, x: ArrayLike, y: ArrayLike) -> FloatArray:
        """Interpolated signed distance (m) at world points (m); broadcast shape."""
        x, y = np.broadcast_arrays(np.asarray(x, np.float64), np.asarray(y, np.float64))
        if self.open_area:
            return np.full(x.shape, -np.inf)
        out = np.empty(x.shape)
        _signed_distances(
            x.ravel(), y.ravel(), out.reshape(-1), self.sdf, *self.origin, self.resolution
        )
        return out

    def lookup(self, x: ArrayLike, y: ArrayLike) -> FloatArray:
        """M at world points (m): 1.0 outside the track, 0.0 inside; broadcast shape."""
        return (self.signed_distance(x, y) > 0.0).astype(np.float64)

    def to_torch(
        self, device: torch.device | str | None = None, dtype: torch.dtype | None = None
    ) -> TorchCostMap:
        """A batched torch copy on ``device`` in ``dtype`` (default float32)."""
        import torch

        return TorchCostMap(
            torch.tensor(self.sdf, dtype=dtype or torch.float32, device=device),
            self.origin,
            self.resolution,
            self.open_area,
        )


class TorchCostMap:
    """:class:`CostMap` on a torch device: the same interpolation in pure tensor ops.

    Inputs of any shape (broadcast together) are cast to the map's dtype and must be on its device.
    """

    def __init__(
        self,
        sdf: torch.Tensor,
        origin: tuple[float, float],
        resolution: float,
        open_area: bool = False,
    ) -> None:
        self.sdf = sdf
        self.origin = (float(origin[0]), float(origin[1]))
        self.resolution = float(resolution)
        self.open_area = open_area
        self._flat = sdf.reshape(-1)

    @property
    def device(self) -> torch.device:
        """Where the grid lives."""
        return self.sdf.device

    @property
    def dtype(self) -> torch.dtype:
        """The grid's (and the results') dtype."""
        return self.sdf.dtype

    def signed_distance(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Interpolated signed distance (m, negative inside) at world points (m)."""
        import torch

        x, y = torch.broadcast_tensors(x.to(self.dtype), y.to(self.dtype))
        if self.open_area:
            return torch.full_like(x, -math.inf)
        ny, nx = self.sdf.shape
        gx, gy = (
            torch.nan_to_num(
                (v - o) / self.resolution, nan=-math.inf, posinf=math.inf, neginf=-math.inf
            )
            for v, o in ((x, self.origin[0]), (y, self.origin[1]))
        )
        cx, cy = gx.clamp(0.0, nx - 1), gy.clamp(0.0, ny - 1)
        i = cx.floor().clamp(max=nx - 2)
        j = cy.floor().clamp(max=ny - 2)
        fx, fy = cx - i, cy - j
        k = j.long() * nx + i.long()
        flat = self._flat
        value = (1.0 - fy) * ((1.0 - fx) * flat[k] + fx * flat[k + 1]) + fy * (
            (1.0 - fx) * flat[k + nx] + fx * flat[k + nx + 1]
        )
        return value + self.resolution * torch.hypot(gx - cx, gy - cy)

    def lookup(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """M at world points (m): 1.0 outside the track, 0.0 inside, in the map's dtype."""
        return (self.signed_distance(x, y) > 0.0).to(self.dtype)
