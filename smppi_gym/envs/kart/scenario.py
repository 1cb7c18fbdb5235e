"""The physical world of one KartTrack run, built once from the env's keyword arguments.

A :class:`KartScenario` is the course (the circuit or the flat open area), its friction profile
and the vehicle parameters. The env, the vector env, the agent factory, the reference driver, the
oracle model and the figures all take this one value, so nothing builds a throwaway env to fish
these back out.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from smppi_gym.envs.kart.track import (
    SCENARIOS,
    Course,
    FrictionProfile,
    Skidpad,
    friction_profile,
    make_track,
)
from smppi_gym.envs.kart.vehicle import VehicleParams

SCENARIO_KEYS = ("scenario", "mu", "corner_mu", "base_mu", "direction", "open_area", "params")
"""The env keyword arguments that describe the world (the others describe the episode)."""


@dataclass(frozen=True)
class KartScenario:
    """Course, friction and plant of a KartTrack run (see :func:`make_scenario`)."""

    course: Course
    friction: FrictionProfile
    params: VehicleParams

    @property
    def open_area(self) -> bool:
        return isinstance(self.course, Skidpad)


def make_course(
    scenario: str,
    mu: float | None,
    corner_mu: Sequence[float] | None,
    base_mu: float | None,
    direction: str,
    open_area: bool,
) -> tuple[Course, FrictionProfile]:
    """The course and friction profile for the env arguments (``ValueError`` on bad input)."""
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown friction scenario {scenario!r}; valid: {', '.join(SCENARIOS)}")
    if direction not in ("ccw", "cw"):
        raise ValueError(f"direction must be one of 'ccw', 'cw', got {direction!r}")
    if open_area:
        if corner_mu is not None or base_mu is not None:
            raise ValueError("open_area=True has one friction: pass mu=, not corner_mu/base_mu")
        return Skidpad(), friction_profile("uniform", mu=1.0 if mu is None else mu)
    friction = friction_profile(scenario, mu=mu, corner_mu=corner_mu, base_mu=base_mu)
    return make_track(direction), friction  # type: ignore[arg-type]


def make_scenario(
    scenario: str = "validation",
    *,
    mu: float | None = None,
    corner_mu: Sequence[float] | None = None,
    base_mu: float | None = None,
    direction: str = "ccw",
    open_area: bool = False,
    params: VehicleParams | None = None,
) -> KartScenario:
    """The scenario for the env arguments of the same names (``ValueError`` on bad input)."""
    course, friction = make_course(scenario, mu, corner_mu, base_mu, direction, open_area)
    return KartScenario(course, friction, params if params is not None else VehicleParams())


def scenario_from_env_kwargs(env_kwargs: Mapping[str, Any]) -> KartScenario:
    """The scenario of the env that ``gymnasium.make(KartTrack id, **env_kwargs)`` builds; the
    episode's own kwargs (observation, laps, ...) are left to the env."""
    return make_scenario(**{k: v for k, v in env_kwargs.items() if k in SCENARIO_KEYS})
