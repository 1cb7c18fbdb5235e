"""TOML presets: env scenarios (``envs/*.toml``) and agents (``agents/*.toml``).

An agent preset holds tables keyed by env id plus a ``default`` table; the table for an env is
the ``default`` table updated by the env's own (sub-tables merged key by key). An env preset names
an env id, its kwargs, the episodes (seeds and reset options) and the step budget.

An agent table may carry ``env_kwargs``: its interface to the env (an RL policy's observation mode
and action normalisation, e.g. the kart's ``observation = "track"``). The env an agent runs on is
built with the env preset's ``kwargs`` plus these (:func:`merge_env_kwargs`); a key set by both
with different values raises ``ValueError``, so an agent never silently runs another scenario.

Run from a checkout, the CLI reads the repository's ``envs/`` and ``agents/`` folders; installed
from a wheel, where they are absent, it falls back to :data:`BUILTIN_AGENT_PRESETS` and
:data:`BUILTIN_ENV_PRESETS`, which hold the same values (a test keeps the two in step).
"""

from __future__ import annotations

import copy
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on 3.10 only
    import tomli as tomllib

REPO_ROOT = Path(__file__).resolve().parent.parent
PENDULUM_ID = "smppi_gym/PendulumSwingUp-v0"
KART_ID = "smppi_gym/KartTrack-v0"

# The authors' pendulum settings: K = 1000, T = 15, lambda = 10, gamma = 0.1, Sigma = 1, 1 % of
# samples around zero. SMPPI's per-step values (Sigma = 1, derivative bound 8, no dt) are
# rescaled to dt = 0.05 s: the bound becomes 8 / 0.05 = 160 N m/s and Sigma 1 / 0.05^2 = 400.
_MPPI_PENDULUM: dict[str, Any] = {
    "num_samples": 1000,
    "horizon": 15,
    "temperature": 10.0,
    "noise_sigma": 1.0,
    "action_low": -2.0,
    "action_high": 2.0,
    "control_cost_weight": 0.1,
    "zero_mean_fraction": 0.01,
}
_SMPPI_PENDULUM: dict[str, Any] = {
    "num_samples": 1000,
    "horizon": 15,
    "temperature": 10.0,
    "noise_sigma": 400.0,
    "derivative_low": -160.0,
    "derivative_high": 160.0,
    "action_low": -2.0,
    "action_high": 2.0,
    "dt": 0.05,
    "control_cost_weight": 0.1,
    "omega": 1.0,
    "integration": "cumulative",
    "zero_mean_fraction": 0.01,
}


# KartTrack (paper section V-C): K = 10000, T = 40 (4 s at 10 Hz), lambda = 15, MPPI Sigma =
# diag(4.0, 3.0) on [steering-wheel angle rad, desired speed m/s], SMPPI Sigma = diag(0.7, 0.4)
# on the derivatives and omega = diag(0.8, 0.8) are the paper's. Ours: the action bounds (the
# env's action box, VehicleParams.action_low/high: steering +-8 rad, v_des 0..speed_command_max
# = 30 m/s; the factory checks them against the env), gamma = 0 (tied to lambda it pulled
# MPPI's desired speed to zero on a prototype), the prior mean / initial action [0, v_ref]
# (v_ref = 40 km/h), 1 % zero-mean samples (the authors' pendulum practice), the SMPPI reading:
# Sigma per control step (the authors' code has no dt), i.e. diag(0.7, 0.4) / 0.1^2 = diag(70,
# 40) per s^2 at dt = 0.1, integrated cumulatively (the offset reading explored too little on
# the prototype), derivative bounds of about 3.5 sigma ([30, 20] per s: 3 rad and 2 m/s per
# step), and omega [0.8, 0.8] for MPPI + action cost (the paper gives that method no kart value).
KART_V_REF = 40.0 / 3.6
_KART_ACTION_BOUNDS: dict[str, Any] = {"action_low": [-8.0, 0.0], "action_high": [8.0, 30.0]}
_MPPI_KART: dict[str, Any] = {
    "num_samples": 10000,
    "horizon": 40,
    "temperature": 15.0,
    "noise_sigma": [4.0, 3.0],
    **_KART_ACTION_BOUNDS,
    "control_cost_weight": 0.0,
    "prior_mean": [0.0, KART_V_REF],
    "zero_mean_fraction": 0.01,
}
_SMPPI_KART: dict[str, Any] = {
    "num_samples": 10000,
    "horizon": 40,
    "temperature": 15.0,
    "noise_sigma": [70.0, 40.0],
    "derivative_low": [-30.0, -20.0],
    "derivative_high": [30.0, 20.0],
    **_KART_ACTION_BOUNDS,
    "dt": 0.1,
    "control_cost_weight": 0.0,
    "omega": [0.8, 0.8],
    "integration": "cumulative",
    "zero_mean_fraction": 0.01,
    "initial_action": [0.0, KART_V_REF],
}


def _agent(
    controller: str, label: str, config: dict[str, Any], kart: dict[str, Any]
) -> dict[str, Any]:
    return {
        "default": {
            "controller": controller,
            "label": label,
            "model": "online_mlp",
            "config": config,
        },
        KART_ID: {"model": "learned", "config": kart},
    }


BUILTIN_AGENT_PRESETS: dict[str, dict[str, Any]] = {
    "mppi": _agent(
        "mppi",
        "MPPI",
        dict(_MPPI_PENDULUM, update_law="plain"),
        dict(_MPPI_KART, update_law="plain"),
    ),
    "mppi_action_cost": _agent(
        "mppi",
        "MPPI + action cost",
        dict(_MPPI_PENDULUM, action_diff_weight=1.0),
        dict(_MPPI_KART, action_diff_weight=[0.8, 0.8]),
    ),
    "mppi_sgf_noise": _agent(
        "mppi",
        "MPPI + SGF(eps)",
        dict(_MPPI_PENDULUM, update_law="sgf_noise"),
        dict(_MPPI_KART, update_law="sgf_noise"),
    ),
    "mppi_sgf_control": _agent(
        "mppi",
        "MPPI + SGF(U)",
        dict(_MPPI_PENDULUM, update_law="sgf_control"),
        dict(_MPPI_KART, update_law="sgf_control"),
    ),
    "smppi": _agent("smppi", "SMPPI", dict(_SMPPI_PENDULUM), dict(_SMPPI_KART)),
    "smppi_no_omega": _agent(
        "smppi",
        "SMPPI w/o Omega",
        dict(_SMPPI_PENDULUM, omega=0.0),
        dict(_SMPPI_KART, omega=[0.0, 0.0]),
    ),
    "smppi_offset": _agent(
        "smppi",
        "SMPPI (offset reading)",
        dict(_SMPPI_PENDULUM, integration="offset"),
        dict(_SMPPI_KART, integration="offset"),
    ),
    "smppi_last_action": _agent(
        "smppi",
        "SMPPI + a_{-1} in Omega",
        dict(_SMPPI_PENDULUM, include_last_action=True),
        dict(_SMPPI_KART, include_last_action=True),
    ),
}

# Reinforcement-learning agents (stable-baselines3), kept apart from the MPC presets above so code
# that builds every MPC preset keeps working. ``policy`` names a shipped file in
# ``smppi_gym/policies`` (without suffix) or a path; ``hyperparams`` go to the SB3 constructor;
# ``training`` configures ``smppi-gym train-rl`` (see :class:`smppi_gym.rl.TrainingConfig`).
# SAC follows rl-baselines3-zoo's Pendulum-v1 settings (learning_rate 1e-3, otherwise SB3's
# defaults) with a 64x64 network so the shipped policy stays small.
_SAC_DEFAULT: dict[str, Any] = {
    "kind": "sb3",
    "algo": "sac",
    "label": "SAC",
    "hyperparams": {"learning_rate": 1e-3, "policy_kwargs": {"net_arch": [64, 64]}},
    "training": {"timesteps": 20000, "eval_freq": 2500, "eval_episodes": 3},
}
_PENDULUM_RL_TRAINING: dict[str, Any] = {
    "episode_steps": 200,
    "reset_ranges": {"theta": [-3.141592653589793, 3.141592653589793], "theta_dot": [-1.0, 1.0]},
}
# KartTrack SAC: track-relative observation, normalised actions (the agent's env_kwargs); trained
# on 1000-step episodes from a random s and speed that end on leaving the track (training only).
_SAC_KART: dict[str, Any] = {
    "policy": "kart_track_sac",
    "env_kwargs": {"scenario": "validation", "observation": "track", "normalize_actions": True},
    "hyperparams": {
        "learning_rate": 1e-3,
        "learning_starts": 1000,
        "buffer_size": 100000,
        "policy_kwargs": {"net_arch": [128, 128]},
    },
    "training": {
        "timesteps": 50000,
        "eval_freq": 5000,
        "eval_episodes": 1,
        "final_eval_episodes": 1,
        "episode_steps": 1000,
        "reset_ranges": {"s": [0.0, 1016.0], "speed": [0.0, 8.0], "lateral": [-1.0, 1.0]},
        "env_kwargs": {"off_track": "terminate"},
    },
}
BUILTIN_RL_PRESETS: dict[str, dict[str, Any]] = {
    "sac": {
        "default": _SAC_DEFAULT,
        PENDULUM_ID: {
            "policy": "pendulum_swingup_sac",
            "training": dict(_PENDULUM_RL_TRAINING, timesteps=20000),
        },
        KART_ID: _SAC_KART,
    },
    "td3": {
        "default": {
            "kind": "sb3",
            "algo": "td3",
            "label": "TD3",
            "hyperparams": {
                "learning_rate": 1e-3,
                "gamma": 0.98,
                "buffer_size": 200000,
                "learning_starts": 10000,
                "action_noise_std": 0.1,
                "policy_kwargs": {"net_arch": [64, 64]},
            },
            "training": {"timesteps": 20000, "eval_freq": 2500, "eval_episodes": 3},
        },
        PENDULUM_ID: {"training": dict(_PENDULUM_RL_TRAINING)},
    },
    "ppo": {
        "default": {
            "kind": "sb3",
            "algo": "ppo",
            "label": "PPO",
            "hyperparams": {
                "n_steps": 1024,
                "gae_lambda": 0.95,
                "gamma": 0.9,
                "n_epochs": 10,
                "ent_coef": 0.0,
                "learning_rate": 1e-3,
                "clip_range": 0.2,
                "use_sde": True,
                "sde_sample_freq": 4,
                "policy_kwargs": {"net_arch": [64, 64]},
            },
            "training": {"timesteps": 100000, "n_envs": 4, "eval_freq": 10000, "eval_episodes": 3},
        },
        PENDULUM_ID: {"training": dict(_PENDULUM_RL_TRAINING)},
    },
}

# KartTrack agents (``kind = "reference_driver"``): the reference driver of
# :mod:`smppi_gym.agents.reference_driver`, friction-aware or blind, at 40 km/h.
BUILTIN_KART_PRESETS: dict[str, dict[str, Any]] = {
    "reference_driver": {
        "default": {
            "kind": "reference_driver",
            "label": "reference driver",
            "friction_aware": True,
            "v_max": 40.0 / 3.6,
        }
    },
    "reference_driver_blind": {
        "default": {
            "kind": "reference_driver",
            "label": "reference driver (blind)",
            "friction_aware": False,
            "v_max": 40.0 / 3.6,
        }
    },
}

BUILTIN_ENV_PRESETS: dict[str, dict[str, Any]] = {
    "pendulum_swingup": {
        "env_id": PENDULUM_ID,
        "kwargs": {},
        "steps": 1000,
        "seeds": [0, 1, 2],
        "tuning_seeds": [100],
        "reset_options": [{"theta_dot": float(v)} for v in range(-3, 4)],
    },
    # The README's short comparison (MPPI, SMPPI, SAC): 3 initial velocities, 1 seed, 1000 steps.
    "pendulum_compare": {
        "env_id": PENDULUM_ID,
        "kwargs": {},
        "steps": 1000,
        "seeds": [0],
        "tuning_seeds": [],
        "reset_options": [{"theta_dot": v} for v in (-2.0, 0.0, 2.0)],
    },
    # KartTrack, validation friction, 3 laps, the paper's off-track rule, 5000 steps.
    "kart_validation": {
        "env_id": KART_ID,
        "kwargs": {"scenario": "validation", "n_laps": 3},
        "steps": 5000,
        "seeds": [0],
        "tuning_seeds": [],
        "reset_options": [{}],
    },
    # A short KartTrack run for the MPC agents: 1 lap, 1100 steps (110 s; the reference driver
    # laps in ~99 s), validation friction.
    "kart_mpc_short": {
        "env_id": KART_ID,
        "kwargs": {"scenario": "validation", "n_laps": 1},
        "steps": 1100,
        "seeds": [0],
        "tuning_seeds": [],
        "reset_options": [{}],
    },
    # A tiny KartTrack run for tests: 150 steps, truncated before a lap.
    "kart_tiny": {
        "env_id": KART_ID,
        "kwargs": {"scenario": "validation", "n_laps": 1},
        "steps": 150,
        "seeds": [0],
        "tuning_seeds": [],
        "reset_options": [{}],
    },
}

AGENT_TABLE_KEYS = ("controller", "label", "model", "config", "training", "cost", "env_kwargs")
RL_TABLE_KEYS = ("kind", "algo", "label", "policy", "hyperparams", "training", "env_kwargs")
PYTHON_TABLE_KEYS = ("kind", "label", "entry_point", "kwargs", "env_kwargs")
REFERENCE_DRIVER_TABLE_KEYS = ("kind", "label", "friction_aware", "v_max", "kwargs", "env_kwargs")
AGENT_KINDS = ("mpc", "sb3", "python", "reference_driver")
ENV_PRESET_KEYS = ("env_id", "kwargs", "steps", "seeds", "tuning_seeds", "reset_options")


def _check_keys(table: Mapping[str, Any], valid: tuple[str, ...], source: str) -> None:
    unknown = sorted(set(table) - set(valid))
    if unknown:
        raise ValueError(f"{source}: unknown key(s) {unknown}; valid keys: {list(valid)}")


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file, naming the file in any parse error."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"{path}: invalid TOML: {err}") from err


def _merge(base: dict[str, Any], update: Mapping[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for key, value in update.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def resolve_agent_table(preset: Mapping[str, Any], env_id: str, source: str) -> dict[str, Any]:
    """The agent's settings for ``env_id``: ``default`` updated by the env's table."""
    if "default" not in preset:
        raise ValueError(f"{source}: an agent preset needs a [default] table")
    table = _merge(dict(preset["default"]), preset.get(env_id, {}))
    kind = agent_kind(table, f"{source} [{env_id}]")
    if kind == "sb3":
        _check_keys(table, RL_TABLE_KEYS, f"{source} [{env_id}]")
        if "algo" not in table:
            raise ValueError(f"{source} [{env_id}]: missing key 'algo' (one of sac, td3, ppo)")
        return table
    if kind == "reference_driver":
        _check_keys(table, REFERENCE_DRIVER_TABLE_KEYS, f"{source} [{env_id}]")
        return table
    if kind == "python":
        _check_keys(table, PYTHON_TABLE_KEYS, f"{source} [{env_id}]")
        if "entry_point" not in table:
            raise ValueError(f"{source} [{env_id}]: missing key 'entry_point' ('module:function')")
        return table
    _check_keys(table, AGENT_TABLE_KEYS, f"{source} [{env_id}]")
    if "controller" not in table:
        raise ValueError(
            f"{source} [{env_id}]: missing key 'controller' (one of ['mppi', 'smppi'])"
        )
    return table


def agent_kind(table: Mapping[str, Any], source: str = "agent preset") -> str:
    """``"mpc"`` (a ``controller`` key), ``"sb3"`` (``kind = "sb3"`` or an ``algo`` key),
    ``"python"`` (``kind = "python"`` with an ``entry_point``) or ``"reference_driver"`` (the
    KartTrack driver of :mod:`smppi_gym.agents.reference_driver`)."""
    kind = table.get("kind")
    if kind is None:
        return "sb3" if "algo" in table and "controller" not in table else "mpc"
    if kind not in AGENT_KINDS:
        raise ValueError(f"{source}: kind must be one of {list(AGENT_KINDS)}, got {kind!r}")
    if kind == "mpc":
        raise ValueError(f"{source}: MPC presets name their 'controller' instead of a kind")
    return str(kind)


def merge_env_kwargs(
    env_kwargs: Mapping[str, Any],
    agent_env_kwargs: Mapping[str, Any],
    *,
    agent: str = "agent",
    source: str = "env preset",
) -> dict[str, Any]:
    """The kwargs an agent's env is built with: the env preset's ``kwargs`` plus the agent
    preset's ``env_kwargs`` (its interface to the env, e.g. the kart's ``observation = "track"``
    and ``normalize_actions = true`` for an RL policy).

    The two are combined key by key; a key set by both must have the same value, otherwise this
    raises ``ValueError`` naming the key, the agent and both values (an agent never silently
    drives another env than the preset's).
    """
    out = dict(env_kwargs)
    for key, value in agent_env_kwargs.items():
        if key in out and out[key] != value:
            raise ValueError(
                f"agent {agent!r} needs env kwarg {key}={value!r} but {source} sets "
                f"{key}={out[key]!r}; make them agree (or drop one)"
            )
        out[key] = copy.deepcopy(value)
    return out


@dataclass(frozen=True)
class EnvPreset:
    """An env scenario: which env, how it is built, and which episodes to run."""

    name: str
    env_id: str
    kwargs: dict[str, Any]
    steps: int
    seeds: tuple[int, ...]
    tuning_seeds: tuple[int, ...]
    reset_options: tuple[dict[str, Any], ...]

    @classmethod
    def from_dict(cls, name: str, table: Mapping[str, Any], source: str) -> EnvPreset:
        _check_keys(table, ENV_PRESET_KEYS, source)
        if "env_id" not in table:
            raise ValueError(f"{source}: missing key 'env_id'")
        steps = int(table.get("steps", 1000))
        if steps <= 0:
            raise ValueError(f"{source}: steps must be a positive integer, got {steps}")
        return cls(
            name=name,
            env_id=str(table["env_id"]),
            kwargs=dict(table.get("kwargs", {})),
            steps=steps,
            seeds=tuple(int(s) for s in table.get("seeds", [0])),
            tuning_seeds=tuple(int(s) for s in table.get("tuning_seeds", [])),
            reset_options=tuple(dict(o) for o in table.get("reset_options", [{}])),
        )


def find_preset_dir(kind: str) -> Path | None:
    """The repository's ``envs/`` or ``agents/`` folder, if running from a checkout."""
    folder = REPO_ROOT / kind
    return folder if folder.is_dir() and (REPO_ROOT / "pyproject.toml").is_file() else None


def load_agent_preset(name_or_path: str, env_id: str) -> tuple[str, dict[str, Any]]:
    """An agent's name and resolved table, from a path, the checkout's ``agents/``, or built-ins."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.is_file():
        return path.stem, resolve_agent_table(load_toml(path), env_id, str(path))
    folder = find_preset_dir("agents")
    if folder is not None and (folder / f"{name_or_path}.toml").is_file():
        file = folder / f"{name_or_path}.toml"
        return name_or_path, resolve_agent_table(load_toml(file), env_id, str(file))
    builtins = {**BUILTIN_AGENT_PRESETS, **BUILTIN_RL_PRESETS, **BUILTIN_KART_PRESETS}
    if name_or_path in builtins:
        return name_or_path, resolve_agent_table(
            builtins[name_or_path], env_id, f"built-in agent {name_or_path!r}"
        )
    raise ValueError(
        f"unknown agent preset {name_or_path!r}; valid: {sorted(builtins)} or a .toml path"
    )


def load_env_preset(name_or_path: str) -> EnvPreset:
    """An env scenario from a path, the checkout's ``envs/``, or built-ins."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.is_file():
        return EnvPreset.from_dict(path.stem, load_toml(path), str(path))
    folder = find_preset_dir("envs")
    if folder is not None and (folder / f"{name_or_path}.toml").is_file():
        file = folder / f"{name_or_path}.toml"
        return EnvPreset.from_dict(name_or_path, load_toml(file), str(file))
    if name_or_path in BUILTIN_ENV_PRESETS:
        return EnvPreset.from_dict(
            name_or_path, BUILTIN_ENV_PRESETS[name_or_path], f"built-in env {name_or_path!r}"
        )
    raise ValueError(
        f"unknown env preset {name_or_path!r}; valid: {sorted(BUILTIN_ENV_PRESETS)} or a .toml path"
    )
