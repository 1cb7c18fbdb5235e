"""The comparison runner (``smppi-gym compare``): every agent on the same seeded episodes.

An env preset (``envs/*.toml``) gives the env id, kwargs, seeds, reset options and steps; every
agent preset runs every (seed, reset option) pair, the env and the agent both seeded with the
seed. Per step the runner records the action, the cost (minus the reward) and the wall time of
each ``act``; per episode the smoothness metrics of :mod:`smppi_gym.metrics` (normalised by the
action range), the i-axis plan change for MPC agents, and the env suite's scores
(:attr:`smppi_gym.suites.Suite.score`: the pendulum's success test; the kart's laps and corners).

Outputs in ``OUT``: ``episodes/<episode_id>.npz`` (one per finished episode, written atomically
as soon as it finishes: a rerun skips those still valid, see
:func:`smppi_gym.runner.episodes.stored_episode`), ``episodes.csv``, ``summary.json``,
``actions.npz``, ``table.md`` and figures (``costs.png``, ``actions.png``, ``spectra.png`` plus
the suite's). Every file is written complete or not at all, one run at a time holds ``OUT``
(:func:`smppi_gym.runner.outputs.locked`), and the outputs describe the run that wrote them: a
file an earlier run wrote and this one does not (no episode finished, ``figures=False``) is
removed (``summary.json`` lists the run's outputs).

The work is done by :mod:`smppi_gym.runner` (specs, episodes, backends, report, figures); this
module ties it together. Backends: ``local`` (spawned processes, one torch thread each;
in-process when ``workers <= 1``) and ``ray`` (see :mod:`smppi_gym.runner.backends`).
"""

from __future__ import annotations

import json
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from smppi_gym.presets import EnvPreset, load_env_preset
from smppi_gym.runner.backends import (
    LOOPBACK_ENV,
    check_execution,
    ray_init_kwargs,
    run_episodes,
)
from smppi_gym.runner.checks import check_specs
from smppi_gym.runner.episodes import EpisodeResult, load_episode, run_spec, save_episode
from smppi_gym.runner.figures import plot_figures
from smppi_gym.runner.outputs import locked, make_folder, remove_outputs, write_text
from smppi_gym.runner.report import (
    NonFiniteCommandsWarning,
    markdown_table,
    nonfinite_warnings,
    summarise,
    write_actions,
    write_csv,
)
from smppi_gym.runner.specs import EpisodeSpec, make_specs
from smppi_gym.suites import find_suite

DEFAULT_ENV_PRESET = "pendulum_compare"
FALLBACK_AGENTS = ("mppi", "smppi", "sac")
"""The agents of an env whose suite names no default ones."""
RESULT_FILES = ("episodes.csv", "actions.npz", "costs.png", "actions.png", "spectra.png")
"""The outputs that describe episodes, assumed present when ``summary.json`` lists none."""

__all__ = [
    "LOOPBACK_ENV",
    "ComparisonResult",
    "EpisodeResult",
    "EpisodeSpec",
    "NonFiniteCommandsWarning",
    "default_agents",
    "load_episode",
    "make_specs",
    "ray_init_kwargs",
    "run_comparison",
    "run_spec",
    "save_episode",
]


@dataclass
class ComparisonResult:
    out: Path
    table: str
    summary: dict[str, Any]
    ran: int
    skipped: int
    failures: list[dict[str, str]] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    """Per agent whose controller met non-finite sample costs (see
    :func:`smppi_gym.runner.report.nonfinite_warnings`); also issued as
    :class:`~smppi_gym.runner.report.NonFiniteCommandsWarning`."""
    outputs: list[str] = field(default_factory=list)
    """The files in ``out`` that describe episodes and this run wrote (besides
    ``summary.json`` and ``table.md``)."""
    removed: list[str] = field(default_factory=list)
    """Files an earlier run wrote in ``out`` that this one removed (it did not rewrite them)."""


def default_agents(env_id: str) -> tuple[str, ...]:
    """The agents a comparison on ``env_id`` runs when none are named: its suite's defaults."""
    suite = find_suite(env_id)
    return suite.default_agents if suite is not None and suite.default_agents else FALLBACK_AGENTS


def run_comparison(
    env_preset: str | EnvPreset = DEFAULT_ENV_PRESET,
    agents: Sequence[str] | None = None,
    out: str | Path = "runs/compare",
    *,
    workers: int = 2,
    backend: str = "local",
    address: str | None = None,
    steps: int | None = None,
    seeds: Sequence[int] | None = None,
    figures: bool = True,
    progress: bool = True,
    trusted: bool = False,
) -> ComparisonResult:
    """Run (or resume) a comparison and write every output; see the module docstring.
    ``agents=None`` runs the env suite's default agents. The settings and every env and agent
    preset are checked before the first episode runs
    (:func:`smppi_gym.runner.checks.check_specs`): a bad value raises ``ValueError``/
    ``TypeError`` naming the file and the key. ``out`` holding another run's episodes raises
    :class:`~smppi_gym.runner.outputs.OutputConflict`, ``out`` in use by another run
    :class:`~smppi_gym.runner.outputs.FolderInUse` (both ``ValueError``), before anything
    runs. Agents that run code from a file (``kind = "python"``, a full SB3 model archive) need
    ``trusted=True``."""
    preset = env_preset if isinstance(env_preset, EnvPreset) else load_env_preset(env_preset)
    agents = default_agents(preset.env_id) if agents is None else agents
    check_execution(backend, address, workers)
    specs = check_specs(
        make_specs(preset, agents, steps=steps, seeds=seeds), preset.origin, trusted=trusted
    )
    out = Path(out)
    with locked(out):
        make_folder(out)
        previous = _listed_outputs(out)
        start = time.perf_counter()
        finished, failures, ran = run_episodes(
            specs,
            out / "episodes",
            backend=backend,
            workers=workers,
            address=address,
            progress=progress,
            check=False,
            trusted=trusted,
        )
        table = markdown_table(finished)
        alerts = nonfinite_warnings(finished)
        for line in alerts:
            warnings.warn(line, NonFiniteCommandsWarning, stacklevel=2)
        written: list[str] = []
        if finished:
            write_csv(out / "episodes.csv", finished, preset.name)
            write_actions(out / "actions.npz", finished)
            written += ["episodes.csv", "actions.npz"]
            if figures:
                written += [p.name for p in plot_figures(finished, out)]
        summary = {
            "env_preset": preset.name,
            "env_id": preset.env_id,
            "agents": list(dict.fromkeys(s.agent_name for s in specs)),
            "episodes_planned": len(specs),
            "episodes_finished": len(finished),
            "episodes_run_now": ran,
            "backend": backend,
            "workers": workers,
            "wall_s_this_run": time.perf_counter() - start,
            "failures": failures,
            "warnings": alerts,
            "outputs": written,
            "per_agent": summarise(finished),
        }
        write_text(out / "table.md", table + "\n")
        write_text(out / "summary.json", json.dumps(summary, indent=2, default=float) + "\n")
        removed = remove_outputs(out, [n for n in previous if n not in written])
    skipped = len(specs) - ran - len(failures)
    return ComparisonResult(
        out, table, summary, ran, skipped, failures, alerts, outputs=written, removed=removed
    )


def _listed_outputs(out: Path) -> list[str]:
    """The outputs the last run in ``out`` listed in its ``summary.json`` (all of
    :data:`RESULT_FILES` when it lists none)."""
    try:
        listed = json.loads((out / "summary.json").read_text()).get("outputs")
    except (OSError, ValueError, AttributeError):
        listed = None
    if isinstance(listed, list) and all(isinstance(n, str) for n in listed):
        return listed
    return list(RESULT_FILES)
