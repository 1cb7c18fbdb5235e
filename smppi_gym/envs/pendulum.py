"""Torque-limited pendulum swing-up, the benchmark of the paper's section IV.

The physics are gymnasium's ``Pendulum-v1`` (semi-implicit Euler, dt = 0.05 s, g = 10, m = l = 1,
|theta_dot| <= 8, |u| <= 2). Gravity's torque reaches m g l / 2 = 5 N m, more than the motor's 2,
so a controller must pump energy over several swings before it can balance upright.

## Action space

| Num | Action | Min | Max | Unit |
|-----|--------|-----|-----|------|
| 0 | torque | -2.0 | 2.0 | N m |

A finite torque outside the range is clipped (as in ``Pendulum-v1``); a non-finite one raises
``ValueError``, a non-number (``None``, a string) ``TypeError``; both leave the state untouched.

## Observation space

| Num | Observation | Min | Max |
|-----|-------------|-----|-----|
| 0 | cos(theta) | -1 | 1 |
| 1 | sin(theta) | -1 | 1 |
| 2 | theta_dot (rad/s) | -8 | 8 |

theta = 0 is upright; the observation is float32.

## Rewards

``r = -(theta^2 + 0.1 theta_dot^2)`` on the state *before* the step, with theta wrapped to
[-pi, pi]: the paper's state cost with its sign flipped (no torque term).

## Starting state

Hanging down, theta = pi. The initial angular velocity is drawn uniformly from {-3, ..., 3} with
``self.np_random``, or pinned with ``reset(options={"theta_dot": v})``; ``"theta"`` pins the angle.
Both options must be finite real numbers (int, float, numpy number; not a bool or a string).

## Episode end

Never terminates; the registered id truncates at 1000 steps, long enough for a model learned
online to become good and for the controller to hold the pendulum up for the 300-step success test.

## Arguments

``gymnasium.make("smppi_gym/PendulumSwingUp-v0", render_mode="rgb_array", params=PendulumParams())``

``info["state"]`` is a fresh copy of [theta, theta_dot] (theta unwrapped, float64).
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces


@dataclass(frozen=True)
class PendulumParams:
    """Physical constants, with gymnasium's Pendulum-v1 values.

    Each must be a real number (``TypeError`` for a bool or a string) in its range of
    :data:`PARAM_RANGES`: ``dt``, ``mass``, ``length`` and ``max_speed`` in [1e-6, 1e6],
    ``gravity`` and ``max_torque`` in [0, 1e6]; ``ValueError`` naming the field and its range
    otherwise (NaN and infinities included). Values are stored as floats.
    """

    dt: float = 0.05  # s, one env step
    gravity: float = 10.0  # m/s^2
    mass: float = 1.0  # kg
    length: float = 1.0  # m
    max_speed: float = 8.0  # rad/s, |theta_dot| is clipped to this
    max_torque: float = 2.0  # N m

    def __post_init__(self) -> None:
        # mass, length and dt divide or scale the dynamics: 0, a negative or a non-finite value
        # gives NaN or nonsense at the first step. The ranges are wide but bounded so that every
        # term of a step stays finite in float64 and the spaces' bounds fit float32.
        for key, (low, high) in PARAM_RANGES.items():
            value = real_number(getattr(self, key), key)
            if not low <= value <= high:  # False for NaN too
                raise ValueError(
                    f"{key} must be in [{low:g}, {high:g}], got {getattr(self, key)!r}"
                )
            object.__setattr__(self, key, value)


# [low, high] per field: gravity and max_torque may be 0 (no gravity, no motor); the others
# must be > 0, so their lower bound is small but positive.
PARAM_RANGES = {
    "dt": (1e-6, 1e6),
    "gravity": (0.0, 1e6),
    "mass": (1e-6, 1e6),
    "length": (1e-6, 1e6),
    "max_speed": (1e-6, 1e6),
    "max_torque": (0.0, 1e6),
}


def real_number(value: Any, name: str) -> float:
    """``value`` as a float when it is a real number (int, float, numpy number), not a bool or a
    string; ``TypeError`` naming ``name`` otherwise."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {value!r} ({type(value).__name__})")
    return float(value)


def angle_normalize(theta: np.ndarray | torch.Tensor | float) -> Any:
    """Wrap an angle to [-pi, pi) (works on floats, numpy arrays and tensors)."""
    return ((theta + np.pi) % (2 * np.pi)) - np.pi


def pendulum_dynamics(
    state: torch.Tensor, torque: torch.Tensor, params: PendulumParams = PendulumParams()
) -> torch.Tensor:
    """One env step for a batch of pendulums: the torch twin of :meth:`PendulumSwingUpEnv.step`.

    Args:
        state: ``(..., 2)`` [theta, theta_dot].
        torque: ``(..., 1)`` or ``(...,)`` applied torque; clipped to the motor's range.

    Returns:
        ``(..., 2)`` next [theta, theta_dot].
    """
    if torque.shape[-1:] == (1,) and torque.dim() == state.dim():
        torque = torque[..., 0]
    # Few, fused ops (this runs T times per command): the constants are folded into ``alpha``.
    theta, theta_dot = state.unbind(-1)
    u = torque.clamp(-params.max_torque, params.max_torque)
    g, m, length, dt = params.gravity, params.mass, params.length, params.dt
    new_theta_dot = (
        torch.add(theta_dot, torch.sin(theta), alpha=3 * g / (2 * length) * dt)
        .add_(u, alpha=3.0 / (m * length**2) * dt)
        .clamp(-params.max_speed, params.max_speed)
    )
    new_theta = torch.add(theta, new_theta_dot, alpha=dt)
    return torch.stack((new_theta, new_theta_dot), dim=-1)


def pendulum_state_cost(state: torch.Tensor) -> torch.Tensor:
    """The paper's state cost ``theta^2 + 0.1 theta_dot^2`` (theta wrapped), shape ``(...,)``."""
    theta, theta_dot = state.unbind(-1)
    wrapped = (theta + np.pi).remainder_(2 * np.pi).sub_(np.pi)  # angle_normalize, fewer ops
    return torch.addcmul(wrapped * wrapped, theta_dot, theta_dot, value=0.1)


class PendulumSwingUpEnv(gym.Env[np.ndarray, np.ndarray]):
    """The pendulum swing-up env; see the module docstring for the tables."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}  # noqa: RUF012

    def __init__(
        self, render_mode: str | None = None, params: PendulumParams | None = None
    ) -> None:
        self.params = params if params is not None else PendulumParams()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, "
                f"got {render_mode!r}"
            )
        self.render_mode = render_mode
        p = self.params
        self.action_space = spaces.Box(-p.max_torque, p.max_torque, shape=(1,), dtype=np.float32)
        high = np.array([1.0, 1.0, p.max_speed], dtype=np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self.state = np.array([np.pi, 0.0])
        self.last_torque: float | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"theta", "theta_dot"}
        if unknown:
            raise ValueError(
                f"unknown reset option(s) {sorted(unknown)}; valid: ['theta', 'theta_dot']"
            )
        for key, value in options.items():
            if not np.isfinite(real_number(value, f"reset option {key!r}")):
                raise ValueError(f"reset option {key!r} must be finite, got {value!r}")
        theta = float(options.get("theta", np.pi))
        if "theta_dot" in options:
            theta_dot = float(options["theta_dot"])
        else:
            theta_dot = float(self.np_random.integers(-3, 4))
        self.state = np.array(
            [theta, np.clip(theta_dot, -self.params.max_speed, self.params.max_speed)]
        )
        self.last_torque = None
        return self._obs(), self._info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        raw = np.asarray(action)
        if raw.dtype.kind not in "iuf":
            raise TypeError(
                "action must be a number or an array of shape (1,) (torque in N m), "
                f"got {action!r}; the state was not changed"
            )
        a = raw.astype(np.float64).reshape(-1)
        if a.shape != (1,):
            raise ValueError(f"action must have shape (1,) (torque in N m), got {np.shape(action)}")
        if not np.isfinite(a[0]):
            raise ValueError(f"action must be finite, got {a[0]!r}; the state was not changed")
        p = self.params
        u = float(np.clip(a[0], -p.max_torque, p.max_torque))
        theta, theta_dot = self.state
        cost = angle_normalize(theta) ** 2 + 0.1 * theta_dot**2
        new_theta_dot = (
            theta_dot
            + (3 * p.gravity / (2 * p.length) * np.sin(theta) + 3.0 / (p.mass * p.length**2) * u)
            * p.dt
        )
        new_theta_dot = float(np.clip(new_theta_dot, -p.max_speed, p.max_speed))
        self.state = np.array([theta + new_theta_dot * p.dt, new_theta_dot])
        self.last_torque = u
        return self._obs(), -float(cost), False, False, self._info()

    def _obs(self) -> np.ndarray:
        theta, theta_dot = self.state
        return np.array([np.cos(theta), np.sin(theta), theta_dot], dtype=np.float32)

    def _info(self) -> dict[str, Any]:
        return {"state": self.state.copy()}

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        return render_pendulum(float(self.state[0]), self.last_torque, self.params.max_torque)


def render_pendulum(
    theta: float, torque: float | None, max_torque: float, size: int = 256
) -> np.ndarray:
    """Draw the pendulum as an ``(size, size, 3)`` uint8 image with numpy only (no display)."""
    img = np.full((size, size, 3), 255, dtype=np.uint8)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float64)
    c = size / 2
    scale = size * 0.4
    # Rod from the pivot to the tip: pixels within a half-width of the segment are painted.
    tip_x, tip_y = c + scale * np.sin(theta), c - scale * np.cos(theta)
    dx, dy = tip_x - c, tip_y - c
    t = np.clip(((xx - c) * dx + (yy - c) * dy) / (dx * dx + dy * dy), 0.0, 1.0)
    dist = np.hypot(xx - (c + t * dx), yy - (c + t * dy))
    img[dist < size * 0.035] = (204, 77, 77)
    img[np.hypot(xx - c, yy - c) < size * 0.03] = (0, 0, 0)
    if torque is not None and max_torque > 0:
        # A bar at the bottom shows the applied torque: right of centre is positive.
        width = int(abs(torque) / max_torque * (size / 2 - 4))
        y0 = size - 12
        x0, x1 = (int(c), int(c) + width) if torque >= 0 else (int(c) - width, int(c))
        img[y0 : y0 + 6, x0:x1] = (60, 120, 200)
    return img
