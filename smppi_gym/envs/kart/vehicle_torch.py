"""Batched torch twin of the kart plant, for MPC rollouts of K cars at once.

The same equations, substeps and discrete logic as :mod:`smppi_gym.envs.kart.vehicle` (see its
docstring for the model, the state layout and the input clipping), written as pure tensor maths:
no Python branch depends on tensor data (0/1 float factors from ``sign`` and ``heaviside`` and a
table lookup with ``take`` instead), no gymnasium. It is float32- and float64-capable and device
agnostic.

Hand fusion: inside a step the cars' states are held as rows of an ``(8, K)`` tensor, so every
op works on contiguous ``(K,)`` rows; the two axles are stacked into ``(2, K)`` tensors, so the
loads, the friction ellipse and the Fiala tyre cost one op each for both axles; products are
fused with ``addcmul``, blends with ``lerp``. Boolean masks and ``torch.where`` are avoided: on
CPU at large K they are several times slower than float ops. Everything that is constant over a
step (clipped commands, friction limits) or over a substep (gear, shift timer, drive limit) is
computed once there, not per RK4 stage. Optionally the substep is ``torch.compile``-d
(``compile=True``); that takes minutes on a small CPU box, so it is off by default.

On a small, busy CPU box prefer ``torch.set_num_threads(1)``: with 2 threads on a loaded 2-core
box a 1000-element ``sin`` once took 6 ms (threads waiting on each other) against 1 us with one.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from torch import Tensor

from smppi_gym.envs.kart.vehicle import (
    IGEAR,
    ITIMER,
    N_ACTION,
    N_CONTINUOUS,
    N_STATE,
    VehicleParams,
)

SubstepFn = Callable[..., tuple[Tensor, Tensor, Tensor]]


class VehicleTwin:
    """The kart plant for a batch of K cars in torch.

    Args:
        params: vehicle parameters (default :class:`VehicleParams`).
        device: torch device of the inputs, outputs and constants.
        dtype: ``torch.float32`` or ``torch.float64``.
        compile: ``torch.compile`` the step (long first call; same results up to rounding).

    Example::

        twin = VehicleTwin(device="cpu", dtype=torch.float32)
        states = twin.step(states, actions, mu)  # (K, 10), (K, 2), (K,) -> (K, 10)
    """

    def __init__(
        self,
        params: VehicleParams | None = None,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float32,
        compile: bool = False,
    ) -> None:
        self.params = p = params if params is not None else VehicleParams()
        self.device = torch.device(device)
        self.dtype = dtype

        def tensor(values: object) -> Tensor:
            return torch.tensor(values, dtype=dtype, device=self.device)

        self._tables = tensor(np.stack(p.gear_tables()))  # (3, n): drive, upshift, downshift
        # (8, 1) bounds of the continuous rows; X, Y and psi are unbounded.
        low, high = p.state_bounds()
        unbounded = np.full(3, np.inf)
        self._low = tensor(np.concatenate([-unbounded, low])).unsqueeze(1)
        self._high = tensor(np.concatenate([unbounded, high])).unsqueeze(1)
        wb = p.wheelbase
        # F_z = base + slope * a_cmd for (front, rear): the static split and the load transfer.
        self._load_base = tensor(
            [[p.mass * p.gravity * p.l_r / wb], [p.mass * p.gravity * p.l_f / wb]]
        )
        self._load_slope = tensor([[-p.mass * p.cg_height / wb], [p.mass * p.cg_height / wb]])
        self._stiffness_third = tensor(
            [[p.cornering_stiffness_front / 3.0], [p.cornering_stiffness_rear / 3.0]]
        )
        self._zero = tensor(0.0)
        self._one = tensor(1.0)
        self._shift_time = tensor(p.shift_time)
        self._rolling_g = tensor(p.rolling_resistance * p.gravity)
        # Compiling one substep (not the whole step) keeps the generated kernel small: the
        # whole 10-substep graph in float64 crashed gcc 12 and took minutes more to build.
        self._substep: SubstepFn = (
            torch.compile(self._substep_eager, dynamic=True) if compile else self._substep_eager
        )

    def step(self, states: Tensor, actions: Tensor, mu: Tensor | float) -> Tensor:
        """One control step (``n_substeps`` RK4 substeps) of K cars.

        Args:
            states: ``(K, 10)`` plant states (layout of :mod:`~smppi_gym.envs.kart.vehicle`).
            actions: ``(K, 2)`` ``[steering-wheel angle (rad), desired speed (m/s)]``.
            mu: ``(K,)`` road friction under each car, or one value for all, held over the step.

        Returns:
            The new states ``(K, 10)``, contiguous, in the twin's dtype and device. Inputs are
            clipped as in :func:`~smppi_gym.envs.kart.vehicle_reference.reference_step`.
        """
        if states.ndim != 2 or states.shape[1] != N_STATE:
            raise ValueError(f"states must be (K, {N_STATE}), got {tuple(states.shape)}")
        if actions.shape != (states.shape[0], N_ACTION):
            raise ValueError(f"actions must be (K, {N_ACTION}), got {tuple(actions.shape)}")
        k = states.shape[0]
        states = states.to(self.device, self.dtype)
        rows = states.t().contiguous()
        commands = actions.to(self.device, self.dtype).t().contiguous()
        mu_k = torch.as_tensor(mu, dtype=self.dtype, device=self.device).expand(k)
        x, gear, timer = self._step_rows(
            rows[:N_CONTINUOUS], rows[IGEAR], rows[ITIMER], commands[0], commands[1], mu_k
        )
        return torch.cat((x, gear.unsqueeze(0), timer.unsqueeze(0))).t().contiguous()

    def _step_rows(
        self, x: Tensor, gear: Tensor, timer: Tensor, steer: Tensor, v_des: Tensor, mu: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Step rows ``x (8, K)``, ``gear (K,)``, ``timer (K,)`` under ``(K,)`` commands and mu."""
        p = self.params
        x = self._clip(x)
        gear_index = torch.floor(gear + 0.5).clamp(1.0, float(p.n_gears)) - 1.0
        timer = timer.clamp(0.0, p.shift_time)
        delta_cmd = steer.clamp(-p.steering_wheel_max, p.steering_wheel_max) / p.steering_ratio
        v_des = v_des.clamp(0.0, p.speed_command_max)
        mu = mu.clamp(p.mu_min, p.mu_max)
        a_grip = mu * (p.gravity * p.longitudinal_friction_share)
        neg_brake = -torch.clamp(a_grip, max=p.brake_decel_max)
        mu_sq = mu * mu
        for _ in range(p.n_substeps):
            x, gear_index, timer = self._substep(
                x, gear_index, timer, delta_cmd, v_des, mu_sq, neg_brake, a_grip
            )
        return x, gear_index + 1.0, timer + 0.0  # + 0.0 turns the idle timers' -0.0 into 0.0

    def _substep_eager(
        self,
        x: Tensor,
        gear_index: Tensor,
        timer: Tensor,
        delta_cmd: Tensor,
        v_des: Tensor,
        mu_sq: Tensor,
        neg_brake: Tensor,
        a_grip: Tensor,
    ) -> tuple[Tensor, Tensor, Tensor]:
        """One RK4 substep of rows ``x (8, K)``, then the gearbox; all other inputs ``(K,)``."""
        h = self.params.substep
        # One lookup of the three gear tables serves the whole substep (the gear is held).
        drive, v_up, v_down = torch.index_select(self._tables, 1, gear_index.long()).unbind(0)
        # timer >= 0, so 1 - sign(timer) is 1 when no shift is under way, else 0.
        a_drive = torch.minimum(drive, a_grip) * (1.0 - torch.sign(timer))

        def derivative(y: Tensor) -> Tensor:
            return self._derivative(y, delta_cmd, v_des, mu_sq, neg_brake, a_drive)

        k1 = derivative(x)
        k2 = derivative(torch.add(x, k1, alpha=0.5 * h))
        k3 = derivative(torch.add(x, k2, alpha=0.5 * h))
        k4 = derivative(torch.add(x, k3, alpha=h))
        x = torch.add(x, torch.add(k1 + k4, k2 + k3, alpha=2.0), alpha=h / 6.0)
        x = self._clip(x)
        gear_index, timer = self._gearbox(gear_index, timer, x[3], v_up, v_down)
        return x, gear_index, timer

    def _clip(self, x: Tensor) -> Tensor:
        """Rows ``x (8, K)`` clipped to the state bounds (a broadcast ``clamp`` is far slower)."""
        return torch.maximum(torch.minimum(x, self._high), self._low)

    def _gearbox(
        self, gear_index: Tensor, timer: Tensor, v_x: Tensor, v_up: Tensor, v_down: Tensor
    ) -> tuple[Tensor, Tensor]:
        """The gearbox of :func:`~smppi_gym.envs.kart.vehicle_reference.gearbox_update`, batched."""
        h = self.params.substep
        timer = timer - h
        timer = timer * torch.heaviside(timer - 0.5 * h, self._one)  # snap below half a substep
        idle = 1.0 - torch.sign(timer)
        up = idle * torch.heaviside(v_x - v_up, self._zero)
        down = idle * torch.heaviside(v_down - v_x, self._zero)
        gear_index = gear_index + (up - down)
        timer = torch.lerp(timer, self._shift_time, up + down)
        return gear_index, timer

    def _derivative(
        self,
        x: Tensor,
        delta_cmd: Tensor,
        v_des: Tensor,
        mu_sq: Tensor,
        neg_brake: Tensor,
        a_drive: Tensor,
    ) -> Tensor:
        """Time derivative ``(8, K)`` of the continuous rows ``x (8, K)``."""
        p = self.params
        _, _, psi, v_x, v_y, r, delta, integrator = x.unbind(0)
        inv_mass = 1.0 / p.mass
        # Speed loop with the brakes faded at rest (stop_fade) and conditional integration.
        fade = torch.clamp(v_x * (1.0 / p.stop_speed), 0.0, 1.0)
        error = v_des - v_x
        a_raw = torch.add(error * p.speed_kp, integrator, alpha=p.speed_ki)
        a_cmd = torch.clamp(a_raw, min=neg_brake * fade, max=a_drive)
        # Conditional integration without a mask: with s = sign(a_raw - a_cmd), the rate
        # error - s relu(s error) is 0 when the clip holds against the error, else the error.
        clipped = torch.sign(a_raw - a_cmd)
        integrator_rate = torch.addcmul(error, clipped, torch.relu(clipped * error), value=-1.0)
        # Axles stacked (front, rear): loads, longitudinal forces, friction-ellipse capacity.
        long_share = a_cmd * (1.0 / p.gravity)
        f_z = self._load_slope * a_cmd + self._load_base
        f_x = f_z * long_share
        f_max = f_z * torch.sqrt(torch.addcmul(mu_sq, long_share, long_share, value=-1.0))
        sin_d, cos_d = torch.sin(delta), torch.cos(delta)
        v_yf = torch.add(v_y, r, alpha=p.l_f)
        lateral = torch.stack(
            (torch.addcmul(v_yf * cos_d, v_x, sin_d, value=-1.0), torch.add(v_y, r, alpha=-p.l_r))
        )
        longitudinal = torch.stack((torch.addcmul(v_x * cos_d, v_yf, sin_d), v_x))
        tan_alpha = lateral / longitudinal.clamp(min=p.slip_speed_min)
        # Fiala: f_max (1 - (1 - u)^3), u = min(C |tan a| / (3 f_max), 1), opposing the slip.
        u = torch.clamp(tan_alpha.abs() * self._stiffness_third / f_max, max=1.0)
        minus_f_y = torch.copysign(f_max * (1.0 - (1.0 - u) ** 3), tan_alpha)
        f_xf, f_xr = f_x.unbind(0)
        minus_f_yf, minus_f_yr = minus_f_y.unbind(0)

        front_lateral = torch.addcmul(f_xf * sin_d, minus_f_yf, cos_d, value=-1.0)
        front_longitudinal = torch.addcmul(f_xf * cos_d, minus_f_yf, sin_d) + f_xr
        a_res = fade * torch.addcmul(self._rolling_g, v_x, v_x, value=p.drag_coefficient * inv_mass)
        vx_dot_dyn = torch.addcmul(front_longitudinal * inv_mass - a_res, r, v_y)
        vy_dot_dyn = torch.addcmul((front_lateral - minus_f_yr) * inv_mass, r, v_x, value=-1.0)
        r_dot_dyn = torch.add(
            front_lateral * (p.l_f / p.yaw_inertia), minus_f_yr, alpha=p.l_r / p.yaw_inertia
        )

        r_kin = v_x * torch.tan(delta) * (1.0 / p.wheelbase)
        inv_tau = 1.0 / p.kinematic_time_constant
        vx_dot_kin = a_cmd - a_res
        vy_dot_kin = torch.add(r_kin * p.l_r, v_y, alpha=-1.0) * inv_tau
        r_dot_kin = (r_kin - r) * inv_tau

        span = p.kinematic_blend_high - p.kinematic_blend_low
        w = torch.clamp((v_x - p.kinematic_blend_low) * (1.0 / span), 0.0, 1.0)
        cos_psi, sin_psi = torch.cos(psi), torch.sin(psi)
        rate = p.road_wheel_rate_max
        return torch.stack(
            (
                torch.addcmul(v_x * cos_psi, v_y, sin_psi, value=-1.0),
                torch.addcmul(v_x * sin_psi, v_y, cos_psi),
                r,
                torch.lerp(vx_dot_kin, vx_dot_dyn, w),
                torch.lerp(vy_dot_kin, vy_dot_dyn, w),
                torch.lerp(r_dot_kin, r_dot_dyn, w),
                torch.clamp((delta_cmd - delta) * (1.0 / p.steering_time_constant), -rate, rate),
                integrator_rate,
            )
        )
