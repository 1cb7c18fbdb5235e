"""KartTrack-v0: a Volvo-XC90-like car on the 1016 m friction-cornered kart circuit.

The car world of Kim et al. (RA-L 2022, section V), standing in for CarMaker. The plant is the
dynamic single-track model of :mod:`smppi_gym.envs.kart.vehicle` (10 RK4 substeps per 0.1 s
step, numba); the circuit and its friction zones are :mod:`smppi_gym.envs.kart.track` and
:mod:`smppi_gym.envs.kart.friction`.

## Action space

| Num | Action | Min | Max | Unit |
|-----|--------|-----|-----|------|
| 0 | steering-wheel angle | -8.0 | 8.0 | rad (+ left) |
| 1 | desired speed | 0.0 | 30.0 | m/s |

The steering command is the *steering-wheel* angle (CarMaker's convention): the road-wheel
angle follows it divided by the steering ratio 16 (lock 0.5 rad at the road wheel = 8 rad at the
wheel), through a rate-limited servo; ``info["road_wheel_angle"]`` exposes it. The desired speed
feeds the plant's PI speed loop, which commands drive or brake within the powertrain's and the
road's limits. Bounds come from :class:`VehicleParams` (``action_low`` / ``action_high``).
``normalize_actions=True`` gives a ``[-1, 1]^2`` Box mapped affinely onto these bounds.

Bad input: an action of the wrong shape or with a non-finite entry raises ``ValueError`` and
leaves the env untouched. A finite action outside the Box is **clipped** to it (in normalized
mode: to [-1, 1] before the mapping).

## Observation space (float32)

``observation="paper"`` (default), the paper's state:

| Num | Observation | Unit |
|-----|-------------|------|
| 0 | v_x, longitudinal speed (body frame) | m/s |
| 1 | v_y, lateral speed (body frame, + left) | m/s |
| 2 | r, yaw rate | rad/s |
| 3 | X | m |
| 4 | Y | m |
| 5 | psi, heading, wrapped to [-pi, pi) | rad |

``observation="track"``, track-relative features for RL (15 values): lateral offset (m, + left),
heading error psi - track heading (rad, wrapped), v_x, v_y, r, the centre-line curvature (1/m, +
left) at 0, 10, 20, 40 m ahead along s, the road friction at the same look-ahead points, and the
previous action (in the action space's units; zeros after a reset).

``observation="paper_mu"`` (not in the paper), the paper's six values followed by the road
friction at 0, 10, 20, 40 m ahead along s (the friction features of ``"track"``), 10 values: what
a friction-aware learned model plans from (``vehicle_mlp_mu``, see docs/vehicle_model.md).

``observation="track_history"`` (not in the paper), what a policy not told the friction sees:
``"track"`` without its four friction values (11 values: lateral offset, heading error, v_x, v_y,
r, the curvature at 0, 10, 20, 40 m ahead, the previous action), now and at each of the last
three steps, newest first (44 values; after a reset or an off-track reset every slot holds the
first observation, as with gymnasium's ``FrameStackObservation``): from how the car answered its
last actions a policy can judge the grip without being told it.

``observation="full"``, the whole plant state (10 values, the layout of
:data:`~smppi_gym.envs.kart.vehicle.STATE_NAMES`): X, Y, psi (wrapped), v_x, v_y, r, road-wheel
angle delta, PI integrator, gear, shift timer. With it an MPC using the oracle twin
(:class:`~smppi_gym.envs.kart.vehicle_torch.VehicleTwin`) can plan from the observation alone.

## Info

Every ``reset`` and ``step`` returns a fresh dict: ``state`` (the full float64 plant state, psi not
wrapped), ``s`` (m), ``lateral`` (m, + left), ``mu`` (friction under the car), ``slip_angle`` (rad,
``-atan2(v_y, max(|v_x|, 0.5))``: the cost's 0.5 m/s floor, so a car at rest reads 0), ``gear``,
``road_wheel_angle`` (rad), ``lap`` (laps completed), ``corner`` (the friction zone under the car: 0
none, 1..6), ``off_track`` (this step left the track), ``resets`` (off-track resets so far),
``progress`` (m counted towards the laps, see below), ``time`` (s), ``friction_profile`` (the
friction in force: 0 the scenario's, 1 that of ``friction_change`` once it applies). After the
episode terminates, ``info["episode_summary"]`` holds :meth:`KartTrackEnv.episode_summary` (also
callable at any time, e.g. after a truncation).

## Rewards

``reward = progress along the centre line this step (m, signed, unwrapped across s = 0)
- OFF_TRACK_PENALTY (100) if the step left the track``.

## Leaving the track

The car is off the track when its centre lies more than half a width (4 m) from the centre line:
the exact rule of :meth:`Track.off_track`, evaluated with the last step's s as the hint. With
``off_track="reset"`` (the paper's rule, default) the car is put back at the start in a standing
start, the current lap restarts (its time and progress from zero; completed laps stay),
``info["off_track"]`` is ``True`` for that step and ``info["resets"]`` counts it. With
``off_track="terminate"`` the episode terminates instead (the returned observation shows the car
where it left the track).

## Laps and corner timing

Laps are counted by cumulative progress (``unwrap_s`` of successive s), so driving back and forth
over the line or a reset never counts a lap; a lap completes when the progress since the lap's
start reaches the track length. Lap and corner times are interpolated linearly inside the step.

A corner *traversal* is entering the corner's friction zone (its arc plus 15 m of straight each
side, ``ZONE_RUN_IN``) at its start and leaving it forward at its end; leaving backwards or an
off-track reset abandons it. Each traversal records entry and exit times, the minimum speed
``hypot(v_x, v_y)`` and the maximum ``|slip_angle|`` over the steps inside. The zone of C6 runs
15 m past the start line, so the start (and every off-track reset) lies inside it: that partial
pass is not a traversal, and an episode ending on the line after ``n_laps`` laps completes
``n_laps - 1`` traversals of C6 (``n_laps`` of the others).

## Episode end

Terminated after ``n_laps`` laps (default 5, the paper's protocol), or on leaving the track with
``off_track="terminate"``. The registered id truncates at 5000 steps (500 s).

## Starting state

A standing start at s = 0 on the centre line, heading along it, in first gear. ``reset(options=)``
may set ``s`` (m), ``lateral`` (m, |lateral| < 4), ``heading`` (rad, relative to the centre line),
``speed`` (m/s, a straight-line trim state from ``make_state``) or a whole ``state`` (10 values,
alone, inside the plant's admissible set with the car on the track; see ``spaces.reset_request``).
A bad option raises ``ValueError``/``TypeError`` naming it and its range, env untouched.
``start_noise`` (m, default 0) draws a lateral offset ``N(0, start_noise^2)`` (clipped to +-2 m)
from ``self.np_random``.

## Arguments

``gymnasium.make("smppi_gym/KartTrack-v0", scenario="validation", mu=None, corner_mu=None,
base_mu=None, direction="ccw", observation="paper", normalize_actions=False, n_laps=5,
off_track="reset", open_area=False, render_mode=None, render_backend="auto", params=VehicleParams(),
start_noise=0.0, friction_change=None)``

- ``scenario``, ``mu``, ``corner_mu``, ``base_mu``: the friction, by
  :func:`~smppi_gym.envs.kart.friction.friction_profile` (``ValueError`` naming the valid choices);
  every friction must lie in ``[params.mu_min, params.mu_max]`` (0.05 .. 2), the car model's
  range. ``scenario`` may instead be a :class:`~smppi_gym.envs.kart.scenario.KartScenario`
  (then without the world arguments); ``env.scenario`` holds the one in use.
- ``friction_change`` (not in the paper): ``None``, or a second friction from the start of a lap
  on, ``{"lap": N, "scenario": ..., "mu" | "corner_mu", "base_mu": ...}`` (the friction keys as
  above, ``scenario`` defaulting to ``"custom"``; 2 <= N <= ``n_laps``; the circuit only). The car
  drives on it once it has completed N - 1 laps: the step after the line crossing that starts
  lap N is the first on it, the change holds through off-track resets (the car put back at the
  start stays on the new friction; completed laps stay) and ``reset()`` starts the next episode
  on the first friction. The observations' friction features, ``info["mu"]`` and
  ``info["friction_profile"]`` follow it; the episode summary's ``friction_change_time`` is the
  time lap N started. Bad values raise ``ValueError``/``TypeError`` naming the field
  (``friction_change.lap``, ``friction_change.corner_mu[2]``, ...).
- ``normalize_actions``, ``open_area``: ``bool`` only (``TypeError`` for ``"false"``, ``0``...).
- ``direction``: ``"ccw"`` or ``"cw"`` (the paper collects data both ways).
- ``open_area=True``: a flat :class:`~smppi_gym.envs.kart.skidpad.Skidpad` with no boundaries and
  one friction ``mu`` (default 1.0), for sliding manoeuvres; s = X, lateral = Y, nothing is
  off the track and laps are 1016 m of progress along +X.
- The road friction used over a step is the one under the car at the step's start (exact zones).
- ``render_mode="rgb_array"`` (``"human"`` through gymnasium's wrapper): the whole track shaded
  by mu, the car and its recent path (400 steps), 600 px on the longer side.
  ``render_backend``: ``"highway"`` draws with highway-env's lane and vehicle graphics on pygame
  (:mod:`~smppi_gym.envs.kart.render_highway`, the ``bench`` extra, imported at the first
  ``render`` only), ``"numpy"`` with a cached matplotlib background and numpy, ``"auto"`` (default)
  the first when highway-env and pygame are installed, else the second. Both give frames of the
  same size and layout (world +y up); ``env.render_backend`` says which is used.

## Version history

- v0: initial version.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from smppi_gym.envs.kart.checks import check_choice, check_episode_options
from smppi_gym.envs.kart.core import OFF_TRACK_PENALTY, KartCore
from smppi_gym.envs.kart.geometry import HINT_WINDOW, TrackGeometry
from smppi_gym.envs.kart.laps import EpisodeTiming, Traversal, summarize
from smppi_gym.envs.kart.render import RENDER_BACKENDS, make_renderer, resolve_render_backend
from smppi_gym.envs.kart.render_numpy import frame_extent, plot_trajectories
from smppi_gym.envs.kart.scenario import (
    FrictionChange,
    KartScenario,
    ScenarioAttributes,
    scenario_argument,
)
from smppi_gym.envs.kart.spaces import (
    LOOKAHEAD,
    action_space,
    observation_space,
    reset_request,
    start_state,
)
from smppi_gym.envs.kart.vehicle import VehicleParams

__all__ = [  # the names other modules import from here (their homes are the modules above)
    "HINT_WINDOW",
    "LOOKAHEAD",
    "OFF_TRACK_PENALTY",
    "RENDER_BACKENDS",
    "KartTrackEnv",
    "TrackGeometry",
    "Traversal",
    "frame_extent",
    "plot_trajectories",
    "summarize",
]

FloatArray = NDArray[np.float64]
_ONE = np.ones(1, dtype=bool)


class KartTrackEnv(ScenarioAttributes, gym.Env[np.ndarray, np.ndarray]):
    """The kart circuit env; see the module docstring for the tables and rules."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}  # noqa: RUF012

    def __init__(
        self,
        scenario: str | KartScenario = "validation",
        *,
        mu: float | None = None,
        corner_mu: Sequence[float] | None = None,
        base_mu: float | None = None,
        direction: Literal["ccw", "cw"] = "ccw",
        observation: Literal["paper", "track", "full", "paper_mu", "track_history"] = "paper",
        normalize_actions: bool = False,
        n_laps: int = 5,
        off_track: Literal["reset", "terminate"] = "reset",
        open_area: bool = False,
        render_mode: str | None = None,
        render_backend: Literal["auto", "highway", "numpy"] = "auto",
        params: VehicleParams | None = None,
        start_noise: float = 0.0,
        friction_change: Mapping[str, Any] | FrictionChange | None = None,
    ) -> None:
        check_episode_options(observation, off_track, n_laps, start_noise, normalize_actions)
        check_choice("render_backend", render_backend, RENDER_BACKENDS)
        if render_mode is not None:
            check_choice("render_mode", render_mode, self.metadata["render_modes"])
        self.scenario = scenario_argument(
            scenario,
            mu=mu,
            corner_mu=corner_mu,
            base_mu=base_mu,
            direction=direction,
            open_area=open_area,
            params=params,
            friction_change=friction_change,
        )
        self.scenario.check_laps(int(n_laps))
        self.core = KartCore(self.scenario, 1, observation, normalize_actions, n_laps, off_track)
        self.geometry = self.core.geometry
        self.observation_mode = observation
        self.normalize_actions = bool(normalize_actions)
        self.n_laps = int(n_laps)
        self.off_track_mode = off_track
        self.render_mode = render_mode
        self._render_request = render_backend
        self.render_backend = resolve_render_backend(render_backend, render_mode is not None)
        self.start_noise = float(start_noise)
        self.dt = self.params.control_dt
        self.action_space = action_space(self.params, self.normalize_actions)
        self.observation_space = observation_space(
            observation, self.params, self.geometry, self.normalize_actions
        )
        change = self.scenario.friction_change
        self.timing = EpisodeTiming(self.geometry, self.dt, None if change is None else change.lap)
        self._path: deque[tuple[float, float]] = deque(maxlen=400)
        self._renderer: Any = None
        self._new_episode()

    # ---- the car and the episode, read from the core ---------------------------------------

    @property
    def state(self) -> FloatArray:
        """The plant state ``(10,)`` (psi not wrapped)."""
        return self.core.states[0]

    @property
    def time(self) -> float:
        """Time since the reset (s)."""
        return int(self.core.steps[0]) * self.dt

    @property
    def laps(self) -> int:
        return int(self.core.laps[0])

    @property
    def resets(self) -> int:
        return int(self.core.resets[0])

    @property
    def lap_times(self) -> list[float]:
        return self.timing.lap_times

    @property
    def traversals(self) -> list[Traversal]:
        return self.timing.traversals

    @property
    def off_track_events(self) -> list[dict[str, float]]:
        return self.timing.off_track_events

    # ---- resets -----------------------------------------------------------------------------

    def _new_episode(self) -> None:
        self.core.reset_cars(_ONE)
        self.timing.start(int(self.core.zone[0]))
        self._path.clear()
        self._path.append((float(self.state[0]), float(self.state[1])))

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        request = reset_request(options, self.geometry, self.params)
        super().reset(seed=seed)
        course, params = self.course, self.params
        if request.state is not None:
            standing = start_state(course, params)
            self.core.set_start(request.state[None, :], standing[None, :])
        else:
            lateral = request.lateral
            if lateral is None:
                lateral = 0.0
                if self.start_noise > 0.0:
                    noise = float(self.np_random.normal(0.0, self.start_noise))
                    lateral = min(max(noise, -2.0), 2.0)
            start = (request.s, np.array([lateral]), request.heading, request.speed)
            self.core.set_start(*self.core.start_rows(*start))
        self._new_episode()
        return self.core.observations()[0], self.core.info(0)

    # ---- stepping ---------------------------------------------------------------------------

    def _checked(self, action: Any) -> FloatArray:
        """``action`` as a finite ``(1, 2)`` float64 array; ``ValueError`` for a wrong shape or a
        non-finite entry."""
        a = np.asarray(action, dtype=np.float64)
        if a.size != 2:
            raise ValueError(
                "action must have shape (2,) [steering-wheel angle rad, desired speed m/s], "
                f"got {np.shape(action)}"
            )
        a = a.reshape(1, 2)
        if not np.isfinite(a).all():
            raise ValueError(
                f"action must be finite, got {a[0].tolist()}; the state was not changed"
            )
        return a

    def physical_action(self, action: Any) -> FloatArray:
        """Validate ``action`` and return it clipped, in physical units ``(2,)`` float64.

        Raises ``ValueError`` for a wrong shape or a non-finite entry.
        """
        return self.core.physical(self._checked(action))[0]

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = self._checked(action)
        core = self.core
        t_prev = self.time
        rec = core.step(a)
        off, terminated = bool(rec.off[0]), bool(rec.terminated[0])
        s, lat = float(rec.arrived_proj[0, 0]), float(rec.arrived_proj[0, 1])
        v_x, v_y = float(rec.arrived[0, 3]), float(rec.arrived[0, 4])
        lap_rest = float(core.lap_progress[0]) if rec.lapped[0] else None
        delta = float(rec.delta[0])
        self.timing.record(
            t_prev,
            self.time,
            float(rec.s_prev[0]),
            (s, lat, delta, v_x, v_y),
            self.laps - int(rec.lapped[0]),
            off,
            lap_rest,
        )
        if self.render_mode is not None:
            self._path.append((float(rec.arrived[0, 0]), float(rec.arrived[0, 1])))
        if off and self.off_track_mode == "reset":
            # The paper's rule: back to the start in a standing start; the lap restarts.
            self.timing.restart_lap(int(core.zone[0]), self.time)
            if self.render_mode is not None:
                self._path.append((math.nan, math.nan))
                self._path.append((float(self.state[0]), float(self.state[1])))
        info = core.info(0)
        if terminated:
            info["episode_summary"] = self.episode_summary()
        return core.observations()[0], float(rec.reward[0]), terminated, False, info

    def episode_summary(self) -> dict[str, Any]:
        """The episode so far: ``laps``, ``lap_times`` (s), ``mean_lap_time``, per corner 1..6
        ``corner_times`` (mean traversal time over completed traversals, ``None`` = N/A when
        none was completed), ``corner_traversals`` (counts), ``corner_min_speed`` and
        ``corner_max_slip`` (over the completed traversals, ``None`` when none), ``min_speed``
        (the slowest completed corner, m/s), ``max_slip`` (max |slip angle| over the episode,
        rad), ``resets``, ``time`` (s), the list of ``traversals`` and ``off_track_events``
        (time, s, lateral and corner zone where the car left the track)."""
        return self.timing.summary(self.laps, self.resets, self.time)

    # ---- rendering --------------------------------------------------------------------------

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            self._renderer = make_renderer(self._render_request, self.course, self.friction)
            self.render_backend = self._renderer.backend
        return self._renderer.frame(self.state, self._path, self.params)
