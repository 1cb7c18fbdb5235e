"""The kart plant compiled with numba: :func:`step` and :func:`step_batch` on the packed
parameter array (:meth:`~smppi_gym.envs.kart.vehicle.VehicleParams.pack`), the equations of
:func:`~smppi_gym.envs.kart.vehicle_reference.reference_step` built from its very building blocks.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from smppi_gym.envs.kart.vehicle import (
    IDELTA,
    IGEAR,
    IPI,
    IPSI,
    IR,
    ITIMER,
    IVX,
    IVY,
    IX,
    IY,
    N_CONTINUOUS,
    N_STATE,
    P_BLEND_HIGH,
    P_BLEND_LOW,
    P_BRAKE,
    P_CF,
    P_CG_HEIGHT,
    P_CR,
    P_DRAG,
    P_GRAVITY,
    P_INTEGRATOR_MAX,
    P_IZ,
    P_KI,
    P_KIN_TAU,
    P_KP,
    P_LF,
    P_LOCK,
    P_LONG_SHARE,
    P_LR,
    P_MASS,
    P_MU_MAX,
    P_MU_MIN,
    P_N_GEARS,
    P_N_SUBSTEPS,
    P_ROLL,
    P_SHIFT_TIME,
    P_SLIP_SPEED_MIN,
    P_SPEED_CMD_MAX,
    P_SPEED_MAX,
    P_STEER_RATE,
    P_STEER_RATIO,
    P_STEER_TAU,
    P_STEER_WHEEL_MAX,
    P_STOP_SPEED,
    P_SUBSTEP,
    P_TABLES,
    P_WHEELBASE,
    P_YAW_RATE_MAX,
)
from smppi_gym.envs.kart.vehicle_reference import (
    axle_loads,
    dynamic_weight,
    fiala_lateral_force,
    gearbox_update,
    resistance_decel,
    speed_loop,
    steering_rate,
    stop_fade,
)

FloatArray = NDArray[np.float64]

_jit = numba.njit(cache=True)
_fiala_nb = _jit(fiala_lateral_force)
_axle_loads_nb = _jit(axle_loads)
_speed_loop_nb = _jit(speed_loop)
_stop_fade_nb = _jit(stop_fade)
_resistance_decel_nb = _jit(resistance_decel)
_steering_rate_nb = _jit(steering_rate)
_dynamic_weight_nb = _jit(dynamic_weight)
_gearbox_update_nb = _jit(gearbox_update)


@_jit
def _derivative_nb(
    x: FloatArray,
    delta_cmd: float,
    v_des: float,
    mu: float,
    a_brake: float,
    a_drive: float,
    p: FloatArray,
    dx: FloatArray,
) -> None:
    """Write the time derivative of the continuous state ``x`` (8,) into ``dx`` (8,)."""
    psi, v_x, v_y, r, delta = x[IPSI], x[IVX], x[IVY], x[IR], x[IDELTA]
    mass, gravity, l_f, l_r = p[P_MASS], p[P_GRAVITY], p[P_LF], p[P_LR]
    fade = _stop_fade_nb(v_x, p[P_STOP_SPEED])
    a_cmd, integrator_rate = _speed_loop_nb(
        v_des, v_x, x[IPI], -a_brake * fade, a_drive, p[P_KP], p[P_KI]
    )
    f_zf, f_zr = _axle_loads_nb(a_cmd, mass, gravity, l_f, l_r, p[P_CG_HEIGHT])
    long_share = a_cmd / gravity
    lat_share = math.sqrt(mu * mu - long_share * long_share)
    sin_d, cos_d = math.sin(delta), math.cos(delta)
    v_yf = v_y + l_f * r
    front_lon = v_x * cos_d + v_yf * sin_d
    front_lat = v_yf * cos_d - v_x * sin_d
    v_min = p[P_SLIP_SPEED_MIN]
    f_xf = f_zf * long_share
    f_xr = f_zr * long_share
    f_yf = _fiala_nb(front_lat / max(front_lon, v_min), p[P_CF], f_zf * lat_share)
    f_yr = _fiala_nb((v_y - l_r * r) / max(v_x, v_min), p[P_CR], f_zr * lat_share)
    a_res = _resistance_decel_nb(v_x, fade, p[P_ROLL], p[P_DRAG], mass, gravity)

    front_lateral = f_xf * sin_d + f_yf * cos_d
    vx_dot_dyn = (f_xf * cos_d - f_yf * sin_d + f_xr) / mass - a_res + r * v_y
    vy_dot_dyn = (front_lateral + f_yr) / mass - r * v_x
    r_dot_dyn = (l_f * front_lateral - l_r * f_yr) / p[P_IZ]

    r_kin = v_x * math.tan(delta) / p[P_WHEELBASE]
    vx_dot_kin = a_cmd - a_res
    vy_dot_kin = (l_r * r_kin - v_y) / p[P_KIN_TAU]
    r_dot_kin = (r_kin - r) / p[P_KIN_TAU]

    w = _dynamic_weight_nb(v_x, p[P_BLEND_LOW], p[P_BLEND_HIGH])
    dx[IX] = v_x * math.cos(psi) - v_y * math.sin(psi)
    dx[IY] = v_x * math.sin(psi) + v_y * math.cos(psi)
    dx[IPSI] = r
    dx[IVX] = vx_dot_kin + w * (vx_dot_dyn - vx_dot_kin)
    dx[IVY] = vy_dot_kin + w * (vy_dot_dyn - vy_dot_kin)
    dx[IR] = r_dot_kin + w * (r_dot_dyn - r_dot_kin)
    dx[IDELTA] = _steering_rate_nb(delta_cmd, delta, p[P_STEER_TAU], p[P_STEER_RATE])
    dx[IPI] = integrator_rate


@_jit
def _clip(value: float, low: float, high: float) -> float:
    return min(max(value, low), high)


@_jit
def _clip_continuous(x: FloatArray, p: FloatArray) -> None:
    """Clip ``v_x .. pi_integrator`` of ``x`` in place (bounds of ``state_bounds``)."""
    x[IVX] = _clip(x[IVX], 0.0, p[P_SPEED_MAX])
    x[IVY] = _clip(x[IVY], -p[P_SPEED_MAX], p[P_SPEED_MAX])
    x[IR] = _clip(x[IR], -p[P_YAW_RATE_MAX], p[P_YAW_RATE_MAX])
    x[IDELTA] = _clip(x[IDELTA], -p[P_LOCK], p[P_LOCK])
    x[IPI] = _clip(x[IPI], -p[P_INTEGRATOR_MAX], p[P_INTEGRATOR_MAX])


@_jit
def _step_into(
    state: FloatArray,
    action: FloatArray,
    mu: float,
    p: FloatArray,
    out: FloatArray,
    work: FloatArray,
) -> None:
    """One control step of one car from ``state`` (10,) into ``out`` (10,).

    ``work`` is a ``(6, 8)`` scratch array, reused across calls so the loop allocates nothing.
    """
    x, k1, k2, k3, k4, tmp = work[0], work[1], work[2], work[3], work[4], work[5]
    for i in range(N_CONTINUOUS):
        x[i] = state[i]
    _clip_continuous(x, p)
    n_gears = p[P_N_GEARS]
    gear = _clip(math.floor(state[IGEAR] + 0.5), 1.0, n_gears)
    timer = _clip(state[ITIMER], 0.0, p[P_SHIFT_TIME])

    delta_cmd = _clip(action[0], -p[P_STEER_WHEEL_MAX], p[P_STEER_WHEEL_MAX]) / p[P_STEER_RATIO]
    v_des = _clip(action[1], 0.0, p[P_SPEED_CMD_MAX])
    mu = _clip(mu, p[P_MU_MIN], p[P_MU_MAX])
    a_grip = mu * p[P_GRAVITY] * p[P_LONG_SHARE]
    a_brake = min(p[P_BRAKE], a_grip)
    h = p[P_SUBSTEP]
    n = int(n_gears)
    for _ in range(int(p[P_N_SUBSTEPS])):
        g = int(gear) - 1
        a_drive = 0.0 if timer > 0.0 else min(p[P_TABLES + g], a_grip)
        _derivative_nb(x, delta_cmd, v_des, mu, a_brake, a_drive, p, k1)
        for i in range(N_CONTINUOUS):
            tmp[i] = x[i] + 0.5 * h * k1[i]
        _derivative_nb(tmp, delta_cmd, v_des, mu, a_brake, a_drive, p, k2)
        for i in range(N_CONTINUOUS):
            tmp[i] = x[i] + 0.5 * h * k2[i]
        _derivative_nb(tmp, delta_cmd, v_des, mu, a_brake, a_drive, p, k3)
        for i in range(N_CONTINUOUS):
            tmp[i] = x[i] + h * k3[i]
        _derivative_nb(tmp, delta_cmd, v_des, mu, a_brake, a_drive, p, k4)
        for i in range(N_CONTINUOUS):
            x[i] = x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        _clip_continuous(x, p)
        gear, timer = _gearbox_update_nb(
            gear,
            timer,
            x[IVX],
            p[P_TABLES + n + g],
            p[P_TABLES + 2 * n + g],
            p[P_SHIFT_TIME],
            h,
        )
    for i in range(N_CONTINUOUS):
        out[i] = x[i]
    out[IGEAR] = gear
    out[ITIMER] = timer


@_jit
def step(state: FloatArray, action: FloatArray, mu: float, params_array: FloatArray) -> FloatArray:
    """One control step of one car (numba): the equations of :func:`reference_step`.

    Args:
        state: ``(10,)`` float64 plant state.
        action: ``(2,)`` float64 ``[steering-wheel angle (rad), desired speed (m/s)]``.
        mu: road friction under the car, held over the step.
        params_array: :meth:`VehicleParams.pack`, packed once.

    Returns:
        The new state ``(10,)``; the inputs are clipped as in :func:`reference_step`.
    """
    out = np.empty(N_STATE)
    _step_into(state, action, mu, params_array, out, np.empty((6, N_CONTINUOUS)))
    return out


@_jit
def step_batch(
    states: FloatArray, actions: FloatArray, mu: FloatArray, params_array: FloatArray
) -> FloatArray:
    """One control step of ``N`` independent cars (numba).

    Args:
        states: ``(N, 10)`` float64 plant states.
        actions: ``(N, 2)`` float64 actions.
        mu: ``(N,)`` float64 road friction under each car.
        params_array: :meth:`VehicleParams.pack`.

    Returns:
        The new states ``(N, 10)``.
    """
    out = np.empty_like(states)
    work = np.empty((6, N_CONTINUOUS))
    for k in range(states.shape[0]):
        _step_into(states[k], actions[k], mu[k], params_array, out[k], work)
    return out
