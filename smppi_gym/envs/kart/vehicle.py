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

- :func:`~smppi_gym.envs.kart.vehicle_reference.reference_step`: plain Python, readable, slow; the
  specification (:mod:`smppi_gym.envs.kart.vehicle_reference`, with the scalar building blocks).
- :func:`~smppi_gym.envs.kart.vehicle_numba.step` /
  :func:`~smppi_gym.envs.kart.vehicle_numba.step_batch`: the same equations compiled with numba
  (``cache=True``, fastmath off) on a packed ``float64`` parameter array
  (:meth:`VehicleParams.pack`); the scalar building blocks (tyre, loads, speed loop, servo, blend,
  gearbox) are the very functions the reference calls, compiled.
- :class:`smppi_gym.envs.kart.vehicle_torch.VehicleTwin`: batched torch, for MPC rollouts.

This module holds what they share: the state layout, :class:`VehicleParams` and the packed
parameter layout (:data:`PACKED_SCALARS`, the ``P_*`` indices).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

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
    """Parameters of the kart plant, a car like a 2016 Volvo XC90 (docs/kart_env.md).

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
    turning circle (``asin(L / 5.9 m)`` ~ 0.53 rad), not the 0.6 rad often quoted for the class."""
    road_wheel_rate_max: float = 1.0
    """rad/s at the road wheel (16 rad/s ~ 920 deg/s at the steering wheel). Estimate: a fast
    electric power-steering actuator."""
    steering_time_constant: float = 0.05
    """s, first-order lag of the steering servo before its rate limit. Estimate."""
    # --- powertrain and brakes ---
    brake_decel_max: float = 9.0
    """m/s^2, brake limit before the friction limit. Estimate."""
    drive_accel_max: tuple[float, ...] = (4.0, 3.4, 2.7, 2.0, 1.5, 1.1)
    """m/s^2 per gear 1..6: the drive limit (engine torque x overall ratio / (m r_wheel), capped
    at a 4 m/s^2 traction limit). Estimate, decreasing with the gear."""
    upshift_speeds: tuple[float, ...] = (3.5, 7.0, 10.5, 15.0, 20.0)
    """m/s; above entry k, gear k+1 shifts up to k+2. Estimate, placed so that laps at
    40-60 km/h shift between gears 2 and 5."""
    downshift_speeds: tuple[float, ...] = (2.0, 5.0, 8.0, 12.0, 16.5)
    """m/s; below entry k, gear k+2 shifts down to k+1. Each lies below the matching upshift
    speed (hysteresis)."""
    shift_time: float = 0.3
    """s, drive-torque interruption on each shift (brakes unaffected). Estimate."""
    drag_coefficient: float = 0.4
    """N/(m/s)^2, aero drag ``F = c v_x^2``. Estimate (~1/2 rho c_d A)."""
    rolling_resistance: float = 0.012
    """Rolling-resistance coefficient (force / weight). Typical passenger-car tyre on asphalt."""
    stop_speed: float = 0.2
    """m/s; brakes and rolling resistance fade linearly to zero below it, so they cannot push
    the car backwards. Modelling choice."""
    # --- speed loop ---
    speed_kp: float = 4.0
    """1/s, proportional gain of the PI speed loop (acceleration per speed error). Tuned
    so that the loop's lag does not make a braking car understeer off a sharp corner."""
    speed_ki: float = 0.5
    """1/s^2, integral gain, tuned with ``speed_kp``."""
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
        refused (see :func:`smppi_gym.models.vehicle_mlp_files.load_model`)."""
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
