"""The paper's kart study (section V): every smoothing method, SAC and the reference driver on
the validation friction, 5 laps, the off-track rule, several seeds, the learned model and the
oracle as a control (``smppi-gym kart-study``; the protocol is in ``docs/kart_study.md``).

The study is a generator of episode specs for the comparison runner (:mod:`smppi_gym.runner`):
episodes are kept in ``OUT/<scenario>/episodes/`` (``OUT/<scenario>/tuning_episodes/`` for the
grid) and skipped on a rerun, a failing one is reported by id and left out of the table, and the
runner's backends (local processes or Ray) run them. Tuning is fair: every MPC method gets the
same grid (:data:`TUNING_GRID`) on ``envs/kart_tuning.toml`` (another friction, seeds disjoint
from the reported ones), ranked by the score declared in :func:`tuning_score` or, with the
``smooth`` rule of :data:`TUNING_RULES`, by smoothness among the near-fastest points.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from smppi_gym.envs.kart.vehicle import VehicleParams
from smppi_gym.presets import EnvPreset, agent_kind, load_agent_preset, load_env_preset
from smppi_gym.runner.backends import run_episodes
from smppi_gym.runner.episodes import EpisodeResult
from smppi_gym.runner.outputs import EpisodesFailed, remove_outputs, write_csv, write_text
from smppi_gym.runner.provenance import GRID_TUNING, provenance, tuning_label
from smppi_gym.runner.specs import EpisodeSpec, check_seeds, check_steps
from smppi_gym.runner.specs import make_specs as runner_specs
from smppi_gym.studies.kart_report import gif_end_s, gif_pair, markdown_table, write_figures
from smppi_gym.suites.kart import corner_extremes
from smppi_gym.suites.kart_figures import CORNERS

STUDY_ENV_ID = "smppi_gym/KartTrack-v0"
MPC_METHODS = (
    "mppi",
    "mppi_sgf_noise",
    "mppi_sgf_control",
    "mppi_action_cost",
    "smppi_no_omega",
    "smppi",
)
BASELINES = ("sac", "reference_driver")
METHODS = MPC_METHODS + BASELINES
MODELS = ("learned", "oracle")
STUDY_PRESETS = {
    "validation": "kart_study",
    "appendix": "kart_study_appendix",
    "rain": "kart_rain",
    "low": "kart_low",
}
TUNING_PRESET = "kart_tuning"
OUTPUTS = ("episodes.csv", "table.md", "kart_*.png", "kart_mppi_smppi.gif")
"""What :func:`run_study` writes in ``OUT/<scenario>/`` (names and glob patterns)."""
TUNING_OUTPUTS = ("tuning.csv", "tuning*.json")
"""What :func:`tune` writes there."""
V_REF = {"validation": 40.0 / 3.6, "appendix": 60.0 / 3.6, "rain": 40.0 / 3.6, "low": 40.0 / 3.6}
"""The reference speed (m/s) of each scenario: the cost's v_ref, the MPC's initial action and
prior mean, and the reference driver's v_max."""
ORACLE_SAMPLES = 2000
"""K of the oracle rows: the plant's twin is ~5x dearer per sample than the MLP
(docs/kart_study.md, "Wall time")."""

# The fair tuning grid, the same for every MPC method: a noise standard-deviation multiplier
# (Sigma scales by its square; for SMPPI the derivative noise) and a temperature multiplier
# (lambda = 15 and 150: with K = 10000 and a 10000-per-step track penalty the weights are nearly
# one-hot at 15, so only a larger lambda averages more samples). Six settings.
TUNING_GRID: tuple[dict[str, float], ...] = tuple(
    {"noise_scale": s, "temperature_scale": t}
    for s, t in itertools.product((0.5, 1.0, 2.0), (1.0, 10.0))
)
TUNING_SCORE = (
    "summed over the tuning seeds: most laps, then fewest resets, then the shortest mean lap "
    "time, then the longest progress along the centre line (declared before the run)"
)
ACTION_SPAN = np.asarray(VehicleParams().action_high) - np.asarray(VehicleParams().action_low)
"""The range of each action dimension, (steering-wheel rad, desired speed m/s): 16, 30."""
LAP_TIME_TOLERANCE = 0.02
"""The ``smooth`` rule's band: lap times within 2 % of the best clean point's count as equal."""
TUNING_RULES: dict[str, str] = {
    "lap-time": TUNING_SCORE,
    "smooth": (
        "the lap-time rule's laps and resets first; among the points that tie on both, every "
        f"one whose mean lap time is within {LAP_TIME_TOLERANCE:.0%} of the fastest's counts as "
        "equally fast, and the smoothest of them wins (sum over the action dimensions of mean "
        "|delta a| per step over the dimension's range), then the lap-time rule (declared after "
        "the lap-time rule's study had run and before this rule's)"
    ),
}
"""The ways :func:`tune` may pick a point from the same grid episodes (``--tuning-rule``):
``lap-time`` (:func:`tuning_score`, the protocol as first declared) or ``smooth``
(:func:`smoothness` breaks near-ties in lap time)."""


@dataclass(frozen=True)
class StudySize:
    """How big the study's episodes are, and the one protocol knob beyond the paper.

    ``None`` keeps the preset's value (for ``num_samples``: the preset's K,
    :data:`ORACLE_SAMPLES` for the oracle rows). ``track_margin`` (m) is the kart cost's
    ``track_margin`` for every MPC row: 0 is the paper's binary edge; a margin keeps the plans
    that far inside the edge (``--track-margin``; its episodes are kept apart by a tag).
    ``weights``: the learned rows plan with this shipped vehicle model (a stem in
    ``smppi_gym/models/weights/``, e.g. ``vehicle_mlp_mu``, the friction-aware one beyond the
    paper, which also sets the ``paper_mu`` observation); ``None``: the default model.
    ``compile_oracle``: the oracle rows ``torch.compile`` the plant's twin (about 2.5-3x faster
    per act on the CPU, the same trajectories up to float rounding; each worker compiles once,
    minutes on a small machine unless the compile cache is warm)."""

    laps: int = 5
    steps: int | None = None
    num_samples: int | None = None
    horizon: int | None = None
    tuning_steps: int | None = None
    track_margin: float = 0.0
    weights: str | None = None
    compile_oracle: bool = False
    smoke: bool = False
    """A smoke run (``--quick``): the table says so; its numbers are no result."""


QUICK = StudySize(laps=5, steps=150, num_samples=64, horizon=10, tuning_steps=60, smoke=True)
"""``--quick``: a smoke run (15 s of driving, K = 64, T = 10), for tests: every agent runs and
every output is written, but no lap can finish (one takes at least 91.4 s at 40 km/h)."""


def is_mpc(method: str) -> bool:
    """Whether the agent preset ``method`` is an MPC agent (it plans through a model)."""
    name, table = load_agent_preset(method, STUDY_ENV_ID)
    return agent_kind(table, name) == "mpc"


def study_preset(
    scenario: str, size: StudySize, seeds: Sequence[int] | None = None, *, tuning: bool = False
) -> EnvPreset:
    """The env preset the study runs: ``envs/kart_study.toml`` (or ``_appendix``,
    ``kart_rain.toml``, ``kart_low.toml``, or with ``tuning`` ``envs/kart_tuning.toml``) with
    ``size``'s laps and steps (the env's own step limit follows) and ``seeds`` (default: the
    preset's reporting or tuning seeds)."""
    if scenario not in STUDY_PRESETS:
        raise ValueError(f"scenario must be one of {list(STUDY_PRESETS)}, got {scenario!r}")
    if size.laps < 1:
        raise ValueError(f"laps must be a positive integer, got {size.laps}")
    if not (math.isfinite(size.track_margin) and size.track_margin >= 0.0):
        raise ValueError(f"track_margin must be a distance >= 0 m, got {size.track_margin}")
    check_steps(size.steps)
    check_steps(size.tuning_steps, "tuning_steps")
    check_seeds(seeds)
    preset = load_env_preset(TUNING_PRESET if tuning else STUDY_PRESETS[scenario])
    chosen_steps = size.tuning_steps if tuning else size.steps
    steps = int(preset.steps if chosen_steps is None else chosen_steps)
    kwargs = dict(preset.kwargs, max_episode_steps=steps)
    if not tuning:
        kwargs["n_laps"] = size.laps
    chosen = tuple(seeds) if seeds else (preset.tuning_seeds if tuning else preset.seeds)
    return replace(preset, kwargs=kwargs, steps=steps, seeds=chosen)


def grid_overrides(config: Mapping[str, Any], point: Mapping[str, float]) -> dict[str, Any]:
    """The controller-config overrides of one tuning-grid point on a preset's ``config``."""
    sigma = np.asarray(config["noise_sigma"], dtype=np.float64) * point["noise_scale"] ** 2
    return {
        "noise_sigma": sigma.tolist() if sigma.ndim else float(sigma),
        "temperature": float(config["temperature"]) * point["temperature_scale"],
    }


def learned_observation(weights: str) -> str:
    """The observation the shipped vehicle model ``weights`` (a stem) plans from: ``paper_mu``
    for a friction-aware one, else ``paper``."""
    from smppi_gym.models.vehicle_training import WEIGHTS_DIR

    path = WEIGHTS_DIR / f"{weights}.json"
    if not path.is_file():
        shipped = sorted(p.stem for p in WEIGHTS_DIR.glob("*.json"))
        raise ValueError(
            f"weights must be a shipped vehicle model, one of {shipped}; got {weights!r}"
        )
    return "paper_mu" if json.loads(path.read_text()).get("friction_input") else "paper"


def agent_updates(
    method: str,
    model: str,
    scenario: str,
    size: StudySize,
    config_overrides: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The table updates of one study agent: for an MPC method its ``model`` (the oracle also
    asks for the ``full`` observation and K = :data:`ORACLE_SAMPLES`), the scenario's v_ref on
    the cost and on the initial action / prior mean, ``size``'s K and T, then
    ``config_overrides`` (a grid point or the tuned values); the reference driver's v_max."""
    name, table = load_agent_preset(method, STUDY_ENV_ID)
    kind = agent_kind(table, name)
    v_ref = V_REF[scenario]
    if kind == "reference_driver":
        return {"v_max": v_ref}
    if kind != "mpc":
        return {}
    if model not in MODELS:
        raise ValueError(f"model must be one of {list(MODELS)}, got {model!r}")
    base = table["config"]
    config: dict[str, Any] = {}
    if model == "oracle":
        config["num_samples"] = min(int(base["num_samples"]), ORACLE_SAMPLES)
    if size.num_samples is not None:
        config["num_samples"] = size.num_samples
    if size.horizon is not None:
        config["horizon"] = size.horizon
    for key in ("prior_mean", "initial_action"):
        if key in base:
            config[key] = [float(base[key][0]), v_ref]
    config.update(config_overrides or {})
    cost: dict[str, Any] = {"v_ref": v_ref}
    if size.track_margin:
        cost["track_margin"] = float(size.track_margin)
    updates: dict[str, Any] = {"model": model, "config": config, "cost": cost}
    if model == "oracle":
        updates["env_kwargs"] = {"observation": "full"}
        if size.compile_oracle:
            updates["model_options"] = {"compile": True}
    elif size.weights is not None:
        updates["model_options"] = {"weights": size.weights}
        updates["env_kwargs"] = {"observation": learned_observation(size.weights)}
    return updates


def make_specs(
    preset: EnvPreset,
    methods: Sequence[str],
    models: Sequence[str],
    scenario: str,
    size: StudySize,
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
    *,
    tag: str = "",
) -> list[EpisodeSpec]:
    """Runner specs for method x model x seed; ``overrides["model/method"]`` are
    controller-config overrides (grid point or tuned).

    The baselines run once, without a model, on the first seed only: SAC (its policy's mean
    action) and the reference driver act deterministically, and the env is deterministic (the
    seed drives only an MPC's sampler), so further seeds would repeat the same run (they did:
    the held-out SAC gave 4 laps, 3 resets, 90.53 s on each of seeds 0-2)."""
    specs: list[EpisodeSpec] = []
    if size.track_margin:
        tag = f"__margin{size.track_margin:g}" + tag
    if size.weights is not None:
        tag = f"__{size.weights}" + tag
    for method in methods:
        mpc = is_mpc(method)
        for model in models if mpc else ("none",):
            extra = (overrides or {}).get(f"{model}/{method}")
            updates = agent_updates(method, model, scenario, size, extra)
            specs += runner_specs(
                preset,
                [method],
                seeds=None if mpc else preset.seeds[:1],
                table_updates={method: updates},
                tag=(f"__{model}" if mpc else "") + tag,
            )
    return specs


def _mean_abs_diff(actions: np.ndarray) -> list[float]:
    return (
        np.abs(np.diff(actions, axis=0)).mean(axis=0).tolist() if len(actions) > 1 else [0.0, 0.0]
    )


def episode_row(
    episode: EpisodeResult, scenario: str = STUDY_PRESETS["validation"], tuning: str = "preset"
) -> dict[str, Any]:
    """The study's view of one episode: the kart suite's scores (laps, resets, lap and corner
    times, slowest corner speed, max slip), per corner min speed (km/h) and max slip (deg),
    progress (m), mean |delta a| per action dimension in physical units, plan change (fraction
    of the action range, NaN for agents without a plan), the median act time, the config
    overrides and the run's provenance (:mod:`smppi_gym.runner.provenance`: ``scenario``, the
    env preset's name, the model weights, the cost's track margin and ``tuning``)."""
    from smppi_gym.envs.kart.core import OFF_TRACK_PENALTY
    from smppi_gym.suites.kart_study_figures import physical_actions

    spec, scores = episode.spec, episode.scores
    summary = episode.env_summary or {}
    row: dict[str, Any] = {
        "method": spec.agent,
        "label": spec.label,
        "model": str(spec.table_updates.get("model", "none")),
        "seed": spec.seed,
        "steps": len(episode.actions),
        **{k: scores[k] for k in ("laps", "resets", "lap_time_mean_s")},
        "lap_times_s": json.dumps([round(t, 3) for t in summary.get("lap_times", [])]),
        "reset_corners": json.dumps(
            [int(e["corner"]) for e in summary.get("off_track_events", [])]
        ),
        **{f"C{c}_s": scores[f"C{c}_s"] for c in CORNERS},
    }
    for key, value in corner_extremes(summary).items():
        row[key.replace("_mps", "_kmh")] = value * 3.6 if key.endswith("_mps") else value
    row["min_speed_kmh"] = scores["min_speed_mps"] * 3.6
    row["max_slip_deg"] = scores["max_slip_deg"]
    row["progress_m"] = float(-episode.costs.sum() + OFF_TRACK_PENALTY * scores["resets"])
    da = _mean_abs_diff(physical_actions(episode))
    row["da_steer_rad"], row["da_speed_mps"] = da
    row["plan_change_steer"], row["plan_change_speed"] = episode.metrics["plan_change"][:2]
    row["act_ms_median"] = float(np.median(episode.act_seconds) * 1e3)
    row["overrides"] = json.dumps(spec.table_updates.get("config", {}), sort_keys=True)
    row.update(provenance(spec, scenario, tuning))
    return row


def tuning_score(rows: Sequence[Mapping[str, Any]]) -> tuple[float, float, float, float]:
    """The tuning score of one grid point over its seeds' rows, smaller is better:
    ``(-laps, resets, mean lap time (inf without a lap), -progress)`` (:data:`TUNING_SCORE`)."""
    if not rows:
        raise ValueError("tuning_score needs at least one row")
    lap_times = [float(r["lap_time_mean_s"]) for r in rows if math.isfinite(r["lap_time_mean_s"])]
    return (
        -float(sum(r["laps"] for r in rows)),
        float(sum(r["resets"] for r in rows)),
        float(np.mean(lap_times)) if lap_times else math.inf,
        -float(sum(r["progress_m"] for r in rows)),
    )


def smoothness(rows: Sequence[Mapping[str, Any]]) -> float:
    """Mean over ``rows`` of the sum over the action dimensions of mean |delta a| per step
    divided by the dimension's range (16 rad of steering-wheel angle, 30 m/s of desired speed):
    0 for constant commands; a dimension that switches between its bounds on every step adds 1."""
    if not rows:
        raise ValueError("smoothness needs at least one row")
    span = ACTION_SPAN
    return float(np.mean([r["da_steer_rad"] / span[0] + r["da_speed_mps"] / span[1] for r in rows]))


def check_rule(rule: str) -> None:
    """``ValueError`` naming the rules unless ``rule`` is one of :data:`TUNING_RULES`."""
    if rule not in TUNING_RULES:
        raise ValueError(f"tuning rule must be one of {list(TUNING_RULES)}, got {rule!r}")


def choose_point(points: Mapping[int, Sequence[Mapping[str, Any]]], rule: str = "lap-time") -> int:
    """The grid index that ``rule`` (a key of :data:`TUNING_RULES`) picks from each point's
    tuning rows (``{grid index: rows over the tuning seeds}``)."""
    check_rule(rule)
    if not points:
        raise ValueError("choose_point needs at least one grid point")
    scores = {k: tuning_score(rows) for k, rows in points.items()}
    best = min(scores, key=lambda k: scores[k])
    if rule == "lap-time" or not math.isfinite(scores[best][2]):
        return best
    limit = scores[best][2] * (1.0 + LAP_TIME_TOLERANCE)
    band = [k for k, v in scores.items() if v[:2] == scores[best][:2] and v[2] <= limit]
    return min(band, key=lambda k: (smoothness(points[k]), scores[k]))


def _run(
    specs: Sequence[EpisodeSpec],
    folder: Path,
    workers: int,
    backend: str,
    progress: bool,
    outputs: Sequence[str] = (),
    trusted: bool = False,
) -> tuple[list[EpisodeResult], list[dict[str, str]]]:
    """Check the specs, then run (or resume from ``folder``) them;
    :class:`~smppi_gym.runner.outputs.EpisodesFailed` only if every one failed, after removing
    the ``outputs`` (file names or glob patterns in ``folder``'s parent) an earlier run wrote
    (they would describe another run). ``trusted``: allow agents that run code from files (see
    :func:`run_episodes`)."""
    episodes, failures, _ = run_episodes(
        specs, folder, workers=workers, backend=backend, progress=progress, trusted=trusted
    )
    if failures and not episodes:
        for pattern in outputs:
            remove_outputs(folder.parent, [p.name for p in folder.parent.glob(pattern)])
        listed = "; ".join(f"{f['episode_id']}: {f['error']}" for f in failures)
        raise EpisodesFailed(f"every study episode failed: {listed}")
    return episodes, failures


def tune(
    out: Path,
    *,
    scenario: str = "validation",
    methods: Sequence[str] = MPC_METHODS,
    models: Sequence[str] = ("learned",),
    size: StudySize = StudySize(),
    seeds: Sequence[int] | None = None,
    workers: int = 2,
    backend: str = "local",
    progress: bool = True,
    rule: str = "lap-time",
    trusted: bool = False,
) -> dict[str, Any]:
    """Run :data:`TUNING_GRID` for every MPC method and model on the tuning preset and pick each
    one's best point by ``rule`` (:func:`choose_point`). Writes ``OUT/<scenario>/tuning.csv``
    (one row per episode, with its grid point) and ``tuning.json`` (grid, rule, chosen points,
    every point's score and smoothness, the values ``--tuned`` applies; ``tuning_smooth.json``
    for the ``smooth`` rule, so both can stand side by side over the same resumed grid);
    returns the JSON's content."""
    check_rule(rule)
    preset = study_preset(scenario, size, seeds, tuning=True)
    mpc = [m for m in methods if is_mpc(m)]
    point_of: dict[str, int] = {}
    specs: list[EpisodeSpec] = []
    for k, point in enumerate(TUNING_GRID):
        grid = {
            f"{model}/{m}": grid_overrides(load_agent_preset(m, STUDY_ENV_ID)[1]["config"], point)
            for m in mpc
            for model in models
        }
        batch = make_specs(preset, mpc, models, scenario, size, grid, tag=f"__grid{k}")
        point_of.update({s.episode_id: k for s in batch})
        specs += batch
    folder = out / scenario
    episodes, failures = _run(
        specs, folder / "tuning_episodes", workers, backend, progress, TUNING_OUTPUTS, trusted
    )
    rows = [
        {"grid": point_of[ep.spec.episode_id], **episode_row(ep, preset.name, GRID_TUNING)}
        for ep in episodes
    ]
    write_csv(folder / "tuning.csv", rows)
    chosen: dict[str, Any] = {}
    for model, m in itertools.product(models, mpc):
        mine = [r for r in rows if r["model"] == model and r["method"] == m]
        points = {k: [r for r in mine if r["grid"] == k] for k in sorted({r["grid"] for r in mine})}
        if not points:
            continue
        scores = {k: tuning_score(v) for k, v in points.items()}
        best = choose_point(points, rule)
        config = load_agent_preset(m, STUDY_ENV_ID)[1]["config"]
        chosen[f"{model}/{m}"] = {
            "grid_index": best,
            "point": TUNING_GRID[best],
            "overrides": grid_overrides(config, TUNING_GRID[best]),
            "score": list(scores[best]),
            "scores": {str(k): list(v) for k, v in scores.items()},
            "smoothness": {str(k): smoothness(v) for k, v in points.items()},
        }
    result = {
        "scenario": scenario,
        "tuning_preset": {"name": preset.name, "kwargs": preset.kwargs, "steps": preset.steps},
        "seeds": list(preset.seeds),
        "grid": list(TUNING_GRID),
        "score": "tuple (-laps, resets, mean lap time s, -progress m), smaller is better: "
        + TUNING_SCORE,
        "rule": rule,
        "rule_text": TUNING_RULES[rule],
        "chosen": chosen,
        "failures": failures,
    }
    write_text(folder / tuning_file(rule), json.dumps(result, indent=2, default=float) + "\n")
    return result


def tuning_file(rule: str) -> str:
    """The name of the file :func:`tune` writes for ``rule``."""
    return "tuning.json" if rule == "lap-time" else f"tuning_{rule}.json"


@dataclass
class StudyResult:
    """What :func:`run_study` wrote: the rows, the table, the figures and the failures."""

    rows: list[dict[str, Any]]
    table: str
    figures: list[Path]
    failures: list[dict[str, str]]


def _driving_s(steps: int) -> float:
    return round(steps * VehicleParams().control_dt, 6)


def scored_from_lap(scenario: str) -> int:
    """The first lap whose excited corner-laps the estimate's error target scores: the lap after
    the scenario's friction change (``friction_change`` of its env preset), else lap 2."""
    change = load_env_preset(STUDY_PRESETS[scenario]).kwargs.get("friction_change")
    return int(change["lap"]) + 1 if change else 2


def study_title(scenario: str, size: StudySize, preset: EnvPreset, *, tuned: bool) -> str:
    """The table's title: what was run (friction, laps asked for, steps and their driving
    time, K and T where ``size`` sets them, seeds, tuned or preset settings, the options beyond
    the paper); a smoke run says so first."""
    planner = "".join(
        f", {key} = {value}"
        for key, value in (("K", size.num_samples), ("T", size.horizon))
        if value is not None
    )
    return (
        ("Smoke run (--quick, not a result): " if size.smoke else "")
        + f"KartTrack {scenario} friction, {size.laps} laps requested, {preset.steps} steps "
        f"({_driving_s(preset.steps):g} s){planner}, seeds {list(preset.seeds)}"
        + (" (tuned)" if tuned else " (preset settings)")
        + (f", MPC cost track margin {size.track_margin:g} m" if size.track_margin else "")
        + (f", learned model {size.weights}" if size.weights else "")
    )


def run_study(
    out: Path,
    *,
    scenario: str = "validation",
    methods: Sequence[str] = METHODS,
    models: Sequence[str] = MODELS,
    seeds: Sequence[int] | None = None,
    size: StudySize = StudySize(),
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
    workers: int = 2,
    backend: str = "local",
    progress: bool = True,
    gif: bool = True,
    tuned: str | Path | None = None,
    trusted: bool = False,
) -> StudyResult:
    """Run the study (resuming from ``OUT/<scenario>/episodes/``) and write, in
    ``OUT/<scenario>/``, ``episodes.csv``, ``table.md`` (ours beside the paper's), the figures
    and, with ``gif``, ``kart_mppi_smppi.gif`` (MPPI and SMPPI through C1-C2, learned model).
    ``tuned`` names the tuning file ``overrides`` came from (the rows' ``tuning`` column;
    ``None`` with overrides: ``overrides``)."""
    from smppi_gym.studies.kart_estimation import (
        corner_passes,
        estimation_section,
        write_estimates,
    )
    from smppi_gym.suites.kart_study_figures import write_side_by_side_gif

    preset = study_preset(scenario, size, seeds)
    specs = make_specs(preset, methods, models, scenario, size, overrides)
    folder = out / scenario
    episodes, failures = _run(
        specs, folder / "episodes", workers, backend, progress, OUTPUTS, trusted
    )
    tuning = tuning_label(tuned) if tuned is not None or not overrides else "overrides"
    rows = [episode_row(ep, preset.name, tuning) for ep in episodes]
    write_csv(folder / "episodes.csv", rows)
    table = markdown_table(rows, study_title(scenario, size, preset, tuned=bool(overrides)))
    if size.smoke:
        table += (
            f"\nA smoke run checks that every agent runs and every output is written: "
            f"{_driving_s(preset.steps):g} s of driving cannot finish a lap (at least 91.4 s "
            "at 40 km/h), so laps are 0, the lap-time cells N/A, and a corner's cells N/A "
            "unless the car got through it in time.\n"
        )
    if failures:
        table += (
            "\nFailed episodes (left out): "
            + "; ".join(f"{f['episode_id']}: {f['error']}" for f in failures)
            + "\n"
        )
    passes = [p for episode in episodes for p in corner_passes(episode)]
    if passes:
        table += "\n" + estimation_section(rows, passes, scored_from_lap(scenario))
    write_text(folder / "table.md", table)
    figures = write_figures(episodes, folder, scenario)
    figures += write_estimates(episodes, folder)
    pair = gif_pair(episodes, "learned") or gif_pair(episodes, "oracle")
    if gif and pair:
        figures.append(
            write_side_by_side_gif(pair, folder / "kart_mppi_smppi.gif", until_s=gif_end_s(pair))
        )
    return StudyResult(rows, table, figures, failures)
