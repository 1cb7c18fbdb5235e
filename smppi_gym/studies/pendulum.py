"""The paper's pendulum study (section IV): every method x initial velocity x seed, online model.

Each episode runs the full step budget (no stop at success) so cost curves compare. The study is
a generator of episode specs for the comparison runner (:mod:`smppi_gym.runner`): episodes are
kept in ``OUT/episodes/`` (``OUT/tuning_episodes/`` for the grid) and skipped on a rerun, a
failing one is reported by id, and the runner's backends run them. Success is the
authors' criterion: the state cost stays below 0.1 for 300 consecutive steps; ``steps_to_success``
is the step at which that window starts. Smoothness metrics are those of :mod:`smppi_gym.metrics`
on the applied torque, normalised by the torque range (4 N m).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from smppi_gym.presets import EnvPreset
from smppi_gym.runner.backends import Execution
from smppi_gym.runner.episodes import EpisodeResult
from smppi_gym.runner.outputs import (
    EpisodesFailed,
    locked,
    make_folder,
    remove_outputs,
    save_figure,
    write_atomic,
    write_text,
)
from smppi_gym.runner.provenance import PRESET_TUNING, provenance
from smppi_gym.runner.specs import EpisodeSpec
from smppi_gym.runner.specs import make_specs as runner_specs
from smppi_gym.suites.pendulum import success_step

REQUIRED_METHODS = ("mppi", "mppi_action_cost", "mppi_sgf_noise", "mppi_sgf_control", "smppi")
EXTRA_METHODS = ("smppi_no_omega", "smppi_offset", "smppi_last_action")
ITERATION_STEPS = 20

STUDY_FILES = ("episodes.csv", "costs.npz", "table.md")
FIGURES = "pendulum_costs_*.png"
"""The study's outputs in its folder (:func:`run_study`)."""

BEYOND_PAPER = ("smppi_explore",)
"""Variants beyond the paper, each in its own row (the paper's rows stay as it defines them)."""
DEFAULT_METHODS = REQUIRED_METHODS + EXTRA_METHODS + BEYOND_PAPER


@dataclass(frozen=True)
class StudyRow:
    """One study episode as the study's table and CSV see it; the last four fields say which
    run it comes from (:mod:`smppi_gym.runner.provenance`)."""

    method: str
    label: str
    model: str
    seed: int
    theta_dot0: float
    success: bool
    steps_to_success: int
    total_cost: float
    mean_abs_diff: float
    total_variation: float
    smoothness_sm: float
    act_ms_median: float
    overrides: str
    scenario: str
    weights: str
    track_margin_m: float | str
    tuning: str


StudyEpisode = tuple[StudyRow, np.ndarray, np.ndarray]
"""A study row with the episode's per-step costs (N,) and applied torques (N,)."""


def study_row(episode: EpisodeResult, scenario: str = "", tuning: str = PRESET_TUNING) -> StudyRow:
    """The study's view of a runner episode: success by the authors' criterion and the
    smoothness of the torque normalised by its range (the runner's metrics); ``scenario`` (the
    env preset's name) and ``tuning`` as the study ran them."""
    spec = episode.spec
    step = success_step(episode.costs)
    return StudyRow(
        method=spec.agent,
        label=spec.label,
        model=str(spec.table_updates["model"]),
        seed=spec.seed,
        theta_dot0=float(spec.options.get("theta_dot", np.nan)),
        success=step >= 0,
        steps_to_success=step,
        total_cost=float(episode.costs.sum()),
        mean_abs_diff=float(episode.metrics["mean_abs_diff"][0]),
        total_variation=float(episode.metrics["total_variation"][0]),
        smoothness_sm=float(episode.metrics["smoothness_sm"][0]),
        act_ms_median=float(np.median(episode.act_seconds) * 1e3),
        overrides=json.dumps(spec.table_updates.get("config", {}), sort_keys=True),
        **provenance(spec, scenario, tuning),
    )


def make_specs(
    preset: EnvPreset,
    methods: Sequence[str],
    models: Sequence[str],
    seeds: Sequence[int],
    steps: int | None = None,
    overrides: dict[str, dict[str, Any]] | None = None,
    *,
    tag: str = "",
) -> list[EpisodeSpec]:
    """Runner specs for model x method x seed x initial velocity, full step budget each
    (``stop_on_done=False``); ``overrides[method]`` replace controller config fields."""
    specs: list[EpisodeSpec] = []
    for model in models:
        for m in methods:
            updates = {"model": model, "config": dict((overrides or {}).get(m, {}))}
            specs += runner_specs(
                preset,
                [m],
                steps=steps,
                seeds=seeds,
                table_updates={m: updates},
                tag=f"__{model}{tag}",
                stop_on_done=False,
            )
    return specs


def run_specs(
    specs: Sequence[EpisodeSpec],
    folder: Path,
    execution: Execution,
    source: str = "env preset",
    *,
    scenario: str = "",
    tuning: str = PRESET_TUNING,
) -> list[StudyEpisode]:
    """Check the specs (:func:`~smppi_gym.runner.checks.check_specs`, errors naming ``source``,
    the env preset's file, or the agent preset's), then run (or resume from ``folder``) them on
    the comparison runner with ``execution``'s backend;
    :class:`~smppi_gym.runner.outputs.EpisodesFailed` naming the failed episodes if any
    failed. The rows carry ``scenario`` (the env preset's name) and ``tuning``
    (:func:`~smppi_gym.runner.provenance.tuning_label`)."""
    episodes, failures, _ = execution.run(specs, folder, source=source)
    if failures:
        listed = "; ".join(f"{f['episode_id']}: {f['error']}" for f in failures)
        raise EpisodesFailed(f"{len(failures)} study episode(s) failed: {listed}")
    return [(study_row(ep, scenario, tuning), ep.costs, ep.actions[:, 0]) for ep in episodes]


def write_csv(path: Path, results: Sequence[StudyRow]) -> None:
    """One row per study episode, written atomically."""
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=list(asdict(results[0]).keys()))
    writer.writeheader()
    for r in results:
        writer.writerow(asdict(r))
    write_text(path, text.getvalue())


def markdown_table(results: Sequence[StudyRow], model: str) -> str:
    """Methods x initial velocity: successes / seeds and mean steps to success; plus the totals."""
    rows = [r for r in results if r.model == model]
    methods = list(dict.fromkeys(r.method for r in rows))
    velocities = sorted({r.theta_dot0 for r in rows})
    header = "| method | " + " | ".join(f"{v:+.0f}" for v in velocities)
    header += " | successes | steps to success | total cost | mean abs da | Sm |"
    lines = [header, "|" + "---|" * (len(velocities) + 6)]
    for m in methods:
        mr = [r for r in rows if r.method == m]
        cells = []
        for v in velocities:
            vr = [r for r in mr if r.theta_dot0 == v]
            ok = [r.steps_to_success for r in vr if r.success]
            cell = f"{len(ok)}/{len(vr)}"
            cells.append(cell + (f" ({np.mean(ok):.0f})" if ok else ""))
        steps_ok = [r.steps_to_success for r in mr if r.success]
        costs = [r.total_cost for r in mr]
        da = [r.mean_abs_diff for r in mr]
        sm = [r.smoothness_sm for r in mr]
        lines.append(
            f"| {mr[0].label} | "
            + " | ".join(cells)
            + f" | {sum(r.success for r in mr)}/{len(mr)}"
            + (f" | {np.mean(steps_ok):.0f} ± {np.std(steps_ok):.0f}" if steps_ok else " | -")
            + f" | {np.mean(costs):.0f} ± {np.std(costs):.0f}"
            + f" | {np.mean(da):.4f} ± {np.std(da):.4f} | {np.mean(sm):.5f} ± {np.std(sm):.5f} |"
        )
    return "\n".join(lines)


def seed_table(results: Sequence[StudyRow], model: str) -> str:
    """One row per method and seed: successes / initial velocities (mean steps to success),
    total cost and mean |da| over that seed's runs."""
    rows = [r for r in results if r.model == model]
    lines = [
        "| method | seed | successes (mean steps) | total cost | mean abs da |",
        "|---|---|---|---|---|",
    ]
    for m in dict.fromkeys(r.method for r in rows):
        for seed in sorted({r.seed for r in rows if r.method == m}):
            sr = [r for r in rows if r.method == m and r.seed == seed]
            ok = [r.steps_to_success for r in sr if r.success]
            cell = f"{len(ok)}/{len(sr)}" + (f" ({np.mean(ok):.0f})" if ok else "")
            lines.append(
                f"| {sr[0].label} | {seed} | {cell} | {sum(r.total_cost for r in sr):.0f} "
                f"| {np.mean([r.mean_abs_diff for r in sr]):.4f} |"
            )
    return "\n".join(lines)


def plot_costs(
    results: Sequence[StudyEpisode],
    model: str,
    path: Path,
    methods: Sequence[str] | None = None,
) -> None:
    """The paper's figure: the state cost averaged over each 20-step iteration, log y clamped at
    0.01; one panel per initial velocity plus one over all runs, one line per method.

    With several seeds the line is the median over runs and the band spans the best and the
    worst run, so a single stuck run shows as a band rather than shifting a mean.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [(r, c) for r, c, _ in results if r.model == model]
    present = {r.method for r, _ in rows}
    methods = [m for m in (methods or dict.fromkeys(r.method for r, _ in rows)) if m in present]
    labels = {r.method: r.label for r, _ in rows}
    velocities = sorted({r.theta_dot0 for r, _ in rows})
    fig, axes = plt.subplots(2, 4, figsize=(16, 7), sharey=True)
    panels = [*velocities, None]
    for ax, v in zip(axes.flat, panels, strict=False):
        for m in methods:
            curves = [
                _per_iteration(c)
                for r, c in rows
                if r.method == m and (v is None or r.theta_dot0 == v)
            ]
            length = min(len(c) for c in curves)
            stack = np.maximum(np.array([c[:length] for c in curves]), 0.01)
            x = np.arange(length)
            (line,) = ax.plot(x, np.median(stack, axis=0), label=labels[m], lw=1.4)
            if len(curves) > 1:
                ax.fill_between(x, stack.min(0), stack.max(0), color=line.get_color(), alpha=0.12)
        ax.set_yscale("log")
        ax.set_ylim(0.008, 30)
        ax.set_title("all runs" if v is None else f"theta_dot0 = {v:+.0f} rad/s")
        ax.set_xlabel(f"iteration ({ITERATION_STEPS} steps)")
        ax.grid(alpha=0.3)
    for ax in axes[:, 0]:
        ax.set_ylabel("state cost per iteration")
    for ax in axes.flat[len(panels) :]:
        ax.set_visible(False)
    axes.flat[len(panels) - 1].legend(fontsize=8, loc="upper right")
    fig.suptitle(
        f"Pendulum swing-up, {model} model: median over runs, band = best to worst run "
        "(clamped at 0.01)"
    )
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


def load_study(out_dir: Path) -> list[StudyEpisode]:
    """Read back ``episodes.csv`` and ``costs.npz`` of a finished study (to redraw its outputs)."""
    types = {f.name: f.type for f in dataclasses.fields(StudyRow)}
    with (out_dir / "episodes.csv").open() as f:
        rows = list(csv.DictReader(f))
    arrays = np.load(out_dir / "costs.npz")
    out = []
    for row in rows:
        values: dict[str, Any] = {}
        for key, text in row.items():
            kind = types[key]
            values[key] = (
                text == "True"
                if kind == "bool"
                else (int(text) if kind == "int" else float(text) if kind == "float" else text)
            )
        r = StudyRow(**values)
        key = f"{r.model}/{r.method}/seed{r.seed}/v{r.theta_dot0:+.0f}"
        out.append((r, arrays[f"{key}/costs"], arrays[f"{key}/actions"]))
    return out


def write_outputs(out: Sequence[StudyEpisode], out_dir: Path) -> None:
    """``table.md`` (methods x velocities, then one row per method and seed) and the figures:
    the five required methods, then SMPPI beside its variants and those beyond the paper."""
    results = [r for r, _, _ in out]
    models = list(dict.fromkeys(r.model for r in results))
    md = []
    for model in models:
        md.append(f"### {model} model\n\n" + markdown_table(results, model) + "\n")
        md.append(f"#### {model} model, per seed\n\n" + seed_table(results, model) + "\n")
        plot_costs(out, model, out_dir / f"pendulum_costs_{model}.png", REQUIRED_METHODS)
        variants = (*EXTRA_METHODS, *BEYOND_PAPER)
        if any(r.method in variants for r in results if r.model == model):
            plot_costs(
                out,
                model,
                out_dir / f"pendulum_costs_{model}_smppi_variants.png",
                ("smppi", *variants),
            )
    write_text(out_dir / "table.md", "\n".join(md))


def _per_iteration(costs: np.ndarray) -> np.ndarray:
    n = len(costs) // ITERATION_STEPS
    return costs[: n * ITERATION_STEPS].reshape(n, ITERATION_STEPS).mean(axis=1)


def run_study(
    preset: EnvPreset,
    out_dir: Path,
    *,
    methods: Sequence[str] = DEFAULT_METHODS,
    models: Sequence[str] = ("online_mlp",),
    seeds: Sequence[int] | None = None,
    steps: int | None = None,
    execution: Execution | None = None,
    overrides: dict[str, dict[str, float]] | None = None,
    tuning: str = PRESET_TUNING,
) -> list[StudyRow]:
    """Run the study (on ``execution``, default 2 local workers) and write ``episodes.csv``,
    ``costs.npz``, ``table.md`` and the figure(s), holding ``out_dir``'s lock. When episodes
    fail, the outputs an earlier run wrote there are removed (they would describe another
    run) and :class:`~smppi_gym.runner.outputs.EpisodesFailed` is raised. ``tuning`` names
    where ``overrides`` come from (the tuning file; the rows' ``tuning`` column)."""
    specs = make_specs(preset, methods, models, seeds or preset.seeds, steps, overrides)
    with locked(out_dir):
        try:
            out = run_specs(
                specs,
                out_dir / "episodes",
                execution or Execution(),
                source=preset.origin,
                scenario=preset.name,
                tuning=tuning,
            )
        except EpisodesFailed:
            remove_outputs(out_dir, [*STUDY_FILES, *(p.name for p in out_dir.glob(FIGURES))])
            raise
        make_folder(out_dir)
        results = [r for r, _, _ in out]
        write_csv(out_dir / "episodes.csv", results)
        arrays: dict[str, np.ndarray] = {}
        for r, costs, actions in out:
            key = f"{r.model}/{r.method}/seed{r.seed}/v{r.theta_dot0:+.0f}"
            arrays[f"{key}/costs"], arrays[f"{key}/actions"] = costs, actions
        write_atomic(
            out_dir / "costs.npz",
            lambda f: np.savez_compressed(f, **arrays),  # type: ignore[arg-type]
        )
        for old in out_dir.glob(FIGURES):  # a model or variant this run has not: not its figure
            old.unlink()
        write_outputs(out, out_dir)
    return results
