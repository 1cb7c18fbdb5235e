"""Episode specs: which agent on which seeded env, and how to enumerate them from a preset."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from smppi_gym.presets import EnvPreset, load_agent_preset, merge_env_kwargs, merge_tables


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode: which agent on which seeded env. ``table_updates`` are merged over the
    resolved agent table (sub-tables key by key: a study's model choice and controller-config
    overrides); ``fingerprint`` hashes the resulting table so that a rerun after a preset change
    recomputes the episode instead of skipping it. ``stop_on_done=False`` runs the full step
    budget whatever the env says (cost curves that compare)."""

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
    one agent with different updates)."""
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
                        steps=int(steps or preset.steps),
                        fingerprint=fingerprint(table),
                        table_updates=updates,
                        stop_on_done=stop_on_done,
                    )
                )
    return specs
