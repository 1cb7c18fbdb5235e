"""Train stable-baselines3 agents on the package's envs (``smppi-gym train-rl``).

The agent preset (``agents/sac.toml``, ...) gives the SB3 constructor's ``hyperparams`` and a
``training`` table (:class:`TrainingConfig`). Training saves the **policy only**
(``policy.save``: weights and constructor arguments, no optimizer state) plus a JSON metadata
file: env id and kwargs, algo, timesteps, seed, hyperparams, the spaces, the evaluation score and
the training wall time. :meth:`smppi_gym.agents.sb3.SB3Agent.load` reads both.

Evaluation always runs the env as registered (its own episode length and start distribution),
with the deterministic policy, through :func:`smppi_gym.evaluation.run_episode` — exactly the
path the comparison runner takes.
"""

from __future__ import annotations

import copy
import json
import os
import time
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from smppi_gym.agents.sb3 import (
    METADATA_FORMAT,
    POLICY_CLASSES,
    SB3Agent,
    algo_class,
    metadata_path,
    space_summary,
)
from smppi_gym.control.config import config_from_dict
from smppi_gym.evaluation import run_episode
from smppi_gym.weight_files import HASH_KEY, file_sha256

EVAL_SEED = 10_000
FINAL_EVAL_SEED = 20_000


@dataclass(frozen=True)
class TrainingConfig:
    """How ``train-rl`` trains (the ``training`` table of an SB3 agent preset).

    Attributes:
        timesteps: environment steps to train for.
        eval_freq: evaluate every this many steps (0: only at the end).
        eval_episodes: episodes per periodic evaluation (seeds ``EVAL_SEED + i``).
        final_eval_episodes: episodes of the final evaluation of the saved policy, on seeds
            disjoint from the periodic ones (the reported score).
        episode_steps: a training-only ``TimeLimit`` (None: the env's own); short episodes
            are more sample-efficient for a pendulum.
        reset_ranges: training-only reset options drawn uniformly per episode,
            e.g. ``{"theta": [-pi, pi]}`` (None: the env's own start distribution).
        n_envs: parallel training envs (a ``DummyVecEnv``; PPO likes 4).
        normalize_actions: train on actions rescaled to [-1, 1] (SB3's advice); the agent maps
            them back onto the env's box.
        keep_best: save the policy of the best periodic evaluation rather than the last one.
        env_kwargs: training-only env kwargs laid over the evaluation env's (e.g. the kart's
            ``off_track = "terminate"``, so that leaving the track ends the training episode);
            they may not change the observation or action space. Evaluation and the saved
            metadata's ``env_kwargs`` use the env without them.
        wrapper: ``"module:attribute"`` of a ``gymnasium.Wrapper`` laid over each training env
            right after ``gymnasium.make`` (training only), e.g. the kart's random per-corner
            friction (:class:`smppi_gym.suites.kart_friction.RandomCornerFriction`);
            ``wrapper_kwargs`` are its keyword arguments.
        eval_env_kwargs: env kwargs laid over the env's for the evaluations during training (the
            policy kept and its reported score), e.g. a friction other than a held-out one; they
            may not change the observation or action space and are not part of the metadata's
            ``env_kwargs`` (the policy's interface).
    """

    timesteps: int = 20000
    eval_freq: int = 2500
    eval_episodes: int = 3
    final_eval_episodes: int = 5
    episode_steps: int | None = None
    reset_ranges: dict[str, tuple[float, float]] | None = None
    n_envs: int = 1
    normalize_actions: bool = True
    keep_best: bool = True
    env_kwargs: dict[str, Any] | None = None
    wrapper: str | None = None
    wrapper_kwargs: dict[str, Any] | None = None
    eval_env_kwargs: dict[str, Any] | None = None


def load_wrapper(target: str) -> Any:
    """The wrapper class named by ``"module:attribute"`` (``ValueError`` naming the field)."""
    import importlib

    module, _, attr = target.partition(":")
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError, ValueError) as err:
        raise ValueError(
            f"training.wrapper must be 'module:attribute' of an importable wrapper, got "
            f"{target!r} ({err})"
        ) from err


class RandomResetOptions(gym.Wrapper):
    """Reset with options drawn uniformly from ``ranges`` (``{"name": (low, high)}``)."""

    def __init__(self, env: gym.Env, ranges: dict[str, tuple[float, float]]) -> None:
        super().__init__(env)
        self.ranges = {k: (float(v[0]), float(v[1])) for k, v in ranges.items()}
        self._rng = np.random.default_rng()

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        drawn = {k: float(self._rng.uniform(lo, hi)) for k, (lo, hi) in self.ranges.items()}
        return self.env.reset(seed=seed, options={**drawn, **(options or {})})


@dataclass
class TrainResult:
    policy_path: Path
    metadata: dict[str, Any]
    agent: SB3Agent = field(repr=False)


def make_training_env(
    env_id: str, env_kwargs: dict[str, Any], cfg: TrainingConfig, seed: int
) -> gym.Env:
    """The env as training sees it: optional TimeLimit, random resets, [-1, 1] actions."""
    from stable_baselines3.common.monitor import Monitor

    kwargs = {**env_kwargs, **(cfg.env_kwargs or {})}
    if cfg.episode_steps is not None:
        kwargs["max_episode_steps"] = int(cfg.episode_steps)
    env = gym.make(env_id, **kwargs)
    if cfg.wrapper:
        env = load_wrapper(cfg.wrapper)(env, **(cfg.wrapper_kwargs or {}))
    if cfg.reset_ranges:
        env = RandomResetOptions(env, dict(cfg.reset_ranges))
    if cfg.normalize_actions:
        env = gym.wrappers.RescaleAction(env, np.float32(-1.0), np.float32(1.0))
    env = Monitor(env)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    return env


def evaluate_agent(
    agent: SB3Agent,
    env_id: str,
    env_kwargs: dict[str, Any],
    episodes: int,
    seed: int,
    max_steps: int | None = None,
) -> dict[str, Any]:
    """Mean and std of the episode return on the env as registered, seeds ``seed + i``."""
    env = gym.make(env_id, **env_kwargs)
    returns = []
    try:
        for i in range(episodes):
            rec = run_episode(env, agent, seed=seed + i, max_steps=max_steps)
            returns.append(-float(rec.costs.sum()))
    finally:
        env.close()
    return {
        "mean_reward": float(np.mean(returns)),
        "std_reward": float(np.std(returns)),
        "returns": returns,
        "seeds": [seed + i for i in range(episodes)],
    }


def _check_same_spaces(
    env_id: str, kwargs: dict[str, Any], obs_space: gym.Space[Any], act_space: gym.Space[Any]
) -> None:
    """``ValueError`` if the env built with ``kwargs`` has other spaces than the policy's."""
    probe = gym.make(env_id, **kwargs)
    same = probe.observation_space == obs_space and probe.action_space == act_space
    probe.close()
    if not same:
        raise ValueError(
            f"training env kwargs {kwargs} change the observation or action space of {env_id}; "
            "put observation and action settings in the agent's env_kwargs"
        )


def _build_hyperparams(hp: dict[str, Any], action_dim: int) -> dict[str, Any]:
    hp = copy.deepcopy(hp)
    std = hp.pop("action_noise_std", None)
    if std is not None:
        from stable_baselines3.common.noise import NormalActionNoise

        hp["action_noise"] = NormalActionNoise(
            np.zeros(action_dim), float(std) * np.ones(action_dim)
        )
    return hp


def train(
    env_id: str,
    algo: str,
    *,
    hyperparams: dict[str, Any] | None = None,
    training: TrainingConfig | dict[str, Any] | None = None,
    env_kwargs: dict[str, Any] | None = None,
    seed: int = 0,
    out: str | Path = "runs/rl/policy.pt",
    progress: bool = True,
    verbose: bool = True,
) -> TrainResult:
    """Train ``algo`` on ``env_id`` and write ``out`` (policy) and ``out`` with ``.json``."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    cfg = (
        training
        if isinstance(training, TrainingConfig)
        else config_from_dict(TrainingConfig, dict(training or {}), source="training")
    )
    if cfg.timesteps <= 0:
        raise ValueError(f"training.timesteps must be positive, got {cfg.timesteps}")
    env_kwargs = dict(env_kwargs or {})
    out = Path(out) if Path(out).suffix == ".pt" else Path(out).with_suffix(".pt")
    obs_space, act_space = _training_spaces(env_id, env_kwargs, cfg)
    vec = DummyVecEnv(
        [partial(make_training_env, env_id, env_kwargs, cfg, seed + i) for i in range(cfg.n_envs)]
    )
    hp = _build_hyperparams(dict(hyperparams or {}), int(np.prod(act_space.shape)))
    policy_name = hp.pop("policy", "MlpPolicy")
    model = algo_class(algo)(policy_name, vec, seed=seed, verbose=0, device="cpu", **hp)
    agent = SB3Agent.from_model(model, env_action_space=act_space, name=f"{algo}")
    eval_kwargs = {**env_kwargs, **(cfg.eval_env_kwargs or {})}
    selection = _Selection(agent, model, env_id, eval_kwargs, cfg, verbose)
    start = time.perf_counter()
    model.learn(total_timesteps=cfg.timesteps, callback=selection.callback(), progress_bar=progress)
    wall = time.perf_counter() - start
    selection.evaluate(int(model.num_timesteps))
    if cfg.keep_best and selection.best_state is not None:
        model.policy.load_state_dict(selection.best_state)
    final = evaluate_agent(agent, env_id, eval_kwargs, cfg.final_eval_episodes, FINAL_EVAL_SEED)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    model.policy.save(str(tmp))
    os.replace(tmp, out)
    metadata = {
        "format": METADATA_FORMAT,
        "env_id": env_id,
        "env_kwargs": env_kwargs,
        "algo": algo,
        "policy_class": POLICY_CLASSES[algo],
        HASH_KEY: file_sha256(out),
        "timesteps": int(model.num_timesteps),
        "seed": seed,
        "hyperparams": {k: v for k, v in (hyperparams or {}).items()},
        "training": asdict(cfg),
        "normalize_actions": cfg.normalize_actions,
        "observation_space": space_summary(obs_space),
        "action_space": space_summary(act_space),
        "eval": {
            **{k: final[k] for k in ("mean_reward", "std_reward", "returns", "seeds")},
            "env_kwargs": eval_kwargs,
            "note": "env as registered, deterministic policy, seeds disjoint from selection",
        },
        "selected_at_timesteps": selection.best_step if cfg.keep_best else int(model.num_timesteps),
        "eval_history": selection.history,
        "train_wall_time_s": wall,
        "versions": _versions(),
    }
    _write_metadata(out, metadata)
    vec.close()
    loaded = SB3Agent.load(out, observation_space=obs_space, action_space=act_space, name=algo)
    return TrainResult(policy_path=out, metadata=metadata, agent=loaded)


def _training_spaces(
    env_id: str, env_kwargs: dict[str, Any], cfg: TrainingConfig
) -> tuple[gym.Space[Any], spaces.Box]:
    """The spaces of the env the policy acts in; the training and evaluation kwargs must keep
    them (``ValueError`` otherwise), and the action space must be a Box."""
    probe = gym.make(env_id, **env_kwargs)
    obs_space, act_space = probe.observation_space, probe.action_space
    probe.close()
    for extra in (cfg.env_kwargs, cfg.eval_env_kwargs):
        if extra:
            _check_same_spaces(env_id, {**env_kwargs, **extra}, obs_space, act_space)
    if not isinstance(act_space, spaces.Box):
        raise ValueError(f"{env_id}: SB3 agents need a Box action space, got {act_space}")
    return obs_space, act_space


class _Selection:
    """Periodic evaluation during training, keeping the best policy's weights."""

    def __init__(
        self,
        agent: SB3Agent,
        model: Any,
        env_id: str,
        eval_kwargs: dict[str, Any],
        cfg: TrainingConfig,
        verbose: bool,
    ) -> None:
        self.agent, self.model, self.env_id, self.eval_kwargs = agent, model, env_id, eval_kwargs
        self.cfg, self.verbose = cfg, verbose
        self.history: list[dict[str, Any]] = []
        self.best_score, self.best_state, self.best_step = -np.inf, None, 0

    def evaluate(self, step: int) -> None:
        ev = evaluate_agent(
            self.agent, self.env_id, self.eval_kwargs, self.cfg.eval_episodes, EVAL_SEED
        )
        self.history.append(
            {"timesteps": step, **{k: ev[k] for k in ("mean_reward", "std_reward")}}
        )
        if ev["mean_reward"] > self.best_score:
            self.best_score, self.best_step = ev["mean_reward"], step
            self.best_state = copy.deepcopy(self.model.policy.state_dict())
        if self.verbose:
            print(
                f"eval @ {step:>7d} steps: return {ev['mean_reward']:9.1f} ± "
                f"{ev['std_reward']:.1f} (best {self.best_score:.1f} @ {self.best_step})",
                flush=True,
            )

    def callback(self) -> Any:
        """An SB3 callback that evaluates every ``eval_freq`` steps."""
        from stable_baselines3.common.callbacks import BaseCallback

        selection = self

        class _Eval(BaseCallback):
            def __init__(self) -> None:
                super().__init__()
                self.last = 0

            def _on_step(self) -> bool:
                freq = selection.cfg.eval_freq
                if freq > 0 and self.num_timesteps - self.last >= freq:
                    self.last = self.num_timesteps
                    selection.evaluate(self.num_timesteps)
                    selection.model.policy.set_training_mode(True)
                return True

        return _Eval()


def _versions() -> dict[str, str]:
    import stable_baselines3
    import torch

    return {
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "gymnasium": gym.__version__,
    }


def _write_metadata(policy_path: Path, metadata: dict[str, Any]) -> None:
    """Write the policy's metadata JSON through a temporary file, so a killed run never leaves a
    half-written one beside the policy."""
    meta_file = metadata_path(policy_path)
    tmp_meta = meta_file.with_name(meta_file.name + ".tmp")
    tmp_meta.write_text(json.dumps(metadata, indent=2) + "\n")
    os.replace(tmp_meta, meta_file)


def train_from_preset(
    env_id: str,
    preset: str,
    *,
    timesteps: int | None = None,
    seed: int = 0,
    out: str | Path | None = None,
    env_kwargs: dict[str, Any] | None = None,
    progress: bool = True,
) -> TrainResult:
    """``train`` with an agent preset's ``algo``, ``hyperparams``, ``training`` and
    ``env_kwargs`` tables; ``env_kwargs`` given here are merged with the preset's (a key set by
    both must agree, see :func:`smppi_gym.presets.merge_env_kwargs`)."""
    from smppi_gym.presets import agent_kind, load_agent_preset, merge_env_kwargs

    name, table = load_agent_preset(preset, env_id)
    if agent_kind(table, name) != "sb3":
        raise ValueError(f"agent preset {name!r} is not an SB3 agent (kind = 'sb3', algo = ...)")
    env_kwargs = merge_env_kwargs(
        env_kwargs or {}, table.get("env_kwargs", {}), agent=name, source="train_from_preset"
    )
    training = dict(table.get("training", {}))
    if timesteps is not None:
        training["timesteps"] = int(timesteps)
    if out is None:
        out = Path("runs/rl") / f"{env_id.split('/')[-1].lower()}_{table['algo']}_s{seed}.pt"
    return train(
        env_id,
        str(table["algo"]),
        hyperparams=dict(table.get("hyperparams", {})),
        training=training,
        env_kwargs=env_kwargs,
        seed=seed,
        out=out,
        progress=progress,
    )
