"""A vector env of N KartTrack-v0 cars stepped together in numba, for fast RL training.

``gymnasium.make_vec("smppi_gym/KartTrack-v0", num_envs=N)`` builds it through the registered
``vector_entry_point`` (the keyword arguments are those of
:class:`~smppi_gym.envs.kart.env.KartTrackEnv`, less ``render_mode``; the id's 5000-step limit
arrives as ``max_episode_steps``). The cars share one course, friction and observation mode and
do not interact. Each step is one ``vehicle_numba.step_batch`` call plus one batched exact
projection, then a few vectorised numpy operations, so the physics, observations, rewards,
off-track resets and lap counting are those of the single env (a test checks N = 1 against it step
by step).

Autoreset: ``AutoresetMode.NEXT_STEP`` (gymnasium's default). When car i terminates (``n_laps``
laps, or leaving the track with ``off_track="terminate"``) or is truncated (``max_episode_steps``),
the *next* ``step`` resets it, ignores its action and returns its first observation with reward 0
and ``terminated = truncated = False``. Off-track resets under the default ``off_track="reset"``
are not episode ends: they happen inside the step, as in the single env.

``infos`` is a dict of arrays with one entry per car (no ``_key`` masks, as every key is present
for every car): ``s``, ``lateral``, ``mu``, ``slip_angle``, ``gear``, ``road_wheel_angle``,
``lap``, ``corner``, ``off_track``, ``resets``, ``progress``, ``time``, ``friction_profile`` and
``state`` ``(N, 10)``. A ``friction_change`` applies to each car by its own completed laps.
Corner timing and the episode summary are the single env's only; rendering is not offered.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from smppi_gym.envs.kart.checks import check_count, check_episode_options
from smppi_gym.envs.kart.core import KartCore
from smppi_gym.envs.kart.scenario import (
    FrictionChange,
    KartScenario,
    ScenarioAttributes,
    scenario_argument,
)
from smppi_gym.envs.kart.spaces import (
    RESET_OPTIONS,
    action_space,
    observation_space,
    reset_request,
)
from smppi_gym.envs.kart.vehicle import VehicleParams


class KartTrackVectorEnv(ScenarioAttributes, VectorEnv):
    """N independent cars on the kart circuit; see the module docstring."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}  # noqa: RUF012

    def __init__(
        self,
        num_envs: int = 1,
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
        params: VehicleParams | None = None,
        start_noise: float = 0.0,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        friction_change: Mapping[str, Any] | FrictionChange | None = None,
    ) -> None:
        n = check_count("num_envs", num_envs)
        check_episode_options(observation, off_track, n_laps, start_noise, normalize_actions)
        if render_mode is not None:
            raise ValueError(f"the vector env does not render; got render_mode={render_mode!r}")
        if max_episode_steps is not None:
            check_count("max_episode_steps", max_episode_steps)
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
        self.num_envs = n
        self.core = KartCore(self.scenario, n, observation, normalize_actions, n_laps, off_track)
        self.geometry = self.core.geometry
        self.observation_mode = observation
        self.normalize_actions = bool(normalize_actions)
        self.n_laps = int(n_laps)
        self.off_track_mode = off_track
        self.max_episode_steps = max_episode_steps
        self.start_noise = float(start_noise)
        self.render_mode = None
        self.single_action_space = action_space(self.params, self.normalize_actions)
        self.single_observation_space = observation_space(
            observation, self.params, self.geometry, self.normalize_actions
        )
        self.action_space = batch_space(self.single_action_space, n)
        self.observation_space = batch_space(self.single_observation_space, n)
        self._autoreset = np.zeros(n, dtype=bool)

    @property
    def states(self) -> np.ndarray:
        """The plant states ``(N, 10)``."""
        return self.core.states

    @property
    def laps(self) -> np.ndarray:
        return self.core.laps

    @property
    def resets(self) -> np.ndarray:
        return self.core.resets

    @property
    def steps(self) -> np.ndarray:
        return self.core.steps

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every car. ``options`` as the single env's (``s``, ``lateral``, ``heading``,
        ``speed``; one value for all cars); ``start_noise`` draws per-car lateral offsets."""
        request = reset_request(options, self.geometry, self.params, RESET_OPTIONS[:4])
        if seed is not None:
            self._np_random, self._np_random_seed = seeding.np_random(seed)
        n = self.num_envs
        lateral = np.full(n, 0.0 if request.lateral is None else request.lateral)
        if self.start_noise > 0.0 and request.lateral is None:
            noise = self.np_random.normal(0.0, self.start_noise, size=n)
            lateral = np.clip(noise, -2.0, 2.0)
        start = (request.s, lateral, request.heading, request.speed)
        self.core.set_start(*self.core.start_rows(*start))
        self.core.reset_cars(np.ones(n, dtype=bool))
        self._autoreset[:] = False
        return self.core.observations(), self.core.infos()

    def physical_actions(self, actions: Any) -> np.ndarray:
        """Validate ``actions`` ``(N, 2)`` and return them clipped, in physical units (float64).

        Raises ``ValueError`` for a wrong shape or any non-finite entry (nothing is stepped).
        """
        return self.core.physical(self._checked(actions))

    def _checked(self, actions: Any) -> np.ndarray:
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != (self.num_envs, 2):
            raise ValueError(f"actions must have shape ({self.num_envs}, 2), got {a.shape}")
        if not np.all(np.isfinite(a)):
            bad = np.flatnonzero(~np.all(np.isfinite(a), axis=1)).tolist()
            raise ValueError(f"actions must be finite (cars {bad}); the state was not changed")
        return a

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        a = self._checked(actions)
        done_before = self._autoreset.copy()
        rec = self.core.step(a)
        reward, terminated = rec.reward, rec.terminated
        if self.max_episode_steps is not None:
            truncated = (self.core.steps >= self.max_episode_steps) & ~terminated
        else:
            truncated = np.zeros(self.num_envs, dtype=bool)
        if done_before.any():
            # NEXT_STEP autoreset: these cars ended last step; this step only resets them.
            self.core.reset_cars(done_before)
            reward[done_before] = 0.0
            terminated[done_before] = False
            truncated[done_before] = False
        self._autoreset = terminated | truncated
        return self.core.observations(), reward, terminated, truncated, self.core.infos()
