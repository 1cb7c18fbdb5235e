"""Why pendulum runs fail (issue 12, item 3): what the pendulum does, and the controller or the
model.

:func:`classify` reads a run's theta and theta_dot traces (aligned with its per-step state
costs: ``costs[t]`` is the cost of the state before step t) by this rule, first match wins:

- ``success``: the authors' criterion holds (state cost < 0.1 for 300 consecutive steps).
- ``late``: the run ends inside an unbroken stretch of at least ``LATE_MIN`` (20) steps below
  the cost threshold, i.e. it is upright and settled when the cap cuts it off; more steps
  would very likely make it a success.
- ``stuck``: over the last ``TAIL`` (200) steps theta never enters the upper half
  (``|wrap(theta)| < pi/2``): the pendulum rests or rocks near the bottom.
- ``limit_cycle``: over those steps it enters both the upper and the lower half: it keeps
  swinging over or through the top without settling.
- ``other``: it stays in the upper half without settling (hovering off upright).

:func:`analyse` classifies every run of a finished study and replays each failing one twice
with the same seed, start and controller setting: with the analytic model (is it the
controller?) and with the online model's data replaced by an equally long exploratory data set
(uniform states and torques, fitted at the start, no online learning: is it the data?). It
writes ``failures.csv``, ``failures.md`` and, where one seed has an SMPPI success and an SMPPI
failure, ``pendulum_smppi_fail_vs_success.png`` (torque and theta over time).
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from smppi_gym.runner.backends import Execution
from smppi_gym.runner.episodes import EpisodeResult, load_episode
from smppi_gym.runner.specs import EpisodeSpec, agent_table, fingerprint
from smppi_gym.studies.pendulum import run_specs
from smppi_gym.suites.pendulum import SUCCESS_COST, success_step

CLASSES = ("success", "late", "stuck", "limit_cycle", "other")
TAIL = 200
LATE_MIN = 20


def classify(theta: np.ndarray, theta_dot: np.ndarray, costs: np.ndarray, tail: int = TAIL) -> str:
    """The class of one run (module docstring) from its traces, each ``(N,)``."""
    if success_step(costs) >= 0:
        return "success"
    below = np.asarray(costs) < SUCCESS_COST
    trailing = len(below) - (np.flatnonzero(~below)[-1] + 1 if (~below).any() else 0)
    if trailing >= LATE_MIN:
        return "late"
    upper = np.abs((np.asarray(theta[-tail:]) + np.pi) % (2 * np.pi) - np.pi) < np.pi / 2
    if not upper.any():
        return "stuck"
    return "limit_cycle" if not upper.all() else "other"


@dataclass(frozen=True)
class FailureRow:
    """A failing run, its class and the two replays' outcomes (steps to success, -1: none)."""

    method: str
    seed: int
    theta_dot0: float
    kind: str
    final_torque_mean: float
    analytic_steps: int
    explored_steps: int


def replay_specs(spec: EpisodeSpec) -> tuple[EpisodeSpec, EpisodeSpec]:
    """The analytic-model and the exploratory-data replays of ``spec`` (same seed, start and
    controller overrides)."""
    base = dict(spec.table_updates)
    explored = dict(base, training={"exploration_transitions": spec.steps, "learn_online": False})
    out = []
    for name, updates in (("analytic", dict(base, model="analytic")), ("explored", explored)):
        new = replace(spec, episode_id=f"{spec.episode_id}__{name}", table_updates=updates)
        out.append(replace(new, fingerprint=fingerprint(agent_table(new))))
    return out[0], out[1]


def _traces(ep: EpisodeResult) -> tuple[np.ndarray, np.ndarray]:
    if ep.states is None:
        raise ValueError(f"{ep.spec.episode_id}: the episode has no states to classify")
    states = ep.states[: len(ep.costs)]
    return states[:, 0], states[:, 1]


def analyse(out_dir: Path, execution: Execution) -> list[FailureRow]:
    """Classify the runs in ``out_dir/episodes``, replay the failing ones (resumable from
    ``out_dir/replay_episodes``) and write the outputs of the module docstring."""
    episodes = [load_episode(p) for p in sorted((out_dir / "episodes").glob("*.npz"))]
    kinds = {ep.spec.episode_id: classify(*_traces(ep), ep.costs) for ep in episodes}
    failing = [ep for ep in episodes if kinds[ep.spec.episode_id] != "success"]
    replays = [s for ep in failing for s in replay_specs(ep.spec)]
    folder = out_dir / "replay_episodes"
    if replays:
        run_specs(replays, folder, execution)
    by_id = {
        s.episode_id: success_step(load_episode(folder / f"{s.episode_id}.npz").costs)
        for s in replays
    }
    rows = [
        FailureRow(
            method=ep.spec.agent,
            seed=ep.spec.seed,
            theta_dot0=float(ep.spec.options.get("theta_dot", np.nan)),
            kind=kinds[ep.spec.episode_id],
            final_torque_mean=float(ep.actions[-TAIL:, 0].mean()),
            analytic_steps=by_id[f"{ep.spec.episode_id}__analytic"],
            explored_steps=by_id[f"{ep.spec.episode_id}__explored"],
        )
        for ep in failing
    ]
    write_failures(out_dir, rows, kinds)
    plot_fail_vs_success(episodes, kinds, out_dir / "pendulum_smppi_fail_vs_success.png")
    return rows


def write_failures(out_dir: Path, rows: Sequence[FailureRow], kinds: dict[str, str]) -> None:
    """``failures.csv`` (one row per failing run) and ``failures.md`` (the class counts per
    method, then the failing runs with their replays)."""
    with (out_dir / "failures.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=[fl for fl in FailureRow.__dataclass_fields__])
        writer.writeheader()
        writer.writerows(asdict(r) for r in rows)
    counts: dict[str, dict[str, int]] = {}
    for episode_id, kind in kinds.items():
        method = episode_id.split("__")[0]
        counts.setdefault(method, dict.fromkeys(CLASSES, 0))[kind] += 1
    md = ["| method | " + " | ".join(CLASSES) + " |", "|---|" + "---|" * len(CLASSES)]
    md += [f"| {m} | " + " | ".join(str(c[k]) for k in CLASSES) + " |" for m, c in counts.items()]
    md += [
        "",
        "| method | seed | theta_dot0 | class | mean torque, last 200 steps | analytic model "
        "| exploratory data |",
        "|---|---|---|---|---|---|---|",
    ]
    step = lambda n: f"yes ({n})" if n >= 0 else "no"  # noqa: E731
    md += [
        f"| {r.method} | {r.seed} | {r.theta_dot0:+.0f} | {r.kind} | {r.final_torque_mean:+.2f} "
        f"| {step(r.analytic_steps)} | {step(r.explored_steps)} |"
        for r in rows
    ]
    (out_dir / "failures.md").write_text("\n".join(md) + "\n")


def fail_vs_success_pair(
    episodes: Sequence[EpisodeResult], kinds: dict[str, str], method: str = "smppi"
) -> tuple[EpisodeResult, EpisodeResult] | None:
    """A failing and a succeeding run of ``method`` on the same seed (the first such seed)."""
    runs = [ep for ep in episodes if ep.spec.agent == method]
    for seed in sorted({ep.spec.seed for ep in runs}):
        fail = [
            ep for ep in runs if ep.spec.seed == seed and kinds[ep.spec.episode_id] != "success"
        ]
        ok = [ep for ep in runs if ep.spec.seed == seed and kinds[ep.spec.episode_id] == "success"]
        if fail and ok:
            return fail[0], ok[0]
    return None


def plot_fail_vs_success(
    episodes: Sequence[EpisodeResult], kinds: dict[str, str], path: Path
) -> bool:
    """Torque and wrapped theta over time of :func:`fail_vs_success_pair`; False (no file)
    when no seed has both."""
    pair = fail_vs_success_pair(episodes, kinds)
    if pair is None:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(11, 6), sharex=True)
    for ep in pair:
        theta, _ = _traces(ep)
        t = np.arange(len(ep.costs)) / ep.sample_rate
        label = (
            f"{kinds[ep.spec.episode_id]}: seed {ep.spec.seed}, "
            f"theta_dot0 {ep.spec.options.get('theta_dot', np.nan):+.0f}"
        )
        axes[0].plot(t, ep.actions[:, 0], lw=0.9, label=label)
        axes[1].plot(t, (theta + np.pi) % (2 * np.pi) - np.pi, lw=0.9, label=label)
    axes[0].set_ylabel("applied torque (N m)")
    axes[1].set_ylabel("theta, wrapped (rad)")
    axes[1].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"SMPPI, one failing and one succeeding run on seed {pair[0].spec.seed}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True
