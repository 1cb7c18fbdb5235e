"""Random per-corner friction at each reset, for training on frictions other than the held-out
validation profile (the SAC baseline of the kart study; ``agents/sac.toml``'s
``training.wrapper``).

KartTrack builds its friction once, at construction, so the wrapper rebuilds the env (with
``gymnasium.make`` from the wrapped env's spec, keeping its other kwargs and its step limit) under
a freshly drawn ``scenario = "custom"`` profile at every reset. Draws come from the wrapper's own
generator, seeded by ``reset(seed=...)``. Each value is drawn uniformly from its range, or, with
``grid_step``, from the grid ``low, low + step, ..., high`` of that range. A draw within
``min_distance`` (max-norm over the six corners and the base friction) of a held-out profile is
drawn again. The max-norm alone holds out little: with uniform ranges it rejects about 0.04 % of
draws, and each corner is drawn near a held-out value (0.45, ..., 0.95) as often as anywhere
else. A grid that contains no held-out corner value (checked when the wrapper is built) makes every
corner differ from every held-out corner, e.g. ``{0.3, 0.4, ..., 1.0}`` against the validation
corners' ``x.x5``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from smppi_gym.envs.kart.friction import N_CORNERS, friction_profile

HELD_OUT = ("validation",)
"""The named friction scenarios a drawn profile must stay away from."""
MAX_DRAWS = 1000
GRID_DECIMALS = 9
"""Grid values are rounded to this many decimals, so ``0.3 + 0.1`` is drawn as ``0.4``."""


def _check_range(name: str, value: Any) -> tuple[float, float]:
    if (
        not isinstance(value, Sequence)
        or isinstance(value, str)
        or len(value) != 2
        or not all(isinstance(v, (int, float)) and np.isfinite(v) for v in value)
        or not 0.0 < float(value[0]) <= float(value[1])
    ):
        raise ValueError(f"{name} must be [low, high] with 0 < low <= high, got {value!r}")
    return float(value[0]), float(value[1])


def friction_grid(name: str, bounds: tuple[float, float], step: float) -> np.ndarray:
    """The grid ``low, low + step, ..., high`` ``(K,)`` of ``bounds``; ``ValueError`` naming
    ``name`` unless ``step`` divides ``high - low``."""
    low, high = bounds
    count = (high - low) / step
    if abs(count - round(count)) > 1e-6:
        raise ValueError(
            f"grid_step {step} must divide {name}'s range {list(bounds)} into whole steps"
        )
    return np.round(low + step * np.arange(round(count) + 1), GRID_DECIMALS)


def held_out_profiles(names: Sequence[str] = HELD_OUT) -> np.ndarray:
    """The held-out profiles as rows ``[corner_mu (6), base_mu]`` ``(len(names), 7)``."""
    rows = []
    for name in names:
        f = friction_profile(name)
        rows.append([*f.corner_mu, f.base_mu])
    return np.asarray(rows, dtype=np.float64).reshape(len(rows), N_CORNERS + 1)


def draw_friction(
    rng: np.random.Generator,
    corner_mu: tuple[float, float],
    base_mu: tuple[float, float],
    held_out: np.ndarray,
    min_distance: float,
    grid_step: float | None = None,
) -> tuple[list[float], float]:
    """Per-corner and base friction drawn uniformly from the ranges (or, with ``grid_step``,
    from their grids: :func:`friction_grid`), at least ``min_distance`` (max-norm) from every
    row of ``held_out`` ``(P, 7)``; ``ValueError`` if 1000 draws fail."""
    if grid_step is not None:
        corner_grid = friction_grid("corner_mu", corner_mu, grid_step)
        base_grid = friction_grid("base_mu", base_mu, grid_step)
    for _ in range(MAX_DRAWS):
        if grid_step is None:
            corners = rng.uniform(*corner_mu, size=N_CORNERS)
            base = float(rng.uniform(*base_mu))
        else:
            corners = rng.choice(corner_grid, size=N_CORNERS)
            base = float(rng.choice(base_grid))
        row = np.append(corners, base)
        if held_out.size == 0 or np.abs(held_out - row).max(axis=1).min() >= min_distance:
            return corners.tolist(), base
    raise ValueError(
        f"no friction draw in corner_mu {corner_mu}, base_mu {base_mu} lies {min_distance} "
        f"from the held-out profiles in {MAX_DRAWS} tries; widen the ranges"
    )


class RandomCornerFriction(gym.Wrapper):
    """A KartTrack env whose friction is redrawn at each reset (see the module docstring).

    Args:
        env: a KartTrack env made by ``gymnasium.make`` (its spec gives the kwargs to rebuild).
        corner_mu: ``[low, high]`` of each corner's friction (default 0.4 .. 1.0, around the
            validation corners' 0.45 .. 0.95).
        base_mu: ``[low, high]`` of the friction off the corners (default 0.6 .. 1.0).
        min_distance: the smallest max-norm distance to a held-out profile (default 0.1).
        held_out: names of the held-out friction scenarios (default ``("validation",)``).
        grid_step: draw every value from its range's grid ``low, low + step, ..., high``
            instead of uniformly (default ``None``: uniform). ``ValueError`` if the step does not
            divide a range or a corner grid holds a held-out profile's corner value: on such a
            grid no corner is ever trained at a held-out value.
    """

    def __init__(
        self,
        env: gym.Env,
        corner_mu: Sequence[float] = (0.4, 1.0),
        base_mu: Sequence[float] = (0.6, 1.0),
        min_distance: float = 0.1,
        held_out: Sequence[str] = HELD_OUT,
        grid_step: float | None = None,
    ) -> None:
        super().__init__(env)
        if env.spec is None:
            raise ValueError("RandomCornerFriction needs an env made by gymnasium.make (a spec)")
        if not isinstance(min_distance, (int, float)) or not min_distance >= 0.0:
            raise ValueError(f"min_distance must be a number >= 0, got {min_distance!r}")
        self.corner_mu = _check_range("corner_mu", corner_mu)
        self.base_mu = _check_range("base_mu", base_mu)
        self.min_distance = float(min_distance)
        self.held_out = held_out_profiles(tuple(held_out))
        self.grid_step: float | None = None
        if grid_step is not None:
            if not isinstance(grid_step, (int, float)) or not 0.0 < grid_step < np.inf:
                raise ValueError(f"grid_step must be a number > 0 or None, got {grid_step!r}")
            self.grid_step = float(grid_step)
            grid = friction_grid("corner_mu", self.corner_mu, self.grid_step)
            friction_grid("base_mu", self.base_mu, self.grid_step)
            on_grid = sorted(
                {
                    float(mu)
                    for mu in self.held_out[:, :N_CORNERS].ravel()
                    if np.isclose(grid, mu).any()
                }
            )
            if on_grid:
                raise ValueError(
                    f"grid_step {grid_step} puts the held-out corner friction {on_grid} on "
                    f"corner_mu's grid {grid.tolist()}; shift or narrow the range"
                )
        self._spec = env.spec
        self._rng = np.random.default_rng()
        self.current: tuple[list[float], float] | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        corners, base = draw_friction(
            self._rng,
            self.corner_mu,
            self.base_mu,
            self.held_out,
            self.min_distance,
            self.grid_step,
        )
        spec = self._spec
        world = {k: v for k, v in spec.kwargs.items() if k not in ("scenario", "mu")}
        world.update(scenario="custom", corner_mu=corners, base_mu=base)
        self.env.close()
        self.env = gym.make(
            spec.id,
            max_episode_steps=spec.max_episode_steps,
            disable_env_checker=True,
            **world,
        )
        self.current = (corners, base)
        return self.env.reset(seed=seed, options=options)
