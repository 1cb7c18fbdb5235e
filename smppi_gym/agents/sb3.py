"""SB3Agent: a stable-baselines3 policy (SAC, TD3, PPO) behind the Agent protocol.

Files: a policy file is what ``policy.save(path)`` writes (the policy's weights and constructor
arguments, no optimizer or replay buffer), with a JSON metadata file beside it (same stem,
``.json``) written by :func:`smppi_gym.rl.train`. A full SB3 model zip (``model.save``) loads as
well; its optimizer state is dropped.

Action units: a policy trained with ``normalize_actions`` (the default of ``train-rl``) emits
actions in [-1, 1] and the agent maps them linearly onto the env's box (the same map as
gymnasium's ``RescaleAction`` used in training). Observations go to the policy unchanged, as in
training (no observation wrapper is used).

Env interface: an env's own observation mode and action normalisation (the kart's
``observation="track"``, ``normalize_actions=True``) are env kwargs, recorded in the metadata's
``env_kwargs``; :attr:`SB3Agent.env_kwargs` gives them back so the env is built as in training,
and ``SB3Agent.load(..., env_kwargs=...)`` raises ``ValueError`` where a key both set differs.
The spaces check (``observation_space``, ``action_space``) catches any interface change too.
"""

from __future__ import annotations

import importlib
import json
import zipfile
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from smppi_gym.agents.base import check_observation

METADATA_FORMAT = "smppi_gym.sb3-policy/1"
POLICY_SUFFIX = ".pt"
ALGOS = ("sac", "td3", "ppo")
POLICY_CLASSES = {
    "sac": "stable_baselines3.sac.policies.SACPolicy",
    "td3": "stable_baselines3.td3.policies.TD3Policy",
    "ppo": "stable_baselines3.common.policies.ActorCriticPolicy",
}


def algo_class(algo: str) -> Any:
    """The stable-baselines3 algorithm class for ``"sac"``, ``"td3"`` or ``"ppo"``."""
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {list(ALGOS)}, got {algo!r}")
    try:
        import stable_baselines3
    except ImportError as err:
        raise ValueError(
            "SB3 agents need stable-baselines3: pip install stable-baselines3"
        ) from err
    return getattr(stable_baselines3, algo.upper())


def shipped_policy_dir() -> Path:
    """The folder of the policies shipped with the package."""
    return Path(str(resources.files("smppi_gym") / "policies"))


def resolve_policy_path(name_or_path: str | Path) -> Path:
    """A shipped policy's name (no suffix, e.g. ``"pendulum_swingup_sac"``) or a path."""
    path = Path(name_or_path)
    if path.suffix or path.parent != Path("."):
        return path
    return shipped_policy_dir() / f"{name_or_path}{POLICY_SUFFIX}"


def metadata_path(policy_path: str | Path) -> Path:
    return Path(policy_path).with_suffix(".json")


def space_summary(space: spaces.Space) -> dict[str, Any]:
    """A JSON-able description of a Box space (shape, dtype, bounds)."""
    if not isinstance(space, spaces.Box):
        return {"type": type(space).__name__, "repr": repr(space)}
    return {
        "type": "Box",
        "shape": list(space.shape),
        "dtype": str(space.dtype),
        "low": np.asarray(space.low, dtype=np.float64).ravel().tolist(),
        "high": np.asarray(space.high, dtype=np.float64).ravel().tolist(),
    }


def _same_box(a: Mapping[str, Any], b: Mapping[str, Any]) -> bool:
    if a.get("type") != "Box" or b.get("type") != "Box":
        return a == b
    return (
        list(a["shape"]) == list(b["shape"])
        and np.allclose(a["low"], b["low"], rtol=1e-6, atol=1e-6)
        and np.allclose(a["high"], b["high"], rtol=1e-6, atol=1e-6)
    )


def _describe(s: Mapping[str, Any]) -> str:
    if s.get("type") != "Box":
        return str(s.get("repr", s))
    low, high = np.asarray(s["low"]), np.asarray(s["high"])
    return f"Box(shape={tuple(s['shape'])}, low={low.tolist()}, high={high.tolist()})"


class SB3Agent:
    """A stable-baselines3 policy as an :class:`~smppi_gym.agents.base.Agent`.

    Args:
        policy: an SB3 ``BasePolicy`` (``model.policy``).
        env_action_space: the env's action box. When given and the policy's action box differs
            (a policy trained on normalised [-1, 1] actions), actions are mapped linearly onto it.
        deterministic: use the policy's mean action (default; the runner compares agents on
            the same seeded episodes, so the policy must not add noise of its own).
        name: the agent's name in records.
        metadata: the training metadata (env id, algo, timesteps, evaluation score...).
    """

    def __init__(
        self,
        policy: Any,
        *,
        env_action_space: spaces.Box | None = None,
        deterministic: bool = True,
        name: str = "sb3",
        metadata: dict[str, Any] | None = None,
    ) -> None:
        self.policy = policy
        self.policy.set_training_mode(False)
        self.name = name
        self.deterministic = deterministic
        self.metadata = dict(metadata or {})
        obs_space = policy.observation_space
        if not isinstance(obs_space, spaces.Box):
            raise ValueError(f"{name}: only Box observation spaces are supported, got {obs_space}")
        self.observation_shape: tuple[int, ...] = tuple(obs_space.shape)
        self._obs_dtype = obs_space.dtype
        pol_box = policy.action_space
        if not isinstance(pol_box, spaces.Box):
            raise ValueError(f"{name}: only Box action spaces are supported, got {pol_box}")
        self._scale: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        if env_action_space is not None and not _same_box(
            space_summary(pol_box), space_summary(env_action_space)
        ):
            if pol_box.shape != env_action_space.shape:
                raise ValueError(
                    f"{name}: policy action shape {pol_box.shape} does not match the env's "
                    f"{env_action_space.shape}"
                )
            self._scale = (
                np.asarray(pol_box.low, dtype=np.float64),
                np.asarray(pol_box.high, dtype=np.float64),
                np.asarray(env_action_space.low, dtype=np.float64),
                np.asarray(env_action_space.high, dtype=np.float64),
            )

    @classmethod
    def from_model(
        cls, model: Any, *, env_action_space: spaces.Box | None = None, name: str = "sb3"
    ) -> SB3Agent:
        """Wrap a live SB3 model (``SAC``, ``TD3``, ``PPO``)."""
        return cls(model.policy, env_action_space=env_action_space, name=name)

    @classmethod
    def load(
        cls,
        path: str | Path,
        *,
        observation_space: spaces.Space | None = None,
        action_space: spaces.Space | None = None,
        name: str | None = None,
        device: str = "cpu",
        env_kwargs: Mapping[str, Any] | None = None,
    ) -> SB3Agent:
        """Load a policy file (or a full SB3 model zip) and its metadata JSON.

        ``observation_space`` and ``action_space`` are the env's; when given, a policy trained
        on other spaces raises ``ValueError`` naming the file and the mismatch. A missing file
        raises ``FileNotFoundError``; an unreadable one ``ValueError``; both name the file.
        ``env_kwargs``, the kwargs the env was built with: a key also in the metadata's
        ``env_kwargs`` (the training env's) with another value raises ``ValueError``.
        """
        path = resolve_policy_path(path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such SB3 policy file")
        meta: dict[str, Any] = {}
        meta_file = metadata_path(path)
        if meta_file.is_file():
            try:
                meta = json.loads(meta_file.read_text())
            except json.JSONDecodeError as err:
                raise ValueError(f"{meta_file}: invalid policy metadata JSON: {err}") from err
        if env_kwargs is not None:
            trained_kwargs = dict(meta.get("env_kwargs") or {})
            differ = {
                k: (trained_kwargs[k], env_kwargs[k])
                for k in sorted(set(trained_kwargs) & set(env_kwargs))
                if trained_kwargs[k] != env_kwargs[k]
            }
            if differ:
                text = ", ".join(f"{k}: trained {a!r}, env {b!r}" for k, (a, b) in differ.items())
                raise ValueError(
                    f"{path}: env kwargs differ from the training env's ({text}); build the env "
                    f"with the policy's env_kwargs {trained_kwargs}"
                )
        policy = _load_policy(path, meta, device)
        trained_obs = space_summary(policy.observation_space)
        if observation_space is not None and not _same_box(
            trained_obs, space_summary(observation_space)
        ):
            raise ValueError(
                f"{path}: policy was trained on observation space {_describe(trained_obs)} "
                f"(env {meta.get('env_id', '?')}), the env has "
                f"{_describe(space_summary(observation_space))}"
            )
        env_box: spaces.Box | None = None
        if action_space is not None:
            if not isinstance(action_space, spaces.Box):
                raise ValueError(
                    f"{path}: only Box action spaces are supported, got {action_space}"
                )
            env_box = action_space
            trained_act = meta.get("action_space") or space_summary(policy.action_space)
            if not _same_box(trained_act, space_summary(action_space)):
                raise ValueError(
                    f"{path}: policy was trained for action space {_describe(trained_act)} "
                    f"(env {meta.get('env_id', '?')}), the env has "
                    f"{_describe(space_summary(action_space))}"
                )
        elif meta.get("normalize_actions") and "action_space" in meta:
            a = meta["action_space"]
            env_box = spaces.Box(
                np.asarray(a["low"], dtype=np.float32).reshape(a["shape"]),
                np.asarray(a["high"], dtype=np.float32).reshape(a["shape"]),
            )
        return cls(
            policy,
            env_action_space=env_box,
            name=name or path.stem,
            metadata=meta | {"path": str(path)},
        )

    @property
    def env_kwargs(self) -> dict[str, Any]:
        """The kwargs of the env the policy was trained and evaluated on (from its metadata;
        empty without one): build the env with them, e.g. ``gym.make(env_id, **agent.env_kwargs)``,
        so the observation mode and action normalisation are those of training."""
        return dict(self.metadata.get("env_kwargs") or {})

    def reset(self, seed: int | None = None) -> None:
        """Nothing to clear: the policy is feed-forward and deterministic."""

    def act(self, obs: np.ndarray, info: dict[str, Any] | None = None) -> np.ndarray:
        arr = check_observation(obs, self.observation_shape, self.name)
        action, _ = self.policy.predict(
            arr.astype(self._obs_dtype), deterministic=self.deterministic
        )
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if self._scale is not None:
            p_low, p_high, e_low, e_high = self._scale
            a = e_low + (np.clip(a, p_low, p_high) - p_low) * (e_high - e_low) / (p_high - p_low)
        return a


def _load_policy(path: Path, meta: Mapping[str, Any], device: str) -> Any:
    """The SB3 policy in ``path``: a ``policy.save`` file or a full ``model.save`` zip."""
    try:
        with zipfile.ZipFile(path) as zf:
            names = zf.namelist()
    except (zipfile.BadZipFile, OSError) as err:
        raise ValueError(f"{path}: not an SB3 policy file (not a zip archive: {err})") from err
    try:
        if "policy.pth" in names and "data" in names:  # a full SB3 model zip
            algo = str(meta.get("algo", "")).lower()
            candidates = [algo] if algo else list(ALGOS)
            last: Exception | None = None
            for a in candidates:
                try:
                    return algo_class(a).load(path, device=device).policy
                except Exception as err:  # try the next algorithm
                    last = err
            raise ValueError(f"{path}: an SB3 model zip none of {candidates} could load ({last})")
        import torch

        saved = torch.load(path, map_location=device, weights_only=False)
        if not isinstance(saved, dict) or "state_dict" not in saved or "data" not in saved:
            raise ValueError(f"{path}: not an SB3 policy file (no state_dict and data)")
        class_path = meta.get("policy_class") or POLICY_CLASSES.get(str(meta.get("algo")))
        if class_path is None:
            raise ValueError(
                f"{path}: cannot tell the policy class; its metadata {metadata_path(path)} "
                "needs 'policy_class' or 'algo'"
            )
        module, _, cls_name = str(class_path).rpartition(".")
        policy_cls = getattr(importlib.import_module(module), cls_name)
        policy = policy_cls(**saved["data"])
        policy.load_state_dict(saved["state_dict"])
        return policy.to(device)
    except ValueError:
        raise
    except Exception as err:
        raise ValueError(
            f"{path}: corrupt or unreadable SB3 policy ({type(err).__name__}: {err})"
        ) from err
