"""The physical world of one KartTrack run, built once from the env's keyword arguments.

A :class:`KartScenario` is the course (the circuit or the flat open area), its friction profile,
an optional change of friction from the start of a given lap (:class:`FrictionChange`, not in the
paper) and the vehicle parameters. The env, the vector env, the agent factory, the reference
driver, the oracle model and the figures all take this one value, so nothing builds a throwaway
env to fish these back out.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from smppi_gym.envs.kart.checks import check_bool, check_choice, check_count, check_real
from smppi_gym.envs.kart.friction import SCENARIOS, FrictionProfile, friction_profile
from smppi_gym.envs.kart.skidpad import Course, Skidpad
from smppi_gym.envs.kart.track import Track, make_track
from smppi_gym.envs.kart.vehicle import VehicleParams

SCENARIO_KEYS = (
    "scenario",
    "mu",
    "corner_mu",
    "base_mu",
    "direction",
    "open_area",
    "params",
    "friction_change",
)
"""The env keyword arguments that describe the world (the others describe the episode)."""
FRICTION_CHANGE_KEYS = ("lap", "scenario", "mu", "corner_mu", "base_mu")
"""The keys of the ``friction_change`` env argument (a mapping)."""


@dataclass(frozen=True)
class FrictionChange:
    """A second friction profile in force from the start of lap ``lap`` (counted from 1) to the
    end of the episode (not in the paper).

    The switch is a function of the laps completed: the car drives on ``friction`` once it has
    completed ``lap - 1`` laps, so an off-track reset (which keeps the completed laps) leaves it
    in the new friction, and a new episode starts in the first one again.

    Attributes:
        lap: the first lap (>= 2) driven on ``friction``.
        friction: the profile in force from then on.
    """

    lap: int
    friction: FrictionProfile

    def __post_init__(self) -> None:
        check_count("friction_change.lap", self.lap, minimum=2)
        if not isinstance(self.friction, FrictionProfile):
            raise TypeError(
                f"friction_change.friction must be a FrictionProfile, got {self.friction!r}"
            )

    @property
    def laps_done(self) -> int:
        """Completed laps from which :attr:`friction` is in force (``lap - 1``)."""
        return self.lap - 1


@dataclass(frozen=True)
class KartScenario:
    """Course, friction (and its optional change) and plant of a KartTrack run (see
    :func:`make_scenario`)."""

    course: Course
    friction: FrictionProfile
    params: VehicleParams
    friction_change: FrictionChange | None = None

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
        change = self.friction_change
        if change is not None:
            if not isinstance(change, FrictionChange):
                raise TypeError(f"friction_change must be a FrictionChange or None, got {change!r}")
            if self.open_area:
                raise ValueError("friction_change applies to the circuit, not to open_area=True")
            check_friction_range(change.friction, self.params, "friction_change.")

    @property
    def open_area(self) -> bool:
        return isinstance(self.course, Skidpad)

    @property
    def profiles(self) -> tuple[FrictionProfile, ...]:
        """The friction profiles by index: ``friction`` (0), then the change's (1) if any."""
        change = self.friction_change
        return (self.friction,) if change is None else (self.friction, change.friction)

    def profile_index(self, laps_done: int) -> int:
        """Index into :attr:`profiles` of the friction in force after ``laps_done`` laps."""
        change = self.friction_change
        return int(change is not None and laps_done >= change.laps_done)

    def check_laps(self, n_laps: int) -> None:
        """``ValueError`` when the friction change's lap lies beyond the episode's ``n_laps``
        (the change would never happen)."""
        change = self.friction_change
        if change is not None and change.lap > n_laps:
            raise ValueError(
                f"friction_change.lap must lie in [2, n_laps = {n_laps}] (the change would "
                f"never happen), got {change.lap}"
            )


def check_friction_range(
    friction: FrictionProfile, params: VehicleParams, prefix: str = ""
) -> None:
    """``ValueError`` naming the field (``mu`` of a uniform profile, else ``base_mu`` or
    ``corner_mu[i]``, after ``prefix``) unless every friction lies in ``[params.mu_min,
    params.mu_max]``: the car model clips mu to that range, so a value outside it would be
    reported but not driven on."""
    lo, hi = params.mu_min, params.mu_max
    uniform = friction.name == "uniform"
    fields = [("base_mu", friction.base_mu)]
    fields += [(f"corner_mu[{i}]", mu) for i, mu in enumerate(friction.corner_mu)]
    for name, mu in fields:
        if not lo <= mu <= hi:
            raise ValueError(
                f"{prefix}{'mu' if uniform else name} must lie in [{lo}, {hi}] "
                f"(VehicleParams.mu_min .. mu_max, the range the car model covers), got {mu}"
            )


def _check_corner_mu(name: str, corner_mu: Any) -> None:
    if isinstance(corner_mu, str | bytes) or not isinstance(corner_mu, Sequence | np.ndarray):
        raise TypeError(f"{name} must be a sequence of 6 numbers, got {corner_mu!r}")
    for i, value in enumerate(corner_mu):
        check_real(f"{name}[{i}]", value)


def friction_change_argument(value: Any) -> FrictionChange | None:
    """The env argument ``friction_change``: ``None``, a :class:`FrictionChange`, or a mapping
    ``{"lap": N, "scenario": ..., "mu" | "corner_mu" | "base_mu": ...}`` whose friction keys
    are those of :func:`~smppi_gym.envs.kart.track.friction_profile` (``scenario`` defaults to
    ``"custom"``). ``TypeError``/``ValueError`` naming the field on bad input."""
    if value is None or isinstance(value, FrictionChange):
        return value
    if not isinstance(value, Mapping):
        raise TypeError(
            "friction_change must be a mapping {lap, scenario, mu | corner_mu, base_mu} or "
            f"None, got {value!r}"
        )
    unknown = sorted(set(value) - set(FRICTION_CHANGE_KEYS))
    if unknown:
        raise ValueError(
            f"friction_change has unknown keys {unknown}; valid: {list(FRICTION_CHANGE_KEYS)}"
        )
    if "lap" not in value:
        raise ValueError("friction_change needs 'lap': the first lap (>= 2) on the new friction")
    lap = check_count("friction_change.lap", value["lap"], minimum=2)
    scenario = value.get("scenario", "custom")
    if not isinstance(scenario, str) or scenario not in SCENARIOS:
        raise ValueError(
            f"friction_change.scenario must be one of {', '.join(SCENARIOS)}; got {scenario!r}"
        )
    for key in ("mu", "base_mu"):
        if value.get(key) is not None:
            check_real(f"friction_change.{key}", value[key])
    if value.get("corner_mu") is not None:
        _check_corner_mu("friction_change.corner_mu", value["corner_mu"])
    try:
        friction = friction_profile(
            scenario,
            mu=value.get("mu"),
            corner_mu=value.get("corner_mu"),
            base_mu=value.get("base_mu"),
        )
    except ValueError as err:
        raise ValueError(f"friction_change: {err}") from err
    return FrictionChange(lap, friction)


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
        _check_corner_mu("corner_mu", corner_mu)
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
    friction_change: Mapping[str, Any] | FrictionChange | None = None,
) -> KartScenario:
    """The scenario for the env arguments of the same names (``ValueError``/``TypeError`` naming
    the field on bad input, friction outside ``[params.mu_min, params.mu_max]`` included;
    ``friction_change`` as :func:`friction_change_argument` reads it)."""
    if params is not None and not isinstance(params, VehicleParams):
        raise TypeError(f"params must be a VehicleParams or None, got {params!r}")
    course, friction = make_course(scenario, mu, corner_mu, base_mu, direction, open_area)
    change = friction_change_argument(friction_change)
    return KartScenario(course, friction, params if params is not None else VehicleParams(), change)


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

    @property
    def friction_change(self) -> FrictionChange | None:
        return self.scenario.friction_change
