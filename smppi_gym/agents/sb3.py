"""SB3Agent: a stable-baselines3 policy (SAC, TD3, PPO) behind the Agent protocol.

Files: a policy file is what ``policy.save(path)`` writes (the policy's weights and constructor
arguments, no optimizer or replay buffer), with a JSON metadata file beside it (same stem,
``.json``) written by :func:`smppi_gym.rl.train`. A full SB3 model zip (``model.save``) loads
with ``trusted=True`` only; its optimizer state is dropped.

Trust and integrity: the metadata's ``weights_sha256`` (sha256 of the policy file's bytes, see
:mod:`smppi_gym.weight_files`) is checked before the file is unpickled. What a file is comes from
its zip members, never its name (:func:`smppi_gym.weight_files.archive_kind`). A policy file
(``<name>/data.pkl``) is read with ``torch.load(weights_only=True)`` and an allowlist of the
classes ``policy.save`` writes; a file that needs more is refused unless loaded with
``trusted=True`` (``weights_only=False``). A full SB3 model archive (``data`` and ``policy.pth``,
whatever it is called) is unpickled by SB3 with cloudpickle, which runs any code in it: without
``trusted=True`` it raises :class:`~smppi_gym.agents.base.UntrustedCodeError` before anything is
unpickled, with or without a matching hash.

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
import pickle
import warnings
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from smppi_gym.agents.base import (
    TRUST_HINT,
    EnvInterface,
    UntrustedCodeError,
    check_observation,
)
from smppi_gym.weight_files import (
    SB3_MODEL_ARCHIVE,
    archive_kind,
    check_finite_tensors,
    read_json_object,
    verify_sha256,
)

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


_META_TYPES: dict[str, tuple[type, ...]] = {
    "algo": (str,),
    "policy_class": (str,),
    "env_id": (str,),
    "env_kwargs": (dict,),
    "normalize_actions": (bool,),
    "observation_space": (dict,),
    "action_space": (dict,),
}


def read_policy_metadata(path: Path) -> dict[str, Any]:
    """The metadata JSON beside the policy file ``path``, its key types checked and the
    policy's sha256 verified against it; ``{}`` (with a warning) when there is none."""
    meta_file = metadata_path(path)
    if not meta_file.is_file():
        warnings.warn(
            f"{path}: no metadata file {meta_file}, so the policy cannot be checked for corruption",
            UserWarning,
            stacklevel=3,
        )
        return {}
    meta = read_json_object(meta_file, "policy metadata")
    for key, types in _META_TYPES.items():
        if meta.get(key) is not None and not isinstance(meta[key], types):
            raise ValueError(f"{meta_file}: {key} must be a {types[0].__name__}, got {meta[key]!r}")
    algo = meta.get("algo")
    if algo is not None and algo.lower() not in ALGOS:
        raise ValueError(f"{meta_file}: algo must be one of {list(ALGOS)}, got {algo!r}")
    box = meta.get("action_space")
    if meta.get("normalize_actions") and box is not None:
        for key in ("shape", "low", "high"):
            if not isinstance(box.get(key), list):
                raise ValueError(f"{meta_file}: action_space.{key} must be a list, got {box!r}")
    verify_sha256(path, meta, meta_file)
    return meta


def _check_env_kwargs(path: Path, meta: Mapping[str, Any], env_kwargs: Mapping[str, Any]) -> None:
    """``ValueError`` where a key of ``env_kwargs`` differs from the training env's."""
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
        interface: the env the agent acts in, named when an observation does not fit.
    """

    def __init__(
        self,
        policy: Any,
        *,
        env_action_space: spaces.Box | None = None,
        deterministic: bool = True,
        name: str = "sb3",
        metadata: dict[str, Any] | None = None,
        interface: EnvInterface | None = None,
    ) -> None:
        self.policy = policy
        self.interface = interface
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
        trusted: bool = False,
        interface: EnvInterface | None = None,
    ) -> SB3Agent:
        """Load a policy file (or a full SB3 model zip) and its metadata JSON.

        The policy file is checked against the metadata's ``weights_sha256`` (the sha256 of its
        bytes) before it is unpickled, and unpickled with ``weights_only=True`` and an allowlist
        of the classes a ``policy.save`` file names (spaces, numpy arrays, torch activations and
        optimizers, SB3 feature extractors); a file naming anything else raises ``ValueError``
        unless ``trusted=True``, which unpickles it with ``weights_only=False``: a policy file is
        then code, to load only from a source you trust. A full SB3 model archive (a zip holding
        ``data`` and ``policy.pth``, whatever its name) is loaded by SB3's own loader, which
        unpickles with cloudpickle, only with ``trusted=True``; otherwise it raises
        :class:`~smppi_gym.agents.base.UntrustedCodeError` before anything is read. Metadata
        without ``weights_sha256`` (an older save) or no metadata file loads with a
        ``UserWarning``; non-finite weights raise ``ValueError`` naming the file and tensor.

        ``observation_space`` and ``action_space`` are the env's; when given, a policy trained
        on other spaces raises ``ValueError`` naming the file and the mismatch. A missing file
        raises ``FileNotFoundError``; an unreadable one ``ValueError``; both name the file.
        ``env_kwargs``, the kwargs the env was built with: a key also in the metadata's
        ``env_kwargs`` (the training env's) with another value raises ``ValueError``. A bad
        metadata file (not UTF-8, not a JSON object, a key of the wrong type, ``algo`` and
        ``policy_class`` that disagree) raises ``ValueError`` naming the JSON file and the key.
        ``interface``: the env the agent acts in, named when an observation does not fit.
        """
        path = resolve_policy_path(path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such SB3 policy file")
        meta = read_policy_metadata(path)
        if env_kwargs is not None:
            _check_env_kwargs(path, meta, env_kwargs)
        policy = _load_policy(path, meta, device, trusted)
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
            interface=interface,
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
        arr = check_observation(obs, self.observation_shape, self.name, self.interface)
        action, _ = self.policy.predict(
            arr.astype(self._obs_dtype), deterministic=self.deterministic
        )
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if self._scale is not None:
            p_low, p_high, e_low, e_high = self._scale
            a = e_low + (np.clip(a, p_low, p_high) - p_low) * (e_high - e_low) / (p_high - p_low)
        return a


def _load_policy(path: Path, meta: Mapping[str, Any], device: str, trusted: bool) -> Any:
    """The SB3 policy in ``path``: a ``policy.save`` file or, ``trusted``, a full ``model.save``
    zip (told apart by their zip members, not by the file's name)."""
    try:
        kind = archive_kind(path)
    except ValueError as err:
        raise ValueError(f"{path}: not an SB3 policy file ({err})") from err
    if kind == SB3_MODEL_ARCHIVE and not trusted:
        raise UntrustedCodeError(model_archive_refusal(path))
    try:
        if kind == SB3_MODEL_ARCHIVE:
            policy = _load_model_zip(path, meta, device)
        else:
            policy_cls = _policy_class(path, meta)
            saved = _read_policy_file(path, device, trusted)
            check_finite_tensors(saved["state_dict"], path)
            try:
                policy = policy_cls(**saved["data"])
            except TypeError as err:
                raise ValueError(
                    f"{path}: its saved constructor arguments do not fit "
                    f"{policy_cls.__module__}.{policy_cls.__qualname__}, the class that 'algo' / "
                    f"'policy_class' in {metadata_path(path)} name ({err})"
                ) from err
            policy.load_state_dict(saved["state_dict"])
            policy = policy.to(device)
    except ValueError:
        raise
    except Exception as err:
        raise ValueError(
            f"{path}: corrupt or unreadable SB3 policy ({type(err).__name__}: {err})"
        ) from err
    check_finite_tensors(policy.state_dict(), path)
    return policy


def model_archive_refusal(path: Path) -> str:
    """Why a full SB3 model archive is not loaded without ``trusted=True``, and how to load it."""
    return (
        f"{path} is a full stable-baselines3 model archive (a zip holding data and policy.pth), "
        "which SB3 unpickles with cloudpickle: loading it runs any code it holds; "
        f"{TRUST_HINT}, or load a policy file saved with model.policy.save instead"
    )


def _load_model_zip(path: Path, meta: Mapping[str, Any], device: str) -> Any:
    """The policy of a full SB3 model zip (SB3's own loader, which unpickles with cloudpickle:
    such a zip is trusted code)."""
    algo = str(meta.get("algo", "")).lower()
    candidates = [algo] if algo else list(ALGOS)
    last: Exception | None = None
    for a in candidates:
        try:
            return algo_class(a).load(path, device=device).policy
        except Exception as err:  # try the next algorithm
            last = err
    raise ValueError(f"{path}: an SB3 model zip none of {candidates} could load ({last})")


def _policy_class(path: Path, meta: Mapping[str, Any]) -> type:
    """The policy class the metadata names (``policy_class``, else the ``algo``'s default),
    checked to be a stable-baselines3 policy of that algo; ``ValueError`` naming the JSON."""
    meta_file = metadata_path(path)
    algo = meta.get("algo")
    class_path = meta.get("policy_class") or POLICY_CLASSES.get(str(algo))
    if class_path is None:
        raise ValueError(
            f"{path}: cannot tell the policy class; its metadata {meta_file} "
            "needs 'policy_class' or 'algo'"
        )
    module, _, cls_name = str(class_path).rpartition(".")
    # Only stable-baselines3 modules: the metadata must not make us import arbitrary code.
    if not module.startswith("stable_baselines3."):
        raise ValueError(
            f"{meta_file}: policy_class must be a stable_baselines3 policy class, "
            f"got {class_path!r}"
        )
    try:
        policy_cls = getattr(importlib.import_module(module), cls_name)
    except (ImportError, AttributeError) as err:
        raise ValueError(f"{meta_file}: policy_class {class_path!r} not found ({err})") from err
    base_path = POLICY_CLASSES.get(str(algo), "stable_baselines3.common.policies.BasePolicy")
    base_module, _, base_name = base_path.rpartition(".")
    base = getattr(importlib.import_module(base_module), base_name)
    if not (isinstance(policy_cls, type) and issubclass(policy_cls, base)):
        raise ValueError(
            f"{meta_file}: algo {algo!r} and policy_class {class_path!r} disagree "
            f"(a {algo} policy is a {base_path})"
        )
    return policy_cls


def _read_policy_file(path: Path, device: str, trusted: bool) -> dict[str, Any]:
    """``{"state_dict", "data"}`` from a ``policy.save`` file: unpickled with
    ``weights_only=True`` and an allowlist of the classes such files name, or, when
    ``trusted``, with ``weights_only=False`` (which can run code in the file)."""
    import torch

    try:
        if trusted:
            saved = torch.load(path, map_location=device, weights_only=False)
        elif not hasattr(torch.serialization, "safe_globals"):
            raise ValueError(
                f"{path}: reading a policy file without running code in it needs torch >= 2.5 "
                f"(this is {torch.__version__}); upgrade torch, or load it with trusted=True"
            )
        else:
            with torch.serialization.safe_globals(_policy_file_globals()):
                saved = torch.load(path, map_location=device, weights_only=True)
    except pickle.UnpicklingError as err:
        raise UntrustedCodeError(
            f"{path}: not loadable as a weights-only policy file ({_unpickler_reason(err)}); "
            f"unpickling it in full can run code it holds: {TRUST_HINT}"
        ) from err
    if not isinstance(saved, dict) or "state_dict" not in saved or "data" not in saved:
        raise ValueError(f"{path}: not an SB3 policy file (no state_dict and data)")
    if not isinstance(saved["data"], dict):
        raise ValueError(f"{path}: not an SB3 policy file (its data is not a dict)")
    return saved


def _unpickler_reason(err: Exception) -> str:
    """The line of torch's weights-only error that says what was refused (its other lines are
    advice on ``weights_only`` that does not apply here)."""
    lines = [line.strip() for line in str(err).splitlines() if line.strip()]
    for i, line in enumerate(lines):
        if "WeightsUnpickler error:" in line:
            rest = line.split("WeightsUnpickler error:", 1)[1].strip()
            return rest or (lines[i + 1] if i + 1 < len(lines) else line)
    return lines[-1] if lines else type(err).__name__


def _policy_getattr(obj: Any, name: str) -> Any:
    """The one ``getattr`` a ``policy.save`` file makes (its ``lr_schedule`` is pickled as
    ``getattr(BasePolicy, "_dummy_schedule")``); any other lookup is refused."""
    from stable_baselines3.common.policies import BasePolicy

    if isinstance(obj, type) and issubclass(obj, BasePolicy) and name == "_dummy_schedule":
        return getattr(obj, name)
    raise pickle.UnpicklingError(f"getattr({obj!r}, {name!r}) is not allowed in a policy file")


def _policy_file_globals() -> list[Any]:
    """What a ``policy.save`` file of a Box-space SB3 policy may name: the spaces, numpy arrays
    and random generators (a Box carries one), torch activations and optimizers, SB3 feature
    extractors and schedules, and a restricted ``getattr``. All are data classes or
    constructors without side effects."""
    import numpy.random._pickle as np_pickle
    import stable_baselines3.common.torch_layers as layers
    import stable_baselines3.common.utils as sb3_utils
    import torch
    from numpy.random import bit_generator
    from stable_baselines3.common.policies import BasePolicy

    np_core = getattr(np, "_core", None) or np.core
    found: list[Any] = [
        spaces.Box,
        np.ndarray,
        np.dtype,
        *(  # numpy >= 1.25 pickles a dtype through its class in numpy.dtypes
            t
            for t in vars(getattr(np, "dtypes", np)).values()
            if isinstance(t, type) and issubclass(t, np.dtype)
        ),
        (np_core.multiarray._reconstruct, "numpy.core.multiarray._reconstruct"),
        (np_core.multiarray._reconstruct, "numpy._core.multiarray._reconstruct"),
        np.random.Generator,
        np.random.SeedSequence,
        *np.random.BitGenerator.__subclasses__(),
        getattr(np_pickle, "__generator_ctor"),
        getattr(np_pickle, "__bit_generator_ctor"),
        getattr(bit_generator, "__pyx_unpickle_SeedSequence"),
        BasePolicy,
        (_policy_getattr, "builtins.getattr"),
    ]
    modules = (torch.nn.modules.activation, torch.optim, layers, sb3_utils)
    bases = (torch.nn.Module, torch.optim.Optimizer, layers.BaseFeaturesExtractor)
    schedules = ("ConstantSchedule", "FloatSchedule", "LinearSchedule")
    for module in modules:
        for name, obj in vars(module).items():
            if isinstance(obj, type) and (issubclass(obj, bases) or name in schedules):
                found.append(obj)
    return found
