"""The kart plant: numba vs reference vs torch twin parity, physical sanity, bad input."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from smppi_gym.envs.kart import vehicle as V
from smppi_gym.envs.kart import vehicle_numba as VN
from smppi_gym.envs.kart import vehicle_reference as VR
from smppi_gym.envs.kart.vehicle_torch import VehicleTwin

PARAMS = V.VehicleParams()
PACKED = PARAMS.pack()
G = PARAMS.gravity
MUS = (0.45, 0.55, 0.65, 0.75, 0.85, 0.95, 1.0)


def random_states(rng: np.random.Generator, n: int) -> np.ndarray:
    """``(n, 10)`` states over the operating range: rest to 25 m/s, sliding, mid-shift."""
    s = np.zeros((n, V.N_STATE))
    s[:, V.IX : V.IY + 1] = rng.uniform(-500.0, 500.0, (n, 2))
    s[:, V.IPSI] = rng.uniform(-4.0, 4.0, n)
    s[:, V.IVX] = np.where(rng.random(n) < 0.3, rng.uniform(0.0, 3.5, n), rng.uniform(0, 25, n))
    s[:, V.IVY] = rng.normal(0.0, 1.0, n)
    s[:, V.IR] = rng.normal(0.0, 0.5, n)
    s[:, V.IDELTA] = rng.uniform(-0.5, 0.5, n)
    s[:, V.IPI] = rng.normal(0.0, 3.0, n)
    s[:, V.IGEAR] = rng.integers(1, PARAMS.n_gears + 1, n)
    s[:, V.ITIMER] = np.where(rng.random(n) < 0.3, rng.uniform(0.0, 0.3, n), 0.0)
    return s


def random_actions(rng: np.random.Generator, n: int) -> np.ndarray:
    """``(n, 2)`` actions, partly beyond the bounds (the plant clips them)."""
    return np.stack([rng.uniform(-10.0, 10.0, n), rng.uniform(-2.0, 32.0, n)], axis=1)


def rollout(state: np.ndarray, action: np.ndarray, mu: float, n_steps: int) -> np.ndarray:
    """``(n_steps + 1, 10)`` numba states under a constant action."""
    states = [np.asarray(state, dtype=np.float64)]
    for _ in range(n_steps):
        states.append(VN.step(states[-1], action, mu, PACKED))
    return np.array(states)


# ---------------------------------------------------------------------------- parameters


def test_packed_layout_matches_the_names() -> None:
    assert PACKED.shape == (V.P_TABLES + 3 * PARAMS.n_gears,)
    assert PACKED[V.P_MASS] == PARAMS.mass
    assert PACKED[V.P_WHEELBASE] == pytest.approx(2.985)
    assert PACKED[V.P_STEER_WHEEL_MAX] == pytest.approx(8.0)
    assert PACKED[V.P_N_SUBSTEPS] == 10
    drive, up, down = PARAMS.gear_tables()
    np.testing.assert_array_equal(PACKED[V.P_TABLES :], np.concatenate([drive, up, down]))
    assert np.all(np.diff(drive) < 0), "drive limit decreases with the gear"


@pytest.mark.parametrize(
    "change",
    [
        {"mass": 0.0},
        {"lateral_reserve": 1.0},
        {"control_dt": 0.105},
        {"upshift_speeds": (3.5, 7.0)},
        {"downshift_speeds": (2.0, 5.0, 11.0, 12.0, 16.5)},
        {"brake_decel_max": 30.0},
    ],
)
def test_bad_parameters_raise(change: dict[str, Any]) -> None:
    with pytest.raises(ValueError):
        replace(PARAMS, **change)


# ---------------------------------------------------------------------------- parity


def test_numba_matches_reference() -> None:
    rng = np.random.default_rng(1)
    states = random_states(rng, 40)
    mus = rng.uniform(0.4, 1.0, 40)
    for _ in range(5):
        actions = random_actions(rng, 40)
        for i in range(40):
            ref, _ = VR.reference_step(states[i], actions[i], mus[i], PARAMS)
            fast = VN.step(states[i], actions[i], mus[i], PACKED)
            np.testing.assert_allclose(fast, ref, rtol=0.0, atol=1e-10)
            states[i] = fast


def test_step_batch_matches_step() -> None:
    rng = np.random.default_rng(2)
    states, actions = random_states(rng, 64), random_actions(rng, 64)
    mus = rng.uniform(0.4, 1.0, 64)
    batch = VN.step_batch(states, actions, mus, PACKED)
    single = np.array([VN.step(states[i], actions[i], mus[i], PACKED) for i in range(64)])
    np.testing.assert_array_equal(batch, single)


def test_twin_matches_numba_in_float64() -> None:
    """Multi-step random rollouts in every friction zone, from rest to speed, through shifts."""
    rng = np.random.default_rng(3)
    n = 8 * len(MUS)
    mus = np.repeat(MUS, 8)
    states = random_states(rng, n)
    states[::4] = VR.make_state()  # standing starts: kinematic blend and first shifts
    twin = VehicleTwin(PARAMS, dtype=torch.float64)
    twin_states = torch.tensor(states)
    gears_seen, low_speed_seen = set(), 0
    for _ in range(40):
        actions = random_actions(rng, n)
        states = VN.step_batch(states, actions, mus, PACKED)
        twin_states = twin.step(twin_states, torch.tensor(actions), torch.tensor(mus))
        np.testing.assert_allclose(twin_states.numpy(), states, rtol=0.0, atol=1e-8)
        gears_seen |= set(states[:, V.IGEAR].astype(int))
        low_speed_seen += int(np.sum(states[:, V.IVX] < PARAMS.kinematic_blend_high))
    assert gears_seen == set(range(1, PARAMS.n_gears + 1))
    assert low_speed_seen > 0


def test_twin_float32_tracks_float64_and_takes_scalar_mu() -> None:
    rng = np.random.default_rng(4)
    states, actions = random_states(rng, 32), random_actions(rng, 32)
    twin32 = VehicleTwin(PARAMS, dtype=torch.float32)
    out = twin32.step(torch.tensor(states, dtype=torch.float32), torch.tensor(actions), 0.8)
    assert out.dtype == torch.float32 and out.shape == (32, V.N_STATE) and out.is_contiguous()
    expected = VN.step_batch(states, actions, np.full(32, 0.8), PACKED)
    np.testing.assert_allclose(out.double().numpy(), expected, rtol=1e-4, atol=1e-3)


def test_twin_rejects_bad_shapes() -> None:
    twin = VehicleTwin(PARAMS, dtype=torch.float64)
    with pytest.raises(ValueError):
        twin.step(torch.zeros(3, 9), torch.zeros(3, 2), 0.8)
    with pytest.raises(ValueError):
        twin.step(torch.zeros(3, 10), torch.zeros(2, 2), 0.8)


# ---------------------------------------------------------------------------- physics


def test_acceleration_from_rest_reaches_40_kmh_and_shifts() -> None:
    states = rollout(VR.make_state(), np.array([0.0, 20.0]), 1.0, 100)
    v, gear = states[:, V.IVX], states[:, V.IGEAR]
    t_40 = 0.1 * np.argmax(v >= 40.0 / 3.6)
    assert 3.0 < t_40 < 7.0
    assert np.all(np.diff(gear) >= 0) and gear[-1] >= 4
    assert np.all(np.diff(v) > -0.02), "it only coasts (drag, rolling) during the shifts"


def test_each_shift_interrupts_the_drive_for_shift_time() -> None:
    """Substeps of 0.01 s: after each upshift the car coasts for exactly 0.3 s, then drives."""
    fine = replace(PARAMS, control_dt=PARAMS.substep)
    packed = fine.pack()
    state, speeds, gears = VR.make_state(params=fine), [], []
    for _ in range(500):
        state = VN.step(state, np.array([0.0, 20.0]), 1.0, packed)
        speeds.append(state[V.IVX])
        gears.append(state[V.IGEAR])
    accel = np.diff(speeds) / fine.substep
    shifts = np.flatnonzero(np.diff(gears)) + 1  # first index in the new gear
    assert len(shifts) >= 3
    for k in shifts:
        coasting = accel[k : k + 40] <= 0.0
        measured = np.argmin(coasting) * fine.substep  # length of the first coasting run
        assert measured == pytest.approx(fine.shift_time)


def test_braking_stops_and_holds() -> None:
    start = VR.make_state(v_x=15.0)
    states = rollout(start, np.array([0.0, 0.0]), 1.0, 60)
    v = states[:, V.IVX]
    assert np.all(v >= 0.0) and np.all(np.diff(v) <= 1e-12)
    # 15 m/s at 9 m/s^2 takes 1.7 s; the P term then brakes the last 1.5 m/s exponentially.
    assert v[17] < 1.0 and v[30] < 1e-5
    assert states[-1, V.IGEAR] == 1
    distance = states[-1, V.IX] - start[V.IX]
    assert 15.0**2 / (2 * 9.0) < distance < 13.0


@pytest.mark.parametrize("mu", [0.5, 1.0])
def test_full_lock_lateral_acceleration_saturates_at_mu_g(mu: float) -> None:
    action = np.array([PARAMS.steering_wheel_max, 12.0])
    states = rollout(VR.make_state(v_x=12.0), action, mu, 100)
    a_y = [VR.plant_info(s, action, mu, PARAMS)["lateral_acceleration"] for s in states]
    assert max(abs(a) for a in a_y) <= mu * G * 1.001
    # At the limit: the sliding front tyres' force is tilted by the lock, cos(0.5) = 0.88.
    assert np.mean(a_y[-30:]) > 0.85 * mu * G
    assert states[-1, V.IR] > 0.0  # full left lock turns left


def test_tyre_force_saturates_at_capacity_with_a_mu_free_slope() -> None:
    c, f_max = 1.2e5, 4000.0
    assert VR.fiala_lateral_force(1e-6, c, f_max) == pytest.approx(-c * 1e-6, rel=1e-4)
    assert VR.fiala_lateral_force(1e-6, c, 10 * f_max) == pytest.approx(-c * 1e-6, rel=1e-4)
    assert VR.fiala_lateral_force(3 * f_max / c, c, f_max) == pytest.approx(-f_max)
    assert VR.fiala_lateral_force(-1e3, c, f_max) == f_max
    slips = np.linspace(0.0, 0.5, 200)
    forces = np.array([-VR.fiala_lateral_force(t, c, f_max) for t in slips])
    assert np.all(np.diff(forces) >= 0.0) and forces.max() <= f_max


def test_steering_follows_the_command_within_rate_and_lock() -> None:
    action = np.array([2.0 * PARAMS.steering_wheel_max, 5.0])  # clipped to the lock
    states = rollout(VR.make_state(v_x=5.0), action, 0.8, 15)
    delta = states[:, V.IDELTA]
    assert np.all(np.abs(np.diff(delta)) <= PARAMS.road_wheel_rate_max * PARAMS.control_dt + 1e-12)
    assert np.all(np.abs(delta) <= PARAMS.road_wheel_lock)
    assert delta[4] == pytest.approx(0.4)  # at the rate limit until 0.05 rad from the command
    assert delta[-1] == pytest.approx(PARAMS.road_wheel_lock, abs=1e-6)
    info = VR.plant_info(states[-1], action, 0.8, PARAMS)
    assert info["road_wheel_angle"] == delta[-1]


def test_anti_windup_keeps_the_integrator_bounded_while_saturated() -> None:
    states = rollout(VR.make_state(), np.array([0.0, 30.0]), 0.45, 100)
    # 10 s of a saturated drive limit (and shifts); without anti-windup ~ 30 m/s x 10 s
    assert np.all(np.abs(states[:, V.IPI]) < 1.0)
    braking = rollout(VR.make_state(v_x=25.0), np.array([0.0, 0.0]), 0.45, 100)
    assert np.all(np.abs(braking[:, V.IPI]) < 1.0)


def test_cruise_integrator_removes_the_steady_error() -> None:
    states = rollout(VR.make_state(v_x=8.0), np.array([0.0, 11.0]), 0.8, 300)
    assert states[-1, V.IVX] == pytest.approx(11.0, abs=1e-3)
    assert states[-1, V.IPI] > 0.0  # the integrator carries the rolling resistance and drag


def test_trim_state_holds_its_speed() -> None:
    start = VR.make_state(v_x=11.0)
    states = rollout(start, np.array([0.0, 11.0]), 0.8, 20)
    np.testing.assert_allclose(states[:, V.IVX], 11.0, atol=1e-9)
    assert np.all(states[:, V.IGEAR] == start[V.IGEAR])


def test_info_loads_and_slip_sign() -> None:
    info = VR.plant_info(VR.make_state(v_x=10.0), np.array([0.0, 20.0]), 1.0, PARAMS)
    total = info["normal_load_front"] + info["normal_load_rear"]
    assert total == pytest.approx(PARAMS.mass * G)
    assert info["normal_load_rear"] > PARAMS.mass * G * PARAMS.l_f / PARAMS.wheelbase
    assert VR.slip_angle(10.0, -1.0) == pytest.approx(math.atan(0.1))
    assert VR.slip_angle(0.0, 0.0) == 0.0
    _, aux = VR.reference_step(VR.make_state(), np.array([99.0, -5.0]), 0.8, PARAMS)
    np.testing.assert_array_equal(aux["action"], [PARAMS.steering_wheel_max, 0.0])


# ---------------------------------------------------------------------------- bad input

finite = st.floats(allow_nan=False, allow_infinity=False)


@settings(max_examples=150, deadline=None)
@given(
    state=st.lists(finite, min_size=V.N_STATE, max_size=V.N_STATE),
    action=st.lists(finite, min_size=2, max_size=2),
    mu=finite,
)
def test_any_finite_input_gives_a_finite_admissible_state(
    state: list[float], action: list[float], mu: float
) -> None:
    out = VN.step(np.array(state), np.array(action), mu, PACKED)
    assert np.all(np.isfinite(out))
    assert out[V.IVX] >= 0.0 and abs(out[V.IDELTA]) <= PARAMS.road_wheel_lock
    assert out[V.IGEAR] in range(1, PARAMS.n_gears + 1)


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), scale=st.sampled_from([1.0, 1e3, 1e300]))
def test_extreme_rollouts_stay_finite_in_every_implementation(seed: int, scale: float) -> None:
    rng = np.random.default_rng(seed)
    states = rng.standard_normal((16, V.N_STATE)) * scale
    twin = VehicleTwin(PARAMS, dtype=torch.float64)
    twin_states = torch.tensor(states)
    for _ in range(10):
        actions = rng.standard_normal((16, 2)) * scale
        mus = np.abs(rng.standard_normal(16)) * scale
        states = VN.step_batch(states, actions, mus, PACKED)
        twin_states = twin.step(twin_states, torch.tensor(actions), torch.tensor(mus))
        assert np.all(np.isfinite(states)) and bool(torch.isfinite(twin_states).all())
        assert np.all(states[:, V.IVX] >= 0.0)
    ref, _ = VR.reference_step(states[0], actions[0], mus[0], PARAMS)
    assert np.all(np.isfinite(ref))
