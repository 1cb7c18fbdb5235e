"""Why pendulum runs fail: what the pendulum does, and the controller or the model.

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
writes ``failures.csv``, ``failures.md`` and ``pendulum_smppi_fail_vs_success.png`` (torque and
theta over time of a failing and a succeeding SMPPI run with the same seed and setting: from
the study's runs, or, when SMPPI never fails there, from its tuning runs, which the note at the
end of ``failures.md`` then says).
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from smppi_gym.runner.backends import Execution
from smppi_gym.runner.episodes import EpisodeResult, load_episode
from smppi_gym.runner.outputs import save_figure, write_text
from smppi_gym.runner.specs import EpisodeSpec, agent_table, fingerprint
from smppi_gym.studies.pendulum import run_specs, study_row
from smppi_gym.suites.pendulum import SUCCESS_COST, success_step

CLASSES = ("success", "late", "stuck", "limit_cycle", "other")
FAIL_VS_SUCCESS = "pendulum_smppi_fail_vs_success.png"
FIGURE_METHOD = "smppi"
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


def replay_outcomes(
    specs: Sequence[EpisodeSpec], out_dir: Path, execution: Execution
) -> dict[str, tuple[int, int]]:
    """Run both replays of each spec (:func:`replay_specs`; resumable from
    ``out_dir/replay_episodes``): episode id -> steps to success of the analytic-model and of
    the exploratory-data replay (-1: no success)."""
    replays = [r for spec in specs for r in replay_specs(spec)]
    folder = out_dir / "replay_episodes"
    if replays:
        run_specs(replays, folder, execution)
    steps = {
        r.episode_id: success_step(load_episode(folder / f"{r.episode_id}.npz").costs)
        for r in replays
    }
    return {
        s.episode_id: (steps[f"{s.episode_id}__analytic"], steps[f"{s.episode_id}__explored"])
        for s in specs
    }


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
    outcomes = replay_outcomes([ep.spec for ep in failing], out_dir, execution)
    rows = [
        FailureRow(
            method=ep.spec.agent,
            seed=ep.spec.seed,
            theta_dot0=float(ep.spec.options.get("theta_dot", np.nan)),
            kind=kinds[ep.spec.episode_id],
            final_torque_mean=float(ep.actions[-TAIL:, 0].mean()),
            analytic_steps=outcomes[ep.spec.episode_id][0],
            explored_steps=outcomes[ep.spec.episode_id][1],
        )
        for ep in failing
    ]
    write_failures(out_dir, rows, kinds, _figure_note(out_dir, episodes, kinds, execution))
    return rows


def _figure_note(
    out_dir: Path, episodes: Sequence[EpisodeResult], kinds: dict[str, str], execution: Execution
) -> str:
    """Draw :data:`FAIL_VS_SUCCESS` and say which runs it shows; a failing tuning run is
    replayed like the study's (into ``out_dir/replay_episodes``) and the note gives both
    outcomes."""
    found = smppi_pair(out_dir, episodes, kinds)
    if found is None:
        return f"No `{FAIL_VS_SUCCESS}`: no SMPPI run failed, in the study or in its tuning runs."
    pair, pair_kinds, where = found
    plot_fail_vs_success(pair, pair_kinds, where, out_dir / FAIL_VS_SUCCESS)
    bad, good = (ep.spec.episode_id for ep in pair)
    note = f"`{FAIL_VS_SUCCESS}`: SMPPI runs `{bad}` ({pair_kinds[bad]}) and `{good}` (success), "
    note += f"from {where}."
    if bad in kinds:  # a study run: its replays are in the table above
        return note
    analytic, explored = replay_outcomes([pair[0].spec], out_dir, execution)[bad]
    return (
        f"{note} Its replays (success, steps to it): analytic model {_outcome(analytic)}, "
        f"exploratory data {_outcome(explored)}."
    )


def _outcome(steps: int) -> str:
    return f"yes ({steps})" if steps >= 0 else "no"


def write_failures(
    out_dir: Path, rows: Sequence[FailureRow], kinds: dict[str, str], note: str = ""
) -> None:
    """``failures.csv`` (one row per failing run) and ``failures.md`` (the class counts per
    method, then the failing runs with their replays, then ``note``)."""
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
    md += [
        f"| {r.method} | {r.seed} | {r.theta_dot0:+.0f} | {r.kind} | {r.final_torque_mean:+.2f} "
        f"| {_outcome(r.analytic_steps)} | {_outcome(r.explored_steps)} |"
        for r in rows
    ]
    if note:
        md += ["", note]
    write_text(out_dir / "failures.md", "\n".join(md) + "\n")


def _run_group(ep: EpisodeResult) -> str:
    """The episode id without its start (``__o<i>``): method, model, grid point if any, seed."""
    return ep.spec.episode_id.rsplit("__o", 1)[0]


def fail_vs_success_pair(
    episodes: Sequence[EpisodeResult], kinds: dict[str, str], method: str = FIGURE_METHOD
) -> tuple[EpisodeResult, EpisodeResult] | None:
    """A failing and a succeeding run of ``method`` with the same seed and setting (the first
    such seed, or seed and grid point for tuning runs), or None."""
    groups: dict[str, list[EpisodeResult]] = {}
    for ep in episodes:
        if ep.spec.agent == method:
            groups.setdefault(_run_group(ep), []).append(ep)
    for _, runs in sorted(groups.items()):
        fail = [ep for ep in runs if kinds[ep.spec.episode_id] != "success"]
        ok = [ep for ep in runs if kinds[ep.spec.episode_id] == "success"]
        if fail and ok:
            return fail[0], ok[0]
    return None


def smppi_pair(
    out_dir: Path, episodes: Sequence[EpisodeResult], kinds: dict[str, str]
) -> tuple[tuple[EpisodeResult, EpisodeResult], dict[str, str], str] | None:
    """The SMPPI pair of the study's runs, else (SMPPI never failing there) of its tuning runs
    in ``out_dir/tuning_episodes``, with the classes and where it comes from."""
    pair = fail_vs_success_pair(episodes, kinds)
    if pair is not None:
        return pair, kinds, "the study's runs"
    paths = sorted((out_dir / "tuning_episodes").glob(f"{FIGURE_METHOD}__*.npz"))
    tuning = [load_episode(p) for p in paths]
    tuning_kinds = {ep.spec.episode_id: classify(*_traces(ep), ep.costs) for ep in tuning}
    pair = fail_vs_success_pair(tuning, tuning_kinds)
    if pair is None:
        return None
    setting = study_row(pair[0]).overrides
    return pair, tuning_kinds, f"the tuning runs (SMPPI never failed in the study), at {setting}"


def plot_fail_vs_success(
    pair: tuple[EpisodeResult, EpisodeResult], kinds: dict[str, str], where: str, path: Path
) -> None:
    """Torque and wrapped theta over time of a failing and a succeeding run (``pair``, from
    :func:`smppi_pair`); ``where`` goes in the title."""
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
    fig.suptitle(
        f"SMPPI, one failing and one succeeding run on seed {pair[0].spec.seed}\nfrom {where}",
        fontsize=10,
    )
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
