"""N cars on one KartTrack scenario: their state arrays and one step of all of them.

:class:`KartCore` is what :class:`~smppi_gym.envs.kart.env.KartTrackEnv` (N = 1, plus corner
timing and rendering) and :class:`~smppi_gym.envs.kart.vector.KartTrackVectorEnv` (N cars, plus
autoreset) share, as gymnasium's ``phys2d`` and f1tenth_gym's simulator do: the plant step, the
projection onto the centre line, the reward, the off-track rule, lap counting, friction zones (and
the scenario's change of friction from a given lap on), the observation modes and the info
values. The per-car work runs in numba kernels (one call per step for the physics and the reward,
one for the laps, one each for observations and infos), so one car costs about what it did when
the single env had its own scalar code.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from smppi_gym.envs.kart import vehicle as V
from smppi_gym.envs.kart.checks import OBSERVATION_MODES
from smppi_gym.envs.kart.geometry import (
    HINT_WINDOW,
    TrackGeometry,
    features_into,
    jit,
    project_point,
    wrap_angle,
    zone_at,
)
from smppi_gym.envs.kart.laps import slip_angle
from smppi_gym.envs.kart.scenario import KartScenario
from smppi_gym.envs.kart.spaces import HISTORY_STEPS, LOOKAHEAD, start_state
from smppi_gym.envs.kart.vehicle_numba import step_batch

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

OFF_TRACK_PENALTY = 100.0
"""Reward penalty for a step that leaves the track."""

INFO_FIELDS: tuple[tuple[str, type], ...] = (
    ("s", float),
    ("lateral", float),
    ("mu", float),
    ("slip_angle", float),
    ("gear", int),
    ("road_wheel_angle", float),
    ("lap", int),
    ("corner", int),
    ("off_track", bool),
    ("resets", int),
    ("progress", float),
    ("time", float),
    ("friction_profile", int),
)
"""The scalar info keys, in the column order of :func:`info_table`, with their Python types."""
_INFO_DTYPES = {int: np.int64, float: np.float64, bool: np.bool_}


# --------------------------------------------------------------------------------------------
# Kernels (one loop over the cars each).
# --------------------------------------------------------------------------------------------


@jit
def physical_into(
    action: FloatArray, normalize: bool, low: FloatArray, high: FloatArray, out: FloatArray
) -> None:
    """Clip ``action`` ``(2,)`` to its Box and map it to physical units into ``out``."""
    for j in range(2):
        a = action[j]
        if normalize:
            a = min(max(a, -1.0), 1.0)
            a = low[j] + 0.5 * (a + 1.0) * (high[j] - low[j])
        else:
            a = min(max(a, low[j]), high[j])
        out[j] = a


@jit
def physical_batch(
    actions: FloatArray, normalize: bool, low: FloatArray, high: FloatArray
) -> FloatArray:
    """:func:`physical_into` of each row of ``actions`` ``(N, 2)``."""
    out = np.empty_like(actions)
    for k in range(actions.shape[0]):
        physical_into(actions[k], normalize, low, high, out[k])
    return out


@jit
def advance_cars(
    states: FloatArray,
    actions: FloatArray,
    normalize: bool,
    low: FloatArray,
    high: FloatArray,
    mu: FloatArray,
    params: FloatArray,
    g: FloatArray,
    length: float,
    half_width: float,
    last_proj: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, BoolArray]:
    """Step ``N`` cars from ``states`` ``(N, 10)`` under raw ``actions`` ``(N, 2)``, each with
    the road friction ``mu`` ``(N,)``; ``last_proj`` ``(N, 4)`` is their last ``(s, lateral,
    heading, distance)`` (the hint of the projection).

    Returns the new states ``(N, 10)``, their projections ``(N, 4)``, the action in the action
    space's units ``(N, 2)``, the signed progress along the centre line ``delta`` ``(N,)``
    (unwrapped across s = 0 on the circuit), the ``reward`` and ``off`` (the car's centre ended
    more than ``half_width`` from the centre line).
    """
    n = states.shape[0]
    phys = physical_batch(actions, normalize, low, high)
    new = step_batch(states, phys, mu, params)
    proj, prev_action = np.empty((n, 4)), np.empty((n, 2))
    delta, reward, off = np.empty(n), np.empty(n), np.empty(n, dtype=np.bool_)
    half = 0.5 * length
    for k in range(n):
        s_prev = last_proj[k, 0]
        s, lat, head, dist = project_point(
            new[k, 0], new[k, 1], s_prev, True, HINT_WINDOW, g, length
        )
        proj[k, 0], proj[k, 1], proj[k, 2], proj[k, 3] = s, lat, head, dist
        d = s - s_prev
        if g.shape[0] > 0:
            d = half - (half - d) % length
        delta[k] = d
        off[k] = dist > half_width
        reward[k] = d - OFF_TRACK_PENALTY if off[k] else d
        for j in range(2):
            if normalize:
                prev_action[k, j] = 2.0 * (phys[k, j] - low[j]) / (high[j] - low[j]) - 1.0
            else:
                prev_action[k, j] = phys[k, j]
    return new, proj, prev_action, delta, reward, off


@jit
def zones_of(s: FloatArray, zones: FloatArray, length: float, out: NDArray[np.int64]) -> None:
    """:func:`zone_at` of each ``s`` into ``out`` (left alone on the open area: no zones)."""
    if zones.shape[0] == 0:
        return
    for k in range(s.shape[0]):
        out[k] = zone_at(s[k], zones, length)


@jit
def count_laps(
    proj: FloatArray,
    zones: FloatArray,
    zone: NDArray[np.int64],
    off: BoolArray,
    delta: FloatArray,
    terminate_off: bool,
    n_laps: int,
    length: float,
    lap_progress: FloatArray,
    laps: NDArray[np.int64],
    resets: NDArray[np.int64],
    steps: NDArray[np.int64],
) -> tuple[BoolArray, BoolArray]:
    """Count this step in place: progress towards the lap (only on the track), completed laps,
    off-track events, steps and ``zone``, the friction zone at ``proj[:, 0]`` (left alone on the
    open area: no zones). Returns this step's ends ``lapped`` and ``terminated`` ``(N,)``."""
    zones_of(proj[:, 0], zones, length, zone)
    lapped = np.zeros(off.shape[0], dtype=np.bool_)
    terminated = np.zeros(off.shape[0], dtype=np.bool_)
    for k in range(off.shape[0]):
        steps[k] += 1
        if off[k]:
            resets[k] += 1
            terminated[k] = terminate_off
            continue
        lap_progress[k] += delta[k]
        if lap_progress[k] >= length:
            lap_progress[k] -= length
            laps[k] += 1
            lapped[k] = True
            terminated[k] = laps[k] >= n_laps
    return lapped, terminated


@jit
def observe(
    mode: int,
    states: FloatArray,
    proj: FloatArray,
    prev_action: FloatArray,
    g: FloatArray,
    zones: FloatArray,
    zone_mu: FloatArray,
    length: float,
    lookahead: FloatArray,
    out: NDArray[np.float32],
) -> None:
    """Observation ``mode`` (index into ``OBSERVATION_MODES``) of each car into ``out``;
    ``zone_mu`` ``(N, 7)`` is each car's friction by zone id (the profile in force)."""
    m = lookahead.shape[0]
    feats = np.empty(2 * m)
    for k in range(states.shape[0]):
        x = states[k]
        psi = wrap_angle(x[2])
        if mode == 0 or mode == 3:  # paper: v_x, v_y, r, X, Y, psi
            out[k, 0], out[k, 1], out[k, 2] = x[3], x[4], x[5]
            out[k, 3], out[k, 4], out[k, 5] = x[0], x[1], psi
            if mode == 3:  # paper_mu: then the road friction ahead
                features_into(proj[k, 0], g, zones, zone_mu[k], length, lookahead, feats)
                out[k, 6:] = feats[m:]
        elif mode == 2:  # full: the plant state, psi wrapped
            out[k, :] = x
            out[k, 2] = psi
        else:  # track; track_history's newest step: the same without the friction
            features_into(proj[k, 0], g, zones, zone_mu[k], length, lookahead, feats)
            out[k, 0] = proj[k, 1]
            out[k, 1] = wrap_angle(psi - proj[k, 2])
            out[k, 2], out[k, 3], out[k, 4] = x[3], x[4], x[5]
            n_feats = m if mode == 4 else 2 * m
            # A slice, not an element loop: numba compiles the loop into ~10x slower code.
            out[k, 5 : 5 + n_feats] = feats[:n_feats]
            out[k, 5 + n_feats] = prev_action[k, 0]
            out[k, 6 + n_feats] = prev_action[k, 1]


@jit
def info_table(
    states: FloatArray,
    proj: FloatArray,
    zone: NDArray[np.int64],
    zone_mu: FloatArray,
    laps: NDArray[np.int64],
    lap_progress: FloatArray,
    resets: NDArray[np.int64],
    off: BoolArray,
    steps: NDArray[np.int64],
    profile: NDArray[np.int64],
    length: float,
    dt: float,
) -> FloatArray:
    """The scalar infos of each car, ``(N, len(INFO_FIELDS))`` in that column order;
    ``zone_mu`` ``(N, 7)`` is each car's friction by zone id, ``profile`` ``(N,)`` the index of
    that profile."""
    n = states.shape[0]
    out = np.empty((n, 13))
    for k in range(n):
        x = states[k]
        out[k, 0], out[k, 1] = proj[k, 0], proj[k, 1]
        out[k, 2] = zone_mu[k, zone[k]]
        out[k, 3] = slip_angle(x[3], x[4])
        out[k, 4], out[k, 5] = x[8], x[6]
        out[k, 6], out[k, 7], out[k, 8], out[k, 9] = laps[k], zone[k], off[k], resets[k]
        out[k, 10] = laps[k] * length + lap_progress[k]
        out[k, 11] = steps[k] * dt
        out[k, 12] = profile[k]
    return out


# --------------------------------------------------------------------------------------------
# The core.
# --------------------------------------------------------------------------------------------


class StepRecord(NamedTuple):
    """What one :meth:`KartCore.step` did, per car ``(N,)`` unless noted.

    Attributes:
        s_prev: s before the step (m).
        delta: signed progress along the centre line (m).
        reward: ``delta - OFF_TRACK_PENALTY * off``.
        off: the car left the track this step.
        lapped: the car completed a lap this step.
        terminated: ``n_laps`` laps done, or off the track under ``off_track="terminate"``.
        arrived: ``(N, 10)`` the plant states the step reached, before any put-back.
        arrived_proj: ``(N, 4)`` their ``(s, lateral, heading, distance)``.
    """

    s_prev: FloatArray
    delta: FloatArray
    reward: FloatArray
    off: BoolArray
    lapped: BoolArray
    terminated: BoolArray
    arrived: FloatArray
    arrived_proj: FloatArray


class KartCore:
    """``num_cars`` independent cars on one scenario (see the module docstring).

    Args (checked by the envs): the scenario, the number of cars, the observation mode,
    ``normalize_actions``, ``n_laps`` and ``off_track`` of the env arguments.

    Attributes (per car): ``states`` ``(N, 10)``, ``proj`` ``(N, 4)`` (s, lateral, heading,
    distance), ``zone``, ``lap_progress`` (m), ``laps``, ``resets``, ``steps``, ``off``,
    ``prev_action`` ``(N, 2)`` (action-space units). ``states`` and ``proj`` are replaced, not
    written into, so a reference taken earlier (``StepRecord.arrived``) keeps its values.

    The friction in force is a function of the completed laps (:meth:`profile`): a car drives on
    the scenario's ``friction_change`` once it has completed ``lap - 1`` laps, so the change
    holds through off-track resets (completed laps stay) and a new episode starts on the first
    profile. A step uses the friction under the car at its start, so the step that crosses the
    line into lap N is still driven on the old profile and the next one on the new.
    """

    def __init__(
        self,
        scenario: KartScenario,
        num_cars: int,
        observation: str,
        normalize_actions: bool,
        n_laps: int,
        off_track: str,
    ) -> None:
        self.scenario = scenario
        self.num_cars = n = int(num_cars)
        self.geometry = TrackGeometry(scenario.course, scenario.friction)
        # Friction by (profile, zone id): row 0 the scenario's, row 1 its change's (if any).
        self._zone_mu = np.array([p.zone_mu() for p in scenario.profiles], dtype=np.float64)
        change = scenario.friction_change
        self._change_laps = change.laps_done if change is not None else -1
        # Without a change every car is on profile 0 for good: built once, not per step.
        self._first_profile = np.zeros(n, dtype=np.int64)
        self._first_zone_mu = np.ascontiguousarray(np.tile(self._zone_mu[0], (n, 1)))
        self.observation_mode = observation
        self._mode = OBSERVATION_MODES.index(observation)
        self.normalize_actions = bool(normalize_actions)
        self.n_laps = int(n_laps)
        self.terminate_off = off_track == "terminate"
        params = scenario.params
        self.dt = params.control_dt
        self._packed = params.pack()
        self._low, self._high = params.action_low, params.action_high
        self._half_width = float(scenario.course.half_width)
        self._lookahead = np.array(LOOKAHEAD)
        m = len(LOOKAHEAD)
        self._stacked = observation == "track_history"
        self._step_size = 5 + (m if self._stacked else 2 * m) + 2  # track's values of one step
        stack = HISTORY_STEPS * self._step_size
        self.obs_size = (6, self._step_size, V.N_STATE, 6 + m, stack)[self._mode]
        # track_history: (N, HISTORY_STEPS, step values), newest first (see _push_history).
        self._history = np.zeros(
            (n, HISTORY_STEPS if self._stacked else 0, self._step_size), np.float32
        )
        self.states = np.zeros((n, V.N_STATE))
        self.proj = np.zeros((n, 4))
        self.zone = np.zeros(n, dtype=np.int64)
        self.lap_progress = np.zeros(n)
        self.laps = np.zeros(n, dtype=np.int64)
        self.resets = np.zeros(n, dtype=np.int64)
        self.steps = np.zeros(n, dtype=np.int64)
        self.off = np.zeros(n, dtype=bool)
        self.prev_action = np.zeros((n, 2))
        self.set_start(*self.start_rows(0.0, np.zeros(n), 0.0, 0.0))
        self.reset_cars(np.ones(n, dtype=bool))

    # ---- starts and resets ------------------------------------------------------------------

    def start_rows(
        self, s: float, lateral: FloatArray, heading: float, speed: float
    ) -> tuple[FloatArray, FloatArray]:
        """Trim start states ``(N, 10)`` at ``s``, each car's ``lateral`` ``(N,)``, ``heading``
        and ``speed``, and the standing starts at the same places (the off-track rule's)."""
        sc = self.scenario
        rows = np.array(
            [start_state(sc.course, sc.params, s, float(lat), heading, speed) for lat in lateral]
        ).reshape(-1, V.N_STATE)
        standing = rows.copy()
        standing[:, V.IVX :] = start_state(sc.course, sc.params, s, 0.0, heading, 0.0)[V.IVX :]
        return rows, standing

    def set_start(self, states: FloatArray, standing: FloatArray) -> None:
        """Where resets put the cars: ``states`` ``(N, 10)``; the off-track rule: ``standing``."""
        self._starts = {False: self._start_of(states), True: self._start_of(standing)}

    def _start_of(self, states: FloatArray) -> tuple[FloatArray, FloatArray, NDArray[np.int64]]:
        """Start ``states`` ``(N, 10)``, their projections ``(N, 4)`` (no hint) and zones."""
        g = self.geometry
        rows = np.array(states, dtype=np.float64).reshape(-1, V.N_STATE)
        proj = np.array([g.project(r[0], r[1]) for r in rows])
        zone = np.zeros(self.num_cars, dtype=np.int64)
        zones_of(proj[:, 0].copy(), g.zones, g.length, zone)
        return rows, proj, zone

    def place(self, mask: BoolArray, standing: bool) -> None:
        """Put the cars of ``mask`` at their starts (``standing``: the off-track rule); their
        lap restarts and their previous action is zero."""
        states, proj, zone = self._starts[standing]
        self.states, self.proj = self.states.copy(), self.proj.copy()
        self.states[mask] = states[mask]
        self.proj[mask] = proj[mask]
        self.zone[mask] = zone[mask]
        self.lap_progress[mask] = 0.0
        self.prev_action[mask] = 0.0

    def reset_cars(self, mask: BoolArray) -> None:
        """New episodes for the cars of ``mask``."""
        self.place(mask, standing=False)
        self.laps[mask] = 0
        self.resets[mask] = 0
        self.steps[mask] = 0
        self.off[mask] = False
        if self._stacked:
            self._push_history(mask)

    # ---- stepping ---------------------------------------------------------------------------

    def profile(self) -> NDArray[np.int64]:
        """``(N,)`` index into ``scenario.profiles`` of each car's friction in force."""
        if self._change_laps < 0:
            return self._first_profile
        return (self.laps >= self._change_laps).astype(np.int64)

    def zone_mu(self) -> FloatArray:
        """``(N, 7)`` each car's friction by zone id ``[base, C1..C6]`` (the profile in force;
        read-only)."""
        if self._change_laps < 0:
            return self._first_zone_mu
        return self._zone_mu[self.profile()]

    def road_mu(self) -> FloatArray:
        """``(N,)`` the friction under each car (its zone's, on the profile in force)."""
        if self._change_laps < 0:  # one profile: a 1-d lookup, cheaper than the 2-d one
            return self._zone_mu[0][self.zone]
        return self._zone_mu[self.profile(), self.zone]

    def physical(self, actions: FloatArray) -> FloatArray:
        """Finite ``actions`` ``(N, 2)`` clipped to the action Box, in physical units."""
        return physical_batch(actions, self.normalize_actions, self._low, self._high)

    def step(self, actions: FloatArray) -> StepRecord:
        """Step every car under finite raw ``actions`` ``(N, 2)`` (checked by the env)."""
        g = self.geometry
        s_prev = self.proj[:, 0].copy()
        new, proj, self.prev_action, delta, reward, off = advance_cars(
            self.states,
            actions,
            self.normalize_actions,
            self._low,
            self._high,
            self.road_mu(),
            self._packed,
            g.table,
            g.length,
            self._half_width,
            self.proj,
        )
        self.states, self.proj, self.off = new, proj, off
        if not self.terminate_off and off.any():
            self.place(off, standing=True)
        lapped, terminated = count_laps(
            self.proj,
            g.zones,
            self.zone,
            off,
            delta,
            self.terminate_off,
            self.n_laps,
            g.length,
            self.lap_progress,
            self.laps,
            self.resets,
            self.steps,
        )
        if self._stacked:  # the cars put back at the start begin a new stack
            self._push_history(off if not self.terminate_off else np.zeros_like(off))
        return StepRecord(s_prev, delta, reward, off, lapped, terminated, new, proj)

    # ---- observations and infos -------------------------------------------------------------

    def observations(self) -> NDArray[np.float32]:
        """The observations ``(N, obs_size)`` float32 (a fresh array)."""
        if self._stacked:
            return self._history.reshape(self.num_cars, -1).copy()
        return self._observe(self.obs_size)

    def _push_history(self, fresh: BoolArray) -> None:
        """``track_history``: the newest step's values in front of the stack; the cars of
        ``fresh`` (put at a start) get a stack of their current values only, as gymnasium's
        ``FrameStackObservation`` pads a reset with its first observation."""
        now = self._observe(self._step_size)
        history = np.concatenate((now[:, None], self._history[:, :-1]), axis=1)
        history[fresh] = now[fresh, None]
        self._history = history

    def _observe(self, size: int) -> NDArray[np.float32]:
        g = self.geometry
        out = np.empty((self.num_cars, size), dtype=np.float32)
        observe(
            self._mode,
            self.states,
            self.proj,
            self.prev_action,
            g.table,
            g.zones,
            self.zone_mu(),
            g.length,
            self._lookahead,
            out,
        )
        return out

    def _info_table(self) -> FloatArray:
        g = self.geometry
        return info_table(
            self.states,
            self.proj,
            self.zone,
            self.zone_mu(),
            self.laps,
            self.lap_progress,
            self.resets,
            self.off,
            self.steps,
            self.profile(),
            g.length,
            self.dt,
        )

    def infos(self) -> dict[str, Any]:
        """The infos of every car as arrays ``(N,)`` (``state`` ``(N, 10)``), fresh objects."""
        table = self._info_table()
        out: dict[str, Any] = {"state": self.states.copy()}
        for j, (key, kind) in enumerate(INFO_FIELDS):
            out[key] = table[:, j].astype(_INFO_DTYPES[kind])
        return out

    def info(self, car: int) -> dict[str, Any]:
        """The infos of one car as Python scalars (``state`` a fresh ``(10,)`` array)."""
        row = self._info_table()[car].tolist()
        out = {key: kind(v) for v, (key, kind) in zip(row, INFO_FIELDS, strict=True)}
        return {"state": self.states[car].copy(), **out}
