"""Road friction of the kart circuit by position: one zone per corner, for named scenarios.

:class:`CornerZone` is a corner's arc and friction zone along s (built by
:class:`~smppi_gym.envs.kart.track.Track`), :class:`FrictionProfile` a coefficient per zone, and
:func:`friction_profile` the named scenarios (the paper's validation friction, its appendix's, a
uniform one, a custom one).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypeAlias

import numpy as np
from numpy.typing import NDArray

FloatArray: TypeAlias = NDArray[np.float64]

N_CORNERS = 6


@dataclass(frozen=True)
class CornerZone:
    """A corner's arc and its friction zone, in the s of one driving direction (m).

    ``zone_start`` may be negative and ``zone_end`` may exceed the track length where the zone
    wraps past s = 0; membership is ``(s - zone_start) mod L < zone_end - zone_start``.
    """

    corner_id: int
    arc_start: float
    arc_end: float
    zone_start: float
    zone_end: float
    radius: float
    turn: float


@dataclass(frozen=True)
class FrictionProfile:
    """Road friction: one coefficient per corner zone and one elsewhere.

    Attributes:
        corner_mu: friction in the zones of corners 1..6 (6 floats > 0).
        base_mu: friction everywhere else (> 0).
        name: the scenario it came from.
    """

    corner_mu: tuple[float, ...]
    base_mu: float
    name: str = "custom"

    def __post_init__(self) -> None:
        corner_mu = tuple(float(mu) for mu in self.corner_mu)
        if len(corner_mu) != N_CORNERS:
            raise ValueError(f"corner_mu: {N_CORNERS} values expected, got {len(corner_mu)}")
        for i, mu in enumerate(corner_mu):
            _check_mu(f"corner_mu[{i}]", mu)
        _check_mu("base_mu", self.base_mu)
        object.__setattr__(self, "corner_mu", corner_mu)
        object.__setattr__(self, "base_mu", float(self.base_mu))

    @property
    def is_uniform(self) -> bool:
        """Whether every zone has the base friction."""
        return all(mu == self.base_mu for mu in self.corner_mu)

    def zone_mu(self) -> FloatArray:
        """Friction indexed by zone id, shape (7,): ``[base_mu, mu_C1, ..., mu_C6]``."""
        return np.array((self.base_mu, *self.corner_mu))


def _check_mu(name: str, mu: float) -> None:
    if not (math.isfinite(mu) and mu > 0.0):
        raise ValueError(f"{name} must be finite and > 0, got {mu}")


_PRESETS: dict[str, tuple[tuple[float, ...], float]] = {
    "validation": ((0.95, 0.85, 0.75, 0.65, 0.55, 0.45), 0.8),
    "appendix": ((1.0, 0.95, 0.9, 0.85, 0.8, 0.75), 0.9),
}
SCENARIOS: tuple[str, ...] = ("validation", "appendix", "uniform", "custom")


def friction_profile(
    scenario: str = "validation",
    *,
    mu: float | None = None,
    corner_mu: Sequence[float] | None = None,
    base_mu: float | None = None,
) -> FrictionProfile:
    """A named friction scenario.

    Args:
        scenario: ``"validation"`` (paper: corners [0.95, 0.85, 0.75, 0.65, 0.55, 0.45], 0.8
            elsewhere), ``"appendix"`` ([1.0, 0.95, 0.9, 0.85, 0.8, 0.75], 0.9 elsewhere),
            ``"uniform"`` (``mu`` everywhere) or ``"custom"`` (``corner_mu`` and ``base_mu``).
        mu: the single coefficient of ``"uniform"``; not accepted by the others.
        corner_mu: 6 corner coefficients; overrides a preset's, required by ``"custom"``.
        base_mu: the coefficient off the corners; overrides a preset's, required by ``"custom"``.

    Raises:
        ValueError: unknown scenario, missing or misplaced keyword, ``corner_mu`` not of length 6,
            or a coefficient that is not finite and > 0.
    """
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown friction scenario {scenario!r}; valid: {', '.join(SCENARIOS)}")
    if scenario == "uniform":
        if mu is None:
            raise ValueError("scenario 'uniform' needs the keyword mu")
        if corner_mu is not None or base_mu is not None:
            raise ValueError("scenario 'uniform' takes mu only, not corner_mu or base_mu")
        _check_mu("mu", mu)
        return FrictionProfile((mu,) * N_CORNERS, mu, "uniform")
    if mu is not None:
        raise ValueError(f"mu is for scenario 'uniform'; {scenario!r} takes corner_mu/base_mu")
    if scenario == "custom":
        if corner_mu is None or base_mu is None:
            raise ValueError("scenario 'custom' needs both corner_mu and base_mu")
        return FrictionProfile(tuple(corner_mu), base_mu, "custom")
    preset_corners, preset_base = _PRESETS[scenario]
    overridden = corner_mu is not None or base_mu is not None
    return FrictionProfile(
        tuple(preset_corners if corner_mu is None else corner_mu),
        preset_base if base_mu is None else base_mu,
        f"{scenario}+custom" if overridden else scenario,
    )
