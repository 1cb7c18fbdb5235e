"""Episode specs: which agent on which seeded env, and how to enumerate them from a preset."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from numbers import Integral
from typing import Any

from smppi_gym import __version__
from smppi_gym.presets import EnvPreset, load_agent_preset, merge_env_kwargs, merge_tables


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode: which agent on which seeded env. ``table_updates`` are merged over the
    resolved agent table (sub-tables key by key: a study's model choice and controller-config
    overrides). ``stop_on_done=False`` runs the full step budget whatever the env says (cost
    curves that compare).

    The fields fall in two groups (see :func:`request_changes`, :func:`input_changes`): the
    *request* (:data:`REQUEST_FIELDS`: which preset, env, kwargs, seed, reset option, steps,
    updates) says what a run asks for; the *inputs* (:data:`INPUT_FIELDS`) say what the answer
    depends on beyond that: ``fingerprint`` hashes the resolved table (after ``extends`` and
    the updates), ``inputs`` maps every file the agent reads when it is built (weights, policy
    and metadata files; absolute path) to its sha256 (filled in by
    :func:`smppi_gym.runner.checks.check_specs`), ``version`` is the package's version."""

    episode_id: str
    agent: str
    agent_name: str
    label: str
    env_id: str
    env_kwargs: dict[str, Any]
    seed: int
    option_index: int
    options: dict[str, Any]
    steps: int
    fingerprint: str
    table_updates: dict[str, Any] = field(default_factory=dict)
    stop_on_done: bool = True
    inputs: dict[str, str] = field(default_factory=dict)
    version: str = ""


REQUEST_FIELDS = (
    "agent",
    "agent_name",
    "env_id",
    "env_kwargs",
    "seed",
    "option_index",
    "options",
    "steps",
    "table_updates",
    "stop_on_done",
)
"""What a run asks of an episode: a stored episode that differs here belongs to another run."""
INPUT_FIELDS = ("fingerprint", "label", "inputs", "version")
"""What an episode's result depends on beyond its request: a stored episode that differs here
is stale (an input changed) and reruns."""


def request_changes(stored: EpisodeSpec, spec: EpisodeSpec) -> list[str]:
    """The request fields in which ``stored`` differs from ``spec``, as ``field X there, Y
    here`` (empty: the same request)."""
    old, new = asdict(stored), asdict(spec)
    return [f"{k} {old[k]!r} there, {new[k]!r} here" for k in REQUEST_FIELDS if old[k] != new[k]]


def input_changes(stored: EpisodeSpec, spec: EpisodeSpec) -> list[str]:
    """What changed between the inputs of ``stored`` and ``spec``, one phrase each (empty:
    the stored episode is still valid for ``spec``)."""
    out = []
    if (stored.fingerprint, stored.label) != (spec.fingerprint, spec.label):
        out.append(f"agent preset {spec.agent} changed")
    for path in sorted(set(stored.inputs) | set(spec.inputs)):
        old, new = stored.inputs.get(path), spec.inputs.get(path)
        if old != new:
            what = "changed" if old and new else ("is read now" if new else "is no longer read")
            out.append(f"file {path} {what}")
    if stored.version != spec.version:
        made = f"smppi-gym {stored.version}" if stored.version else "an older smppi-gym"
        out.append(f"made by {made}, this is {spec.version}")
    return out


def safe_name(name: str) -> str:
    """``name`` with every character outside ``[A-Za-z0-9-_.]`` replaced by ``_`` (a file name)."""
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


def agent_table(spec: EpisodeSpec) -> dict[str, Any]:
    """The resolved agent table the spec's episode runs: its preset's plus ``table_updates``."""
    _, table = load_agent_preset(spec.agent, spec.env_id)
    return merge_tables(table, spec.table_updates) if spec.table_updates else table


def fingerprint(table: Mapping[str, Any]) -> str:
    """A short hash of a resolved agent table."""
    return hashlib.sha256(json.dumps(table, sort_keys=True, default=str).encode()).hexdigest()[:16]


def check_steps(steps: int | None, name: str = "steps") -> None:
    """``ValueError`` naming ``name`` unless ``steps`` is None or a positive integer."""
    if steps is not None and (
        isinstance(steps, bool) or not isinstance(steps, Integral) or steps < 1
    ):
        raise ValueError(f"{name} must be a positive integer, got {steps!r}")


def check_seeds(seeds: Sequence[int] | None, name: str = "seeds") -> None:
    """``ValueError`` naming ``name`` unless ``seeds`` is None or distinct integers >= 0 (a
    repeated seed would run the same episode twice and count it twice; empty keeps the
    preset's)."""
    if seeds is None:
        return
    bad = [s for s in seeds if isinstance(s, bool) or not isinstance(s, Integral) or s < 0]
    if bad:
        raise ValueError(f"{name} must be integers >= 0, got {bad[0]!r}")
    repeated = sorted({s for s in seeds if list(seeds).count(s) > 1})
    if repeated:
        raise ValueError(f"{name} must be distinct, got {repeated[0]} more than once")


def make_specs(
    preset: EnvPreset,
    agents: Sequence[str],
    *,
    steps: int | None = None,
    seeds: Sequence[int] | None = None,
    table_updates: Mapping[str, Mapping[str, Any]] | None = None,
    tag: str = "",
    stop_on_done: bool = True,
) -> list[EpisodeSpec]:
    """Every agent x seed x reset option of ``preset``, in that order.

    Each spec's ``env_kwargs`` are the preset's ``kwargs`` plus the agent preset's own
    ``env_kwargs`` (its interface to the env, e.g. an RL policy's observation mode and action
    normalisation); a key both set differently raises ``ValueError`` (see
    :func:`smppi_gym.presets.merge_env_kwargs`). ``table_updates[agent]`` go into that agent's
    specs; ``tag`` is appended to the agent's part of every episode id (to tell apart runs of
    one agent with different updates). ``steps`` must be a positive integer and ``seeds``
    distinct non-negative integers (``ValueError`` naming them otherwise; ``None`` keeps the
    preset's)."""
    check_steps(steps)
    check_seeds(seeds)
    specs = []
    names_seen: set[str] = set()
    for agent in agents:
        name, table = load_agent_preset(agent, preset.env_id)
        if name in names_seen:
            raise ValueError(f"agent {name!r} is listed twice")
        names_seen.add(name)
        updates = dict((table_updates or {}).get(agent, {}))
        table = merge_tables(table, updates) if updates else table
        env_kwargs = merge_env_kwargs(
            preset.kwargs,
            table.get("env_kwargs", {}),
            agent=name,
            source=f"env preset {preset.name!r}",
        )
        for seed in seeds or preset.seeds:
            for i, opt in enumerate(preset.reset_options):
                specs.append(
                    EpisodeSpec(
                        episode_id=f"{safe_name(name + tag)}__s{seed}__o{i}",
                        agent=agent,
                        agent_name=name,
                        label=str(table.get("label", name)),
                        env_id=preset.env_id,
                        env_kwargs=env_kwargs,
                        seed=int(seed),
                        option_index=i,
                        options=dict(opt),
                        steps=int(preset.steps if steps is None else steps),
                        fingerprint=fingerprint(table),
                        table_updates=updates,
                        stop_on_done=stop_on_done,
                        version=__version__,
                    )
                )
    return specs
