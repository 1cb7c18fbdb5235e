"""The vehicle plant of KartTrack-v0: a Volvo-XC90-like car on a dynamic single-track model.

One control step (``control_dt`` = 0.1 s, the 10 Hz action of Kim et al., RA-L 2022, section V)
is ``n_substeps`` = 10 classical RK4 substeps of ``substep`` = 0.01 s. The equations:

- **Dynamic single-track (bicycle) model** in the body frame (x forward, y left, yaw
  counter-clockwise)::

      m (dv_x/dt - r v_y) = F_xf cos(delta) - F_yf sin(delta) + F_xr - m a_res
      m (dv_y/dt + r v_x) = F_xf sin(delta) + F_yf cos(delta) + F_yr
      I_z dr/dt           = l_f (F_xf sin(delta) + F_yf cos(delta)) - l_r F_yr

  with ``a_res`` the rolling resistance plus aero drag per unit mass.
- **Tyres**: per axle a Fiala brush model (:func:`fiala_lateral_force`) whose small-slip
  cornering stiffness does not depend on mu and which saturates at the axle's lateral capacity
  ``sqrt((mu F_z)^2 - F_x^2)`` (friction ellipse with the longitudinal force).
- **Longitudinal forces**: the PI speed loop's acceleration command ``a_cmd`` is shared between the
  axles in proportion to their normal loads (ideal all-wheel drive and brake balance), so both
  axles use the same fraction ``a_cmd / g`` of their friction. ``|a_cmd|`` is limited to
  ``mu g sqrt(1 - lateral_reserve^2)`` (an ideal ABS / traction control keeps a lateral reserve), to
  ``brake_decel_max`` when braking and to the gear's ``drive_accel_max`` when driving.
- **Load transfer**: ``F_zf = m (g l_r - a_cmd h) / L``, ``F_zr = m (g l_f + a_cmd h) / L``
  (:func:`axle_loads`); the parameter checks keep both positive.
- **Steering actuator**: the road-wheel angle follows the steering-wheel command divided by the
  steering ratio as a first-order servo (``steering_time_constant``) whose rate is clipped to
  ``road_wheel_rate_max`` (:func:`steering_rate`); the command is clipped to the lock.
- **PI speed loop** on ``v_des - v_x`` with conditional-integration anti-windup
  (:func:`speed_loop`). During a gear shift the drive limit is zero (torque interruption); the
  brakes still work, and the anti-windup sees the interruption as saturation.
- **Automatic gearbox** by speed thresholds with hysteresis (:func:`gearbox_update`), one gear per
  shift, each shift interrupting the drive for ``shift_time``. Gear and shift timer are discrete:
  they update once per substep, after the RK4 update, and are held constant across its stages.
- **Low speed**: the derivatives of ``(v_x, v_y, r)`` blend linearly in ``v_x`` from a kinematic
  bicycle (below ``kinematic_blend_low``; ``v_y`` and ``r`` relax to their no-slip values with
  ``kinematic_time_constant``) to the dynamic model (above ``kinematic_blend_high``). Brakes and
  rolling resistance fade to zero below ``stop_speed``, so they hold the car at rest without
  pushing it backwards; ``v_x`` is also clamped to ``>= 0`` after each substep. No reversing.

State layout (float64, shape ``(10,)``), see :data:`STATE_NAMES`::

    [X (m), Y (m), psi (rad), v_x (m/s), v_y (m/s), r (rad/s),
     delta (road-wheel angle, rad), pi_integrator (integral of v_des - v_x, m),
     gear (1 .. n_gears, stored as a float), shift_timer (torque interruption left, s)]

``psi`` is not wrapped. Action layout ``(2,)``: ``[steering-wheel angle command (rad), desired
speed (m/s)]``; the steering-wheel angle maps to the road wheels through ``steering_ratio``
(CarMaker's convention; ``+-road_wheel_lock * steering_ratio`` = +-8 rad at the lock).

Bad input: every step first clips the action to ``action_low .. action_high``, mu to
``mu_min .. mu_max`` and the state to its admissible set (``v_x`` in ``[0, speed_max]``,
``|v_y| <= speed_max``, ``|r| <= yaw_rate_max``, ``|delta| <= road_wheel_lock``,
``|pi_integrator| <= integrator_max``, gear rounded into ``1 .. n_gears``, timer in
``[0, shift_time]``; the continuous bounds again after every substep), so any finite input gives
a finite state. Non-finite inputs are the caller's
to reject (the env raises ``ValueError``).

Three implementations share these equations:

- :func:`reference_step`: plain Python, readable, slow; the specification.
- :func:`step` / :func:`step_batch`: the same equations compiled with numba (``cache=True``,
  fastmath off) on a packed ``float64`` parameter array (:meth:`VehicleParams.pack`); the scalar
  building blocks (tyre, loads, speed loop, servo, blend, gearbox) are the very functions the
  reference calls, compiled.
- :class:`smppi_gym.envs.kart.vehicle_torch.VehicleTwin`: batched torch, for MPC rollouts.
"""

from __future__ import annotations

import functools
import hashlib
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

STATE_NAMES: tuple[str, ...] = (
    "X",
    "Y",
    "psi",
    "v_x",
    "v_y",
    "r",
    "delta",
    "pi_integrator",
    "gear",
    "shift_timer",
)
"""Names of the state entries, in order; units in the module docstring."""
IX, IY, IPSI, IVX, IVY, IR, IDELTA, IPI, IGEAR, ITIMER = range(10)
N_STATE = 10
N_CONTINUOUS = 8
"""The first 8 state entries are integrated by RK4; gear and shift timer are discrete."""
N_ACTION = 2


@dataclass(frozen=True)
class VehicleParams:
    """Parameters of the kart plant, a car like a 2016 Volvo XC90 (DESIGN.md section 7).

    "estimate" marks values chosen as plausible for the class, not measured. Fields are SI.
    """

    # --- chassis ---
    mass: float = 2060.0
    """kg. Published kerb weight of a 2016 XC90."""
    l_f: float = 1.40
    """m, CG to front axle. Estimate: about 53 % static front load on the published 2.985 m
    wheelbase."""
    l_r: float = 1.585
    """m, CG to rear axle; ``l_f + l_r`` is the published wheelbase 2.985 m."""
    yaw_inertia: float = 4570.0
    """kg m^2. Estimate, ``I_z ~ m l_f l_r``."""
    cg_height: float = 0.7
    """m, CG height for the longitudinal load transfer. Estimate for an SUV."""
    gravity: float = 9.81
    """m/s^2."""
    # --- tyres ---
    cornering_stiffness_front: float = 1.2e5
    """N/rad per axle (both tyres). Estimate; independent of mu (the Fiala small-slip slope)."""
    cornering_stiffness_rear: float = 1.4e5
    """N/rad per axle. Estimate (more rear than front stiffness gives a mild understeer)."""
    lateral_reserve: float = 0.1
    """Fraction of mu F_z the friction ellipse always keeps for the lateral force: the
    longitudinal command is limited to ``mu g sqrt(1 - lateral_reserve^2)`` (ideal ABS /
    traction control). Modelling choice; it also keeps the Fiala capacity strictly positive."""
    slip_speed_min: float = 0.5
    """m/s, floor on the wheel's longitudinal speed in the slip-angle quotient. Numerical; it
    only acts where the kinematic blend gives the tyres no weight or the tyre is saturated."""
    # --- steering ---
    steering_ratio: float = 16.0
    """Steering-wheel angle / road-wheel angle. Typical for the class (CarMaker convention)."""
    road_wheel_lock: float = 0.5
    """rad, road-wheel lock (8 rad at the steering wheel). Estimate from the published 11.8 m
    turning circle (``asin(L / 5.9 m)`` ~ 0.53 rad); DESIGN.md's starting set said 0.6."""
    road_wheel_rate_max: float = 1.0
    """rad/s at the road wheel (16 rad/s ~ 920 deg/s at the steering wheel). Estimate: a fast
    electric power-steering actuator."""
    steering_time_constant: float = 0.05
    """s, first-order lag of the steering servo before its rate limit. Estimate."""
    # --- powertrain and brakes ---
    brake_decel_max: float = 9.0
    """m/s^2, brake limit before the friction limit. DESIGN.md estimate."""
    drive_accel_max: tuple[float, ...] = (4.0, 3.4, 2.7, 2.0, 1.5, 1.1)
    """m/s^2 per gear 1..6: the drive limit (engine torque x overall ratio / (m r_wheel), capped
    at the 4 m/s^2 traction limit of DESIGN.md). Estimate, decreasing with the gear."""
    upshift_speeds: tuple[float, ...] = (3.5, 7.0, 10.5, 15.0, 20.0)
    """m/s; above entry k, gear k+1 shifts up to k+2. Estimate, placed so that laps at
    40-60 km/h shift between gears 2 and 5."""
    downshift_speeds: tuple[float, ...] = (2.0, 5.0, 8.0, 12.0, 16.5)
    """m/s; below entry k, gear k+2 shifts down to k+1. Each lies below the matching upshift
    speed (hysteresis)."""
    shift_time: float = 0.3
    """s, drive-torque interruption on each shift (brakes unaffected). Estimate."""
    drag_coefficient: float = 0.4
    """N/(m/s)^2, aero drag ``F = c v_x^2``. DESIGN.md estimate (~1/2 rho c_d A)."""
    rolling_resistance: float = 0.012
    """Rolling-resistance coefficient (force / weight). Typical passenger-car tyre on asphalt."""
    stop_speed: float = 0.2
    """m/s; brakes and rolling resistance fade linearly to zero below it, so they cannot push
    the car backwards. Modelling choice."""
    # --- speed loop ---
    speed_kp: float = 4.0
    """1/s, proportional gain of the PI speed loop (acceleration per speed error). DESIGN.md,
    tuned on the prototype."""
    speed_ki: float = 0.5
    """1/s^2, integral gain. DESIGN.md, tuned on the prototype."""
    # --- integration ---
    substep: float = 0.01
    """s, RK4 substep."""
    control_dt: float = 0.1
    """s, one control step (a whole number of substeps)."""
    kinematic_blend_low: float = 1.5
    """m/s; at and below it the kinematic bicycle alone gives the derivatives."""
    kinematic_blend_high: float = 3.0
    """m/s; at and above it the dynamic model alone gives the derivatives."""
    kinematic_time_constant: float = 0.05
    """s, relaxation of v_y and r to the kinematic no-slip values at low speed. Modelling
    choice."""
    # --- input bounds (clipped on every step) ---
    speed_command_max: float = 30.0
    """m/s, upper bound of the desired-speed action (108 km/h); the lower bound is 0."""
    mu_min: float = 0.05
    """Smallest road friction accepted (larger than 0 keeps the tyres' capacity positive)."""
    mu_max: float = 2.0
    """Largest road friction accepted."""
    speed_max: float = 100.0
    """m/s, bound on v_x and |v_y| in the state (far above what the drive reaches)."""
    yaw_rate_max: float = 50.0
    """rad/s, bound on |r| in the state."""
    integrator_max: float = 500.0
    """m, bound on |pi_integrator| in the state (the anti-windup keeps it far smaller)."""

    def __post_init__(self) -> None:
        positive = (
            "mass l_f l_r yaw_inertia cg_height gravity cornering_stiffness_front "
            "cornering_stiffness_rear slip_speed_min steering_ratio road_wheel_lock "
            "road_wheel_rate_max steering_time_constant brake_decel_max stop_speed speed_kp "
            "speed_ki substep control_dt kinematic_time_constant speed_command_max mu_min "
            "speed_max yaw_rate_max integrator_max"
        ).split()
        for name in positive:
            if not getattr(self, name) > 0.0:
                raise ValueError(f"VehicleParams.{name} must be > 0, got {getattr(self, name)}")
        for name in ("shift_time", "drag_coefficient", "rolling_resistance"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"VehicleParams.{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 < self.lateral_reserve < 1.0:
            raise ValueError(f"lateral_reserve must lie in (0, 1), got {self.lateral_reserve}")
        if not self.mu_min <= self.mu_max:
            raise ValueError("mu_min must not exceed mu_max")
        if not 0.0 <= self.kinematic_blend_low < self.kinematic_blend_high:
            raise ValueError("need 0 <= kinematic_blend_low < kinematic_blend_high")
        ratio = self.control_dt / self.substep
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError("control_dt must be a whole number of substeps")
        n = len(self.drive_accel_max)
        if n < 1 or len(self.upshift_speeds) != n - 1 or len(self.downshift_speeds) != n - 1:
            raise ValueError("need n_gears drive limits and n_gears - 1 up- and downshift speeds")
        if any(a <= 0.0 for a in self.drive_accel_max):
            raise ValueError("drive_accel_max must be > 0 in every gear")
        up, down = np.asarray(self.upshift_speeds), np.asarray(self.downshift_speeds)
        if np.any(np.diff(up) <= 0) or np.any(np.diff(down) <= 0) or np.any(down >= up):
            raise ValueError("shift speeds must increase, each downshift below its upshift")
        # The longitudinal command never exceeds these, so both axle loads stay positive.
        a_long_max = max(self.brake_decel_max, *self.drive_accel_max)
        if a_long_max * self.cg_height >= self.gravity * min(self.l_f, self.l_r):
            raise ValueError("brake/drive limits too large for the CG height: an axle would lift")

    @property
    def wheelbase(self) -> float:
        """m, ``l_f + l_r``."""
        return self.l_f + self.l_r

    @property
    def n_gears(self) -> int:
        """Number of forward gears."""
        return len(self.drive_accel_max)

    @property
    def n_substeps(self) -> int:
        """RK4 substeps per control step."""
        return round(self.control_dt / self.substep)

    @property
    def steering_wheel_max(self) -> float:
        """rad, steering-wheel angle at the lock (``road_wheel_lock * steering_ratio``)."""
        return self.road_wheel_lock * self.steering_ratio

    @property
    def action_low(self) -> FloatArray:
        """Lower action bounds ``[steering-wheel angle (rad), desired speed (m/s)]``."""
        return np.array([-self.steering_wheel_max, 0.0])

    @property
    def action_high(self) -> FloatArray:
        """Upper action bounds ``[steering-wheel angle (rad), desired speed (m/s)]``."""
        return np.array([self.steering_wheel_max, self.speed_command_max])

    @property
    def longitudinal_friction_share(self) -> float:
        """``sqrt(1 - lateral_reserve^2)``: the share of mu g the longitudinal command may use."""
        return math.sqrt(1.0 - self.lateral_reserve**2)

    def gear_tables(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Per-gear tables, each ``(n_gears,)``, indexed by ``gear - 1``.

        Returns ``(drive limit m/s^2, upshift speed m/s, downshift speed m/s)``; the top gear's
        upshift speed is +inf and first gear's downshift speed -inf, so lookups need no branch.
        """
        drive = np.array(self.drive_accel_max, dtype=np.float64)
        up = np.array([*self.upshift_speeds, np.inf])
        down = np.array([-np.inf, *self.downshift_speeds])
        return drive, up, down

    def state_bounds(self) -> tuple[FloatArray, FloatArray]:
        """Bounds ``(low, high)``, each ``(5,)``, of the state entries ``v_x .. pi_integrator``."""
        high = np.array(
            [
                self.speed_max,
                self.speed_max,
                self.yaw_rate_max,
                self.road_wheel_lock,
                self.integrator_max,
            ]
        )
        low = -high
        low[0] = 0.0  # no reversing
        return low, high

    def pack(self) -> FloatArray:
        """The parameters as the ``float64`` array the numba functions take.

        Layout: the scalars of :data:`PACKED_SCALARS` at the ``P_*`` indices, then the three
        :meth:`gear_tables` back to back from :data:`P_TABLES`. Pack once, reuse for every step.
        """
        scalars = [float(getattr(self, name)) for name in PACKED_SCALARS]
        return np.concatenate([np.array(scalars), *self.gear_tables()])

    def plant_hash(self) -> str:
        """A short hash of the packed parameters: a learned model trained on another plant is
        refused (see :func:`smppi_gym.models.vehicle_mlp.load_model`)."""
        return hashlib.sha256(np.ascontiguousarray(self.pack()).tobytes()).hexdigest()[:16]


PACKED_SCALARS: tuple[str, ...] = (
    "mass",
    "l_f",
    "l_r",
    "wheelbase",
    "yaw_inertia",
    "cg_height",
    "gravity",
    "cornering_stiffness_front",
    "cornering_stiffness_rear",
    "longitudinal_friction_share",
    "slip_speed_min",
    "steering_ratio",
    "road_wheel_lock",
    "road_wheel_rate_max",
    "steering_time_constant",
    "steering_wheel_max",
    "brake_decel_max",
    "shift_time",
    "drag_coefficient",
    "rolling_resistance",
    "stop_speed",
    "speed_kp",
    "speed_ki",
    "substep",
    "n_substeps",
    "kinematic_blend_low",
    "kinematic_blend_high",
    "kinematic_time_constant",
    "speed_command_max",
    "mu_min",
    "mu_max",
    "speed_max",
    "yaw_rate_max",
    "integrator_max",
    "n_gears",
)
"""Names (fields or properties of :class:`VehicleParams`) of the packed scalars, in order."""
_index = PACKED_SCALARS.index
P_MASS = _index("mass")
P_LF = _index("l_f")
P_LR = _index("l_r")
P_WHEELBASE = _index("wheelbase")
P_IZ = _index("yaw_inertia")
P_CG_HEIGHT = _index("cg_height")
P_GRAVITY = _index("gravity")
P_CF = _index("cornering_stiffness_front")
P_CR = _index("cornering_stiffness_rear")
P_LONG_SHARE = _index("longitudinal_friction_share")
P_SLIP_SPEED_MIN = _index("slip_speed_min")
P_STEER_RATIO = _index("steering_ratio")
P_LOCK = _index("road_wheel_lock")
P_STEER_RATE = _index("road_wheel_rate_max")
P_STEER_TAU = _index("steering_time_constant")
P_STEER_WHEEL_MAX = _index("steering_wheel_max")
P_BRAKE = _index("brake_decel_max")
P_SHIFT_TIME = _index("shift_time")
P_DRAG = _index("drag_coefficient")
P_ROLL = _index("rolling_resistance")
P_STOP_SPEED = _index("stop_speed")
P_KP = _index("speed_kp")
P_KI = _index("speed_ki")
P_SUBSTEP = _index("substep")
P_N_SUBSTEPS = _index("n_substeps")
P_BLEND_LOW = _index("kinematic_blend_low")
P_BLEND_HIGH = _index("kinematic_blend_high")
P_KIN_TAU = _index("kinematic_time_constant")
P_SPEED_CMD_MAX = _index("speed_command_max")
P_MU_MIN = _index("mu_min")
P_MU_MAX = _index("mu_max")
P_SPEED_MAX = _index("speed_max")
P_YAW_RATE_MAX = _index("yaw_rate_max")
P_INTEGRATOR_MAX = _index("integrator_max")
P_N_GEARS = _index("n_gears")
P_TABLES = len(PACKED_SCALARS)
"""Start of the gear tables: drive limits, then upshift speeds, then downshift speeds."""
del _index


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


# --------------------------------------------------------------------------------------------
# Compiled implementation (numba, on the packed parameter array).
# --------------------------------------------------------------------------------------------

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
