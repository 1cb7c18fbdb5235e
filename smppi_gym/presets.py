"""TOML presets: env scenarios (``envs/*.toml``) and agents (``agents/*.toml``).

An agent preset holds tables keyed by env id plus a ``default`` table; the table for an env is
the ``default`` table updated by the env's own (sub-tables merged key by key). An env preset names
an env id, its kwargs, the episodes (seeds and reset options) and the step budget.

An agent table may carry ``env_kwargs``: its interface to the env (an RL policy's observation mode
and action normalisation, e.g. the kart's ``observation = "track"``). The env an agent runs on is
built with the env preset's ``kwargs`` plus these (:func:`merge_env_kwargs`); a key set by both
with different values raises ``ValueError``, so an agent never silently runs another scenario.

The presets are the repository's top-level ``envs/`` and ``agents/`` folders. They ship in the
wheel as package data under ``smppi_gym/preset_files/`` (in a checkout those are links to the
top-level folders), so a checkout, an editable install and a wheel read the same files the same
way (:data:`PRESET_ROOT`); there is no Python copy of their values.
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

PRESET_ROOT = Path(__file__).resolve().parent / "preset_files"
"""``envs/`` and ``agents/`` inside the package: links to the repository's top-level folders in a
checkout (and an editable install), copies of them in a wheel (package data)."""


@dataclass(frozen=True)
class AgentKind:
    """One agent kind: the keys its preset tables may hold, those they must hold (with a hint
    naming the expected value) and the ``"module:function"`` that builds it (called by
    :func:`smppi_gym.agents.factory.make_agent_from_table` with an
    :class:`~smppi_gym.agents.factory.AgentRequest`; imported only then, so reading presets
    stays free of torch)."""

    keys: tuple[str, ...]
    required: tuple[tuple[str, str], ...]
    builder: str


AGENT_KINDS: dict[str, AgentKind] = {
    "mpc": AgentKind(
        (
            "controller",
            "label",
            "model",
            "model_options",
            "config",
            "training",
            "cost",
            "env_kwargs",
            "friction_estimator",
            "assumed_friction",
        ),
        (("controller", "one of ['mppi', 'smppi']"),),
        "smppi_gym.agents.factory:build_mpc_agent",
    ),
    "sb3": AgentKind(
        ("kind", "algo", "label", "policy", "hyperparams", "training", "env_kwargs"),
        (("algo", "one of sac, td3, ppo"),),
        "smppi_gym.agents.factory:build_sb3_agent",
    ),
    "python": AgentKind(
        ("kind", "label", "entry_point", "kwargs", "env_kwargs"),
        (("entry_point", "'module:function'"),),
        "smppi_gym.agents.factory:build_python_agent",
    ),
    "reference_driver": AgentKind(
        ("kind", "label", "friction_aware", "v_max", "kwargs", "env_kwargs"),
        (),
        "smppi_gym.suites.kart:build_reference_driver",
    ),
}
"""Every agent kind (see :func:`agent_kind` for how a table names its kind)."""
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


def merge_tables(base: dict[str, Any], update: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` updated by ``update``, sub-tables merged key by key (copies; inputs untouched)."""
    out = copy.deepcopy(base)
    for key, value in update.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), dict):
            out[key] = merge_tables(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def resolve_agent_table(preset: Mapping[str, Any], env_id: str, source: str) -> dict[str, Any]:
    """The agent's settings for ``env_id``: ``default`` updated by the env's table, checked
    against its kind's keys (:data:`AGENT_KINDS`)."""
    if "default" not in preset:
        raise ValueError(f"{source}: an agent preset needs a [default] table")
    table = merge_tables(dict(preset["default"]), preset.get(env_id, {}))
    where = f"{source} [{env_id}]"
    kind = AGENT_KINDS[agent_kind(table, where)]
    _check_keys(table, kind.keys, where)
    for key, hint in kind.required:
        if key not in table:
            raise ValueError(f"{where}: missing key {key!r} ({hint})")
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


def _int_list(
    table: Mapping[str, Any], key: str, default: list[int], source: str
) -> tuple[int, ...]:
    value = table.get(key, default)
    if not isinstance(value, list) or not all(
        isinstance(v, int) and not isinstance(v, bool) for v in value
    ):
        raise TypeError(f"{source}: {key} must be a list of integers, e.g. [0, 1], got {value!r}")
    return tuple(value)


def _check_env_id(env_id: Any, source: str) -> str:
    """A registered gymnasium id (the package's envs register when ``smppi_gym`` is imported)."""
    import gymnasium as gym

    if not isinstance(env_id, str):
        raise TypeError(f"{source}: env_id must be a string, got {env_id!r}")
    if env_id not in gym.registry:
        ours = sorted(k for k in gym.registry if k.startswith("smppi_gym/"))
        raise ValueError(
            f"{source}: env_id {env_id!r} is not a registered gymnasium env; the package's: {ours}"
        )
    return env_id


@dataclass(frozen=True)
class EnvPreset:
    """An env scenario: which env, how it is built, and which episodes to run. ``source`` is
    the file it was read from (named in the errors of later checks)."""

    name: str
    env_id: str
    kwargs: dict[str, Any]
    steps: int
    seeds: tuple[int, ...]
    tuning_seeds: tuple[int, ...]
    reset_options: tuple[dict[str, Any], ...]
    source: str = ""

    @property
    def origin(self) -> str:
        """Its file, or its name where it was not read from one (for error messages)."""
        return self.source or f"env preset {self.name!r}"

    @classmethod
    def from_dict(cls, name: str, table: Mapping[str, Any], source: str) -> EnvPreset:
        """Checked key by key: ``TypeError``/``ValueError`` naming ``source``, the key and the
        expected value (the env's own kwargs and reset options are checked by building it,
        before any episode runs: :func:`smppi_gym.runner.checks.check_specs`)."""
        _check_keys(table, ENV_PRESET_KEYS, source)
        if "env_id" not in table:
            raise ValueError(f"{source}: missing key 'env_id'")
        env_id = _check_env_id(table["env_id"], source)
        steps = table.get("steps", 1000)
        if not isinstance(steps, int) or isinstance(steps, bool):
            raise TypeError(f"{source}: steps must be a positive integer, got {steps!r}")
        if steps <= 0:
            raise ValueError(f"{source}: steps must be a positive integer, got {steps}")
        kwargs = table.get("kwargs", {})
        if not isinstance(kwargs, Mapping):
            raise TypeError(f"{source}: kwargs must be a table of env kwargs, got {kwargs!r}")
        options = table.get("reset_options", [{}])
        if not isinstance(options, list) or not all(isinstance(o, Mapping) for o in options):
            raise TypeError(
                f"{source}: reset_options must be a list of tables, e.g. [{{}}], got {options!r}"
            )
        seeds = _int_list(table, "seeds", [0], source)
        if not seeds or not options:
            raise ValueError(f"{source}: seeds and reset_options must not be empty")
        return cls(
            name=name,
            env_id=env_id,
            kwargs=dict(kwargs),
            steps=steps,
            seeds=seeds,
            tuning_seeds=_int_list(table, "tuning_seeds", [], source),
            reset_options=tuple(dict(o) for o in options),
            source=source,
        )


def preset_names(kind: str) -> list[str]:
    """The shipped presets of ``kind`` (``"envs"`` or ``"agents"``), sorted."""
    return sorted(p.stem for p in (PRESET_ROOT / kind).glob("*.toml"))


def _find_preset(name_or_path: str, kind: str) -> tuple[str, Path]:
    """A preset's name and file: a ``.toml`` path or an existing file as given, else the shipped
    ``PRESET_ROOT/<kind>/<name>.toml``; ``ValueError`` listing the shipped names otherwise."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.is_file():
        return path.stem, path
    file = PRESET_ROOT / kind / f"{name_or_path}.toml"
    if file.is_file():  # resolved: in a checkout, the top-level file that one edits
        return name_or_path, file.resolve()
    singular = {"envs": "env", "agents": "agent"}[kind]
    raise ValueError(
        f"unknown {singular} preset {name_or_path!r}; valid: {preset_names(kind)} or a .toml path"
    )


def agent_preset_file(name_or_path: str) -> Path:
    """The file of the agent preset ``name_or_path`` (a ``.toml`` path or a shipped name)."""
    return _find_preset(name_or_path, "agents")[1]


def load_agent_file(file: Path, _seen: tuple[Path, ...] = ()) -> dict[str, Any]:
    """An agent preset file's tables, with its ``extends`` resolved.

    ``extends = "mppi"`` (a shipped name, or a ``.toml`` path relative to the file) makes the
    file a variant: its tables are merged over the parent's, table by table and sub-table key by
    key (:func:`merge_tables`), so a variant holds only what differs and follows every later
    change of its parent. Chains are allowed; a cycle, an unknown parent or a non-string
    ``extends`` raise ``ValueError`` naming the file.
    """
    file = file.resolve()
    if file in _seen:
        chain = " -> ".join(str(f) for f in (*_seen, file))
        raise ValueError(f"{_seen[0]}: extends forms a cycle: {chain}")
    preset = load_toml(file)
    parent = preset.pop("extends", None)
    if parent is None:
        return preset
    if not isinstance(parent, str) or not parent:
        raise ValueError(
            f"{file}: extends must name an agent preset (a shipped name or a .toml path), "
            f"got {parent!r}"
        )
    relative = file.parent / parent
    try:
        _, parent_file = _find_preset(str(relative) if relative.suffix else parent, "agents")
    except ValueError as err:
        raise ValueError(f"{file}: extends {parent!r}: {err}") from err
    if not parent_file.is_file():
        raise ValueError(f"{file}: extends {parent!r}: no such file {parent_file}")
    return merge_tables(load_agent_file(parent_file, (*_seen, file)), preset)


def load_agent_preset(name_or_path: str, env_id: str) -> tuple[str, dict[str, Any]]:
    """An agent's name and resolved table, from a ``.toml`` path or a shipped preset name
    (``extends`` followed: :func:`load_agent_file`)."""
    name, file = _find_preset(name_or_path, "agents")
    return name, resolve_agent_table(load_agent_file(file), env_id, str(file))


def load_env_preset(name_or_path: str) -> EnvPreset:
    """An env scenario from a ``.toml`` path or a shipped preset name."""
    name, file = _find_preset(name_or_path, "envs")
    return EnvPreset.from_dict(name, load_toml(file), str(file))
