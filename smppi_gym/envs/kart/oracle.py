"""The oracle dynamics model of the kart: the plant's torch twin with the road friction looked up
where each sampled car is.

An MPC agent that plans with it knows the plant exactly (the control run beside the learned
model). The twin needs mu per car; :class:`FrictionMap` precomputes the friction on a grid over
the track's surroundings (through the exact projection, so the zones follow s) and looks it up by
nearest cell, so a rollout never projects. Near a zone boundary the cell can hold the
neighbouring zone's value, an error of at most half a cell in position.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from smppi_gym.envs.kart.friction import FrictionProfile
from smppi_gym.envs.kart.skidpad import Course
from smppi_gym.envs.kart.vehicle import VehicleParams
from smppi_gym.envs.kart.vehicle_torch import VehicleTwin


class FrictionMap:
    """Road friction on a grid (default 0.5 m) covering the course's cost-map extents.

    Outside the grid (and on the open area, which has no grid) it returns the base friction.
    """

    def __init__(
        self,
        course: Course,
        friction: FrictionProfile,
        *,
        resolution: float = 0.5,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float32,
    ) -> None:
        if not (math.isfinite(resolution) and resolution > 0):
            raise ValueError(f"resolution must be a positive number of metres, got {resolution}")
        self.resolution = float(resolution)
        self.base_mu = float(friction.base_mu)
        cost_map = course.cost_map()
        if cost_map.open_area:
            grid = np.full((1, 1), friction.base_mu)
            self.origin = (0.0, 0.0)
        else:
            ny, nx = cost_map.sdf.shape
            width = (nx - 1) * cost_map.resolution
            height = (ny - 1) * cost_map.resolution
            self.origin = cost_map.origin
            gx = self.origin[0] + self.resolution * np.arange(
                math.ceil(width / self.resolution) + 1
            )
            gy = self.origin[1] + self.resolution * np.arange(
                math.ceil(height / self.resolution) + 1
            )
            grid = course.mu_at_xy(gx[None, :], gy[:, None], friction)
        self.grid = torch.as_tensor(grid, device=device, dtype=dtype)

    def lookup(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Friction at world points ``x, y`` (m, any matching shape)."""
        ny, nx = self.grid.shape
        ix = torch.round((x - self.origin[0]) / self.resolution)
        iy = torch.round((y - self.origin[1]) / self.resolution)
        inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        flat = (iy.clamp(0, ny - 1) * nx + ix.clamp(0, nx - 1)).long()
        values = self.grid.reshape(-1)[flat]
        return torch.where(inside, values, torch.full_like(values, self.base_mu))


class OracleKartModel:
    """``step(states (K, 10), actions (K, 2)) -> (K, 10)``: the twin under the local friction.

    The planning state is the full plant state (the env's ``full`` observation).
    """

    def __init__(
        self,
        course: Course,
        friction: FrictionProfile,
        params: VehicleParams | None = None,
        *,
        resolution: float = 0.5,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float32,
        compile: bool = False,
    ) -> None:
        self.twin = VehicleTwin(params, device=device, dtype=dtype, compile=compile)
        self.friction = FrictionMap(
            course, friction, resolution=resolution, device=device, dtype=dtype
        )

    def step(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        mu = self.friction.lookup(states[:, 0], states[:, 1])
        return self.twin.step(states, actions, mu)
