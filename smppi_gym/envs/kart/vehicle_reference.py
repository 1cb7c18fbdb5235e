"""The kart plant in plain Python: the scalar building blocks and the reference step.

:func:`reference_step` is the specification of the equations in
:mod:`smppi_gym.envs.kart.vehicle`; the building blocks (tyre, loads, speed loop, servo, blend,
gearbox) are also what :mod:`smppi_gym.envs.kart.vehicle_numba` compiles, so the two cannot drift
apart.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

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
    VehicleParams,
)

FloatArray = NDArray[np.float64]


# --------------------------------------------------------------------------------------------
# Scalar building blocks. Plain Python: the reference calls them as they are, and numba compiles
# them (the ``_nb`` copies below) for the fast path, so the two cannot drift apart.
# --------------------------------------------------------------------------------------------


def fiala_lateral_force(tan_alpha: float, stiffness: float, f_max: float) -> float:
    """Lateral force (N) of one axle by the Fiala brush model.

    Args:
        tan_alpha: tangent of the slip angle, the wheel's lateral over its longitudinal velocity
            (positive when the wheel slides to its left).
        stiffness: cornering stiffness ``C`` (N/rad), the small-slip slope, independent of mu.
        f_max: lateral force capacity (N), ``> 0``.

    Returns:
        The force along the wheel's lateral axis, opposing the slip. It is the textbook cubic
        ``-C t + C^2 |t| t / (3 f_max) - C^3 t^3 / (27 f_max^2)`` for ``|t| < 3 f_max / C`` and
        ``-sign(t) f_max`` beyond, written as ``f_max (1 - (1 - u)^3)`` with
        ``u = min(C |t| / (3 f_max), 1)``.
    """
    u = min(stiffness * abs(tan_alpha) / (3.0 * f_max), 1.0)
    w = 1.0 - u
    return -math.copysign(f_max * (1.0 - w * w * w), tan_alpha)


def axle_loads(
    a_long: float, mass: float, gravity: float, l_f: float, l_r: float, cg_height: float
) -> tuple[float, float]:
    """Normal loads ``(F_zf, F_zr)`` (N) under a longitudinal acceleration ``a_long`` (m/s^2).

    Static split plus the load transfer ``m a_long h / L`` from the front to the rear axle.
    """
    wheelbase = l_f + l_r
    f_zf = mass * (gravity * l_r - a_long * cg_height) / wheelbase
    f_zr = mass * (gravity * l_f + a_long * cg_height) / wheelbase
    return f_zf, f_zr


def speed_loop(
    v_des: float, v_x: float, integrator: float, a_min: float, a_max: float, k_p: float, k_i: float
) -> tuple[float, float]:
    """PI speed loop with conditional-integration anti-windup.

    Args:
        v_des, v_x: desired and actual speed (m/s).
        integrator: the integral of the speed error (m).
        a_min, a_max: acceleration limits (m/s^2), ``a_min <= 0 <= a_max``.
        k_p, k_i: gains (1/s, 1/s^2).

    Returns:
        ``(a_cmd, d integrator / dt)``: the clipped acceleration command (m/s^2) and the
        integrator's rate (m/s), zero while the clip holds the command against the error.
    """
    error = v_des - v_x
    a_raw = k_p * error + k_i * integrator
    a_cmd = min(max(a_raw, a_min), a_max)
    # The raw command lies beyond a limit in the direction the error pushes: integrating would
    # only wind up. The product form is the same test for both limits.
    integrator_rate = 0.0 if (a_raw - a_cmd) * error > 0.0 else error
    return a_cmd, integrator_rate


def stop_fade(v_x: float, stop_speed: float) -> float:
    """Factor (0..1) on the brakes and rolling resistance: 0 at rest, 1 from ``stop_speed`` up."""
    return min(max(v_x / stop_speed, 0.0), 1.0)


def resistance_decel(
    v_x: float, fade: float, rolling: float, drag: float, mass: float, gravity: float
) -> float:
    """Deceleration (m/s^2) from rolling resistance and aero drag ``drag v_x^2``, faded at rest."""
    return fade * (rolling * gravity + drag / mass * v_x * v_x)


def steering_rate(delta_cmd: float, delta: float, time_constant: float, rate_max: float) -> float:
    """Road-wheel angle rate (rad/s): a first-order servo to ``delta_cmd``, rate-clipped."""
    return min(max((delta_cmd - delta) / time_constant, -rate_max), rate_max)


def dynamic_weight(v_x: float, v_low: float, v_high: float) -> float:
    """Weight of the dynamic model in the low-speed blend: 0 below ``v_low``, 1 above ``v_high``."""
    return min(max((v_x - v_low) / (v_high - v_low), 0.0), 1.0)


def gearbox_update(
    gear: float, timer: float, v_x: float, v_up: float, v_down: float, shift_time: float, dt: float
) -> tuple[float, float]:
    """One substep of the automatic gearbox.

    Args:
        gear: current gear (a whole number stored as float).
        timer: torque interruption left (s).
        v_x: speed after the substep (m/s).
        v_up, v_down: the current gear's upshift and downshift speeds (m/s; +inf / -inf where
            there is no gear to shift to).
        shift_time: interruption per shift (s).
        dt: substep (s).

    Returns:
        ``(gear, timer)`` after the substep. A shift waits until the last one is over.
    """
    timer = timer - dt
    # Snap the float residue so that a shift_time of k substeps interrupts exactly k substeps.
    if timer < 0.5 * dt:
        timer = 0.0
    if timer == 0.0:
        if v_x > v_up:
            return gear + 1.0, shift_time
        if v_x < v_down:
            return gear - 1.0, shift_time
    return gear, timer


def slip_angle(v_x: float, v_y: float) -> float:
    """Body slip angle ``sigma = -atan(v_y / |v_x|)`` (rad), the paper's slip cost term.

    Positive when the car slides to its right (``v_y < 0``); computed as ``-atan2(v_y, |v_x|)``,
    so it is finite at rest (0) and +-pi/2 for a purely sideways motion.
    """
    return -math.atan2(v_y, abs(v_x))


def normal_loads(a_long: float, params: VehicleParams) -> tuple[float, float]:
    """Normal loads ``(F_zf, F_zr)`` (N) of ``params``' car under ``a_long`` (m/s^2)."""
    p = params
    return axle_loads(a_long, p.mass, p.gravity, p.l_f, p.l_r, p.cg_height)


def clip_action(action: ArrayLike, params: VehicleParams) -> FloatArray:
    """The action ``(2,)`` clipped to ``[action_low, action_high]``, as every step does."""
    return np.clip(np.asarray(action, dtype=np.float64), params.action_low, params.action_high)


def make_state(
    x: float = 0.0,
    y: float = 0.0,
    psi: float = 0.0,
    v_x: float = 0.0,
    params: VehicleParams | None = None,
) -> FloatArray:
    """A state ``(10,)`` driving straight at ``v_x`` (m/s), in trim.

    The gear is the lowest the schedule allows at ``v_x`` and the PI integrator holds ``v_x``
    against the rolling resistance and drag, so a run started at speed has no start transient.
    """
    p = params if params is not None else VehicleParams()
    state = np.zeros(N_STATE)
    state[[IX, IY, IPSI, IVX]] = x, y, psi, v_x
    state[IGEAR] = 1.0 + sum(v_x > v for v in p.upshift_speeds)
    fade = stop_fade(v_x, p.stop_speed)
    a_res = resistance_decel(v_x, fade, p.rolling_resistance, p.drag_coefficient, p.mass, p.gravity)
    state[IPI] = a_res / p.speed_ki
    return state


# --------------------------------------------------------------------------------------------
# Reference implementation (plain Python on VehicleParams).
# --------------------------------------------------------------------------------------------


class _Forces(NamedTuple):
    """Intermediate quantities of one derivative evaluation (SI units)."""

    a_cmd: float
    integrator_rate: float
    f_zf: float
    f_zr: float
    f_xf: float
    f_xr: float
    f_yf: float
    f_yr: float


class _StepInputs(NamedTuple):
    """What stays constant over one control step: clipped commands and friction limits."""

    delta_cmd: float  # rad, road-wheel command
    v_des: float  # m/s
    mu: float
    a_brake: float  # m/s^2, brake limit under mu (> 0)
    a_grip: float  # m/s^2, longitudinal friction limit mu g sqrt(1 - reserve^2)


def _step_inputs(action: ArrayLike, mu: float, params: VehicleParams) -> _StepInputs:
    steer, v_des = clip_action(action, params)
    mu = min(max(float(mu), params.mu_min), params.mu_max)
    a_grip = mu * params.gravity * params.longitudinal_friction_share
    return _StepInputs(
        float(steer) / params.steering_ratio,
        float(v_des),
        mu,
        min(params.brake_decel_max, a_grip),
        a_grip,
    )


def _drive_limit(gear: float, timer: float, inputs: _StepInputs, params: VehicleParams) -> float:
    """Drive acceleration limit (m/s^2) in ``gear``: zero while a shift interrupts the torque."""
    if timer > 0.0:
        return 0.0
    return min(params.drive_accel_max[int(gear) - 1], inputs.a_grip)


def _reference_forces(
    x: FloatArray, inputs: _StepInputs, a_drive: float, params: VehicleParams
) -> _Forces:
    p = params
    v_x, v_y, r, delta, integrator = x[IVX], x[IVY], x[IR], x[IDELTA], x[IPI]
    fade = stop_fade(v_x, p.stop_speed)
    a_cmd, integrator_rate = speed_loop(
        inputs.v_des, v_x, integrator, -inputs.a_brake * fade, a_drive, p.speed_kp, p.speed_ki
    )
    f_zf, f_zr = normal_loads(a_cmd, p)
    long_share = a_cmd / p.gravity
    lat_share = math.sqrt(inputs.mu * inputs.mu - long_share * long_share)
    sin_d, cos_d = math.sin(delta), math.cos(delta)
    v_yf = v_y + p.l_f * r
    front_lon = v_x * cos_d + v_yf * sin_d
    front_lat = v_yf * cos_d - v_x * sin_d
    tan_alpha_f = front_lat / max(front_lon, p.slip_speed_min)
    tan_alpha_r = (v_y - p.l_r * r) / max(v_x, p.slip_speed_min)
    return _Forces(
        a_cmd=a_cmd,
        integrator_rate=integrator_rate,
        f_zf=f_zf,
        f_zr=f_zr,
        f_xf=f_zf * long_share,
        f_xr=f_zr * long_share,
        f_yf=fiala_lateral_force(tan_alpha_f, p.cornering_stiffness_front, f_zf * lat_share),
        f_yr=fiala_lateral_force(tan_alpha_r, p.cornering_stiffness_rear, f_zr * lat_share),
    )


def _reference_derivative(
    x: FloatArray, inputs: _StepInputs, a_drive: float, params: VehicleParams
) -> FloatArray:
    """Time derivative ``(8,)`` of the continuous state ``x`` (``X .. pi_integrator``)."""
    p = params
    psi, v_x, v_y, r, delta = x[IPSI], x[IVX], x[IVY], x[IR], x[IDELTA]
    f = _reference_forces(x, inputs, a_drive, p)
    sin_d, cos_d = math.sin(delta), math.cos(delta)
    a_res = resistance_decel(
        v_x,
        stop_fade(v_x, p.stop_speed),
        p.rolling_resistance,
        p.drag_coefficient,
        p.mass,
        p.gravity,
    )

    front_lateral = f.f_xf * sin_d + f.f_yf * cos_d  # front axle force along the body's y
    vx_dot_dyn = (f.f_xf * cos_d - f.f_yf * sin_d + f.f_xr) / p.mass - a_res + r * v_y
    vy_dot_dyn = (front_lateral + f.f_yr) / p.mass - r * v_x
    r_dot_dyn = (p.l_f * front_lateral - p.l_r * f.f_yr) / p.yaw_inertia

    r_kin = v_x * math.tan(delta) / p.wheelbase  # no-slip yaw rate; rear axle moves straight
    vx_dot_kin = f.a_cmd - a_res
    vy_dot_kin = (p.l_r * r_kin - v_y) / p.kinematic_time_constant
    r_dot_kin = (r_kin - r) / p.kinematic_time_constant

    w = dynamic_weight(v_x, p.kinematic_blend_low, p.kinematic_blend_high)
    return np.array(
        [
            v_x * math.cos(psi) - v_y * math.sin(psi),
            v_x * math.sin(psi) + v_y * math.cos(psi),
            r,
            vx_dot_kin + w * (vx_dot_dyn - vx_dot_kin),
            vy_dot_kin + w * (vy_dot_dyn - vy_dot_kin),
            r_dot_kin + w * (r_dot_dyn - r_dot_kin),
            steering_rate(inputs.delta_cmd, delta, p.steering_time_constant, p.road_wheel_rate_max),
            f.integrator_rate,
        ]
    )


def _rk4(f: Callable[[FloatArray], FloatArray], x: FloatArray, h: float) -> FloatArray:
    k1 = f(x)
    k2 = f(x + 0.5 * h * k1)
    k3 = f(x + 0.5 * h * k2)
    k4 = f(x + h * k3)
    return x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def _project(state: ArrayLike, params: VehicleParams) -> FloatArray:
    """A float64 copy ``(10,)`` of ``state`` clipped to the admissible set (module docstring)."""
    x = np.array(state, dtype=np.float64)
    low, high = params.state_bounds()
    x[IVX : IPI + 1] = np.clip(x[IVX : IPI + 1], low, high)
    x[IGEAR] = min(max(math.floor(x[IGEAR] + 0.5), 1.0), float(params.n_gears))
    x[ITIMER] = min(max(x[ITIMER], 0.0), params.shift_time)
    return x


def reference_step(
    state: ArrayLike, action: ArrayLike, mu: float, params: VehicleParams | None = None
) -> tuple[FloatArray, dict[str, Any]]:
    """One control step, plain Python: ``n_substeps`` RK4 substeps, gearbox after each.

    Args:
        state: ``(10,)`` plant state (layout in the module docstring); clipped first.
        action: ``(2,)`` ``[steering-wheel angle (rad), desired speed (m/s)]``; clipped first.
        mu: road friction under the car, held over the step; clipped to ``[mu_min, mu_max]``.
        params: vehicle parameters (default :class:`VehicleParams`).

    Returns:
        ``(new_state (10,), aux)`` with ``aux`` = :func:`plant_info` of the new state plus
        ``"action"``, the clipped action ``(2,)``.
    """
    p = params if params is not None else VehicleParams()
    x = _project(state, p)
    inputs = _step_inputs(action, mu, p)
    low, high = p.state_bounds()
    _, v_up, v_down = p.gear_tables()
    cont, gear, timer = x[:N_CONTINUOUS], x[IGEAR], x[ITIMER]
    for _ in range(p.n_substeps):
        a_drive = _drive_limit(gear, timer, inputs, p)
        derivative = functools.partial(
            _reference_derivative, inputs=inputs, a_drive=a_drive, params=p
        )
        cont = _rk4(derivative, cont, p.substep)
        cont[IVX : IPI + 1] = np.clip(cont[IVX : IPI + 1], low, high)
        g = int(gear) - 1
        gear, timer = gearbox_update(
            gear, timer, cont[IVX], v_up[g], v_down[g], p.shift_time, p.substep
        )
    new_state = np.concatenate([cont, [gear, timer]])
    aux = plant_info(new_state, action, mu, p)
    aux["action"] = clip_action(action, p)
    return new_state, aux


def plant_info(
    state: ArrayLike, action: ArrayLike, mu: float, params: VehicleParams | None = None
) -> dict[str, Any]:
    """Diagnostics of the plant in ``state`` under ``action`` and ``mu`` (plain Python).

    Returns a dict of Python scalars: ``road_wheel_angle`` (rad), ``slip_angle`` (rad, see
    :func:`slip_angle`), ``accel_command`` (m/s^2, the PI loop's clipped command),
    ``longitudinal_acceleration`` / ``lateral_acceleration`` (m/s^2, of the CG along the body's
    x / y: ``dv_x/dt - r v_y`` / ``dv_y/dt + r v_x``), ``normal_load_front`` /
    ``normal_load_rear`` (N), ``lateral_force_front`` / ``lateral_force_rear`` (N, tyre frame),
    ``gear`` (int), ``shifting`` (bool).
    """
    p = params if params is not None else VehicleParams()
    x = _project(state, p)
    inputs = _step_inputs(action, mu, p)
    a_drive = _drive_limit(x[IGEAR], x[ITIMER], inputs, p)
    f = _reference_forces(x, inputs, a_drive, p)
    dx = _reference_derivative(x[:N_CONTINUOUS], inputs, a_drive, p)
    return {
        "road_wheel_angle": float(x[IDELTA]),
        "slip_angle": slip_angle(x[IVX], x[IVY]),
        "accel_command": f.a_cmd,
        "longitudinal_acceleration": float(dx[IVX] - x[IR] * x[IVY]),
        "lateral_acceleration": float(dx[IVY] + x[IR] * x[IVX]),
        "normal_load_front": f.f_zf,
        "normal_load_rear": f.f_zr,
        "lateral_force_front": f.f_yf,
        "lateral_force_rear": f.f_yr,
        "gear": int(x[IGEAR]),
        "shifting": bool(x[ITIMER] > 0.0),
    }
