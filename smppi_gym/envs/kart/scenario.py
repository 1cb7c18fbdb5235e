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

import numpy as np

from smppi_gym.envs.kart.checks import check_bool, check_choice, check_real
from smppi_gym.envs.kart.friction import SCENARIOS, FrictionProfile, friction_profile
from smppi_gym.envs.kart.skidpad import Course, Skidpad
from smppi_gym.envs.kart.track import Track, make_track
from smppi_gym.envs.kart.vehicle import VehicleParams

SCENARIO_KEYS = ("scenario", "mu", "corner_mu", "base_mu", "direction", "open_area", "params")
"""The env keyword arguments that describe the world (the others describe the episode)."""


@dataclass(frozen=True)
class KartScenario:
    """Course, friction and plant of a KartTrack run (see :func:`make_scenario`)."""

    course: Course
    friction: FrictionProfile
    params: VehicleParams

    def __post_init__(self) -> None:
        if not isinstance(self.course, Track | Skidpad):
            raise TypeError(
                f"course must be a Track or a Skidpad, got {type(self.course).__name__}"
            )
        if not isinstance(self.friction, FrictionProfile):
            raise TypeError(f"friction must be a FrictionProfile, got {self.friction!r}")
        if not isinstance(self.params, VehicleParams):
            raise TypeError(f"params must be a VehicleParams, got {self.params!r}")
        check_friction_range(self.friction, self.params)

    @property
    def open_area(self) -> bool:
        return isinstance(self.course, Skidpad)


def check_friction_range(friction: FrictionProfile, params: VehicleParams) -> None:
    """``ValueError`` naming the field (``mu`` of a uniform profile, else ``base_mu`` or
    ``corner_mu[i]``) unless every friction lies in ``[params.mu_min, params.mu_max]``: the car
    model clips mu to that range, so a value outside it would be reported but not driven on."""
    lo, hi = params.mu_min, params.mu_max
    uniform = friction.name == "uniform"
    fields = [("base_mu", friction.base_mu)]
    fields += [(f"corner_mu[{i}]", mu) for i, mu in enumerate(friction.corner_mu)]
    for name, mu in fields:
        if not lo <= mu <= hi:
            raise ValueError(
                f"{'mu' if uniform else name} must lie in [{lo}, {hi}] (VehicleParams.mu_min .. "
                f"mu_max, the range the car model covers), got {mu}"
            )


def make_course(
    scenario: str,
    mu: float | None,
    corner_mu: Sequence[float] | None,
    base_mu: float | None,
    direction: str,
    open_area: bool,
) -> tuple[Course, FrictionProfile]:
    """The course and friction profile for the env arguments (``ValueError``/``TypeError`` naming
    the field on bad input)."""
    if not isinstance(scenario, str) or scenario not in SCENARIOS:
        raise ValueError(f"unknown friction scenario {scenario!r}; valid: {', '.join(SCENARIOS)}")
    check_choice("direction", direction, ("ccw", "cw"))
    for name, value in (("mu", mu), ("base_mu", base_mu)):
        if value is not None:
            check_real(name, value)
    if corner_mu is not None:
        if isinstance(corner_mu, str | bytes) or not isinstance(corner_mu, Sequence | np.ndarray):
            raise TypeError(f"corner_mu must be a sequence of 6 numbers, got {corner_mu!r}")
        for i, value in enumerate(corner_mu):
            check_real(f"corner_mu[{i}]", value)
    if check_bool("open_area", open_area):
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
    """The scenario for the env arguments of the same names (``ValueError``/``TypeError`` naming
    the field on bad input, friction outside ``[params.mu_min, params.mu_max]`` included)."""
    if params is not None and not isinstance(params, VehicleParams):
        raise TypeError(f"params must be a VehicleParams or None, got {params!r}")
    course, friction = make_course(scenario, mu, corner_mu, base_mu, direction, open_area)
    return KartScenario(course, friction, params if params is not None else VehicleParams())


def scenario_from_env_kwargs(env_kwargs: Mapping[str, Any]) -> KartScenario:
    """The scenario of the env that ``gymnasium.make(KartTrack id, **env_kwargs)`` builds; the
    episode's own kwargs (observation, laps, ...) are left to the env."""
    return make_scenario(**{k: v for k, v in env_kwargs.items() if k in SCENARIO_KEYS})


def scenario_argument(scenario: str | KartScenario, **world_kwargs: Any) -> KartScenario:
    """The env's :class:`KartScenario`: ``scenario`` itself, or built by :func:`make_scenario`
    from the friction scenario name and the world keyword arguments (``ValueError`` when a
    :class:`KartScenario` comes with world arguments other than their defaults)."""
    if isinstance(scenario, KartScenario):
        defaults = {"direction": "ccw", "open_area": False}
        given = sorted(k for k, v in world_kwargs.items() if v is not None and v != defaults.get(k))
        if given:
            raise ValueError(f"scenario=KartScenario(...) already holds {given}; pass them in it")
        return scenario
    return make_scenario(scenario, **world_kwargs)


class ScenarioAttributes:
    """``course``, ``friction``, ``params`` and ``open_area`` read from ``self.scenario``: the
    single and the vector env expose their world the same way."""

    scenario: KartScenario

    @property
    def course(self) -> Course:
        return self.scenario.course

    @property
    def friction(self) -> FrictionProfile:
        return self.scenario.friction

    @property
    def params(self) -> VehicleParams:
        return self.scenario.params

    @property
    def open_area(self) -> bool:
        return self.scenario.open_area
