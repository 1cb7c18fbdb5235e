"""The pendulum study's tuning protocol, second edition.

Declared before any run:

- **Grid**: every method gets the same number of points, 2 x 2 x 2 = 8, over the knobs that
  matter to it: the noise standard-deviation multiplier (Sigma scales by its square) and the
  temperature lambda for all, plus one knob of the method's own (:func:`own_knob`): the
  control-cost weight gamma for plain MPPI, the action-difference weight for MPPI + action
  cost, the Savitzky-Golay window for the two SGF variants, the derivative bound multiplier
  for every SMPPI variant (omega is not a knob: it defines the SMPPI variants, 0 for "w/o
  Omega", and a fourth knob would double every method's grid).
- **Episodes**: the env preset's ``tuning_seeds`` (at least 3, disjoint from the reported
  ``seeds``) x its 7 initial velocities, full-length (1000-step) online-model episodes.
- **Score** (:func:`score_key`): the most successes first, then the fewest mean steps to
  success, then the lowest total state cost over all the point's episodes.

Outputs: ``tuning_episodes.csv`` (every episode), ``tuning_grid.csv``, ``tuning_grid.json``
and ``tuning_grid.md`` (every grid point's score) and ``tuning.json`` (``{"protocol", "score",
"chosen": {method: {"overrides", "point", ...}}}``): the file ``pendulum-study --tuned`` reads,
in the same ``chosen -> overrides`` form as the first edition's
``docs/results/pendulum_tuning.json``.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from smppi_gym.presets import EnvPreset, load_agent_preset
from smppi_gym.runner.backends import Execution
from smppi_gym.runner.outputs import write_text
from smppi_gym.runner.provenance import GRID_TUNING
from smppi_gym.studies.pendulum import StudyRow, make_specs, run_specs, write_csv

PROTOCOL = "pendulum-tuning/2"
SCORE = "most successes, then fewest mean steps to success, then lowest total cost"
COMMON_KNOBS: tuple[tuple[str, tuple[float, ...]], ...] = (
    ("noise_scale", (1.0, 2.0)),
    ("temperature", (3.0, 10.0)),
)
MIN_TUNING_SEEDS = 3


@dataclass(frozen=True)
class GridScore:
    """One grid point's score over its episodes; ``mean_steps`` is inf with no success."""

    method: str
    point: str
    overrides: str
    episodes: int
    successes: int
    mean_steps: float
    total_cost: float


def own_knob(table: dict[str, Any]) -> tuple[str, tuple[float, ...]]:
    """The method's own third knob and its two values, read from its preset table."""
    config = table.get("config", {})
    if table["controller"] == "smppi":
        return "derivative_scale", (1.0, 2.0)
    if config.get("update_law", "plain") in ("sgf_noise", "sgf_control"):
        return "sgf_window", (5, 9)
    if np.any(np.asarray(config.get("action_diff_weight", 0.0))):
        return "action_diff_weight", (1.0, 10.0)
    return "control_cost_weight", (0.1, 10.0)


def method_grid(table: dict[str, Any]) -> list[dict[str, float]]:
    """The method's 8 grid points, ``{knob: value}`` each."""
    knobs = (*COMMON_KNOBS, own_knob(table))
    names = [k for k, _ in knobs]
    return [dict(zip(names, v, strict=True)) for v in itertools.product(*(v for _, v in knobs))]


def grid_overrides(table: dict[str, Any], point: dict[str, float]) -> dict[str, Any]:
    """Controller config overrides of one grid point: multipliers applied to the preset's
    values (``noise_scale`` squared to Sigma, ``derivative_scale`` to both derivative bounds),
    the other knobs set as they are."""
    config = table.get("config", {})
    out: dict[str, Any] = {}
    for knob, value in point.items():
        if knob == "noise_scale":
            out["noise_sigma"] = _scaled(config.get("noise_sigma", 1.0), value**2)
        elif knob == "derivative_scale":
            for key in ("derivative_low", "derivative_high"):
                out[key] = _scaled(config[key], value)
        else:
            out[knob] = value
    return out


def _scaled(value: Any, factor: float) -> Any:
    arr = np.asarray(value, dtype=np.float64) * factor
    return arr.tolist() if arr.ndim else float(arr)


def score_key(score: GridScore) -> tuple[float, float, float]:
    """The declared order, smallest best: (-successes, mean steps to success, total cost)."""
    return (-score.successes, score.mean_steps, score.total_cost)


def grid_scores(rows: Sequence[StudyRow], points: dict[str, str]) -> list[GridScore]:
    """Per method and grid point (``points``: overrides JSON -> point JSON), its score."""
    groups: dict[tuple[str, str], list[StudyRow]] = {}
    for r in rows:
        groups.setdefault((r.method, r.overrides), []).append(r)
    out = []
    for (method, overrides), rs in groups.items():
        ok = [r.steps_to_success for r in rs if r.success]
        out.append(
            GridScore(
                method=method,
                point=points[overrides],
                overrides=overrides,
                episodes=len(rs),
                successes=len(ok),
                mean_steps=float(np.mean(ok)) if ok else math.inf,
                total_cost=float(sum(r.total_cost for r in rs)),
            )
        )
    return out


def choose(scores: Sequence[GridScore]) -> dict[str, GridScore]:
    """Per method, its best grid point by :func:`score_key`."""
    best: dict[str, GridScore] = {}
    for s in scores:
        if s.method not in best or score_key(s) < score_key(best[s.method]):
            best[s.method] = s
    return best


def check_tuning_seeds(preset: EnvPreset, minimum: int = MIN_TUNING_SEEDS) -> None:
    """``ValueError`` unless the preset has at least ``minimum`` tuning seeds, none reported."""
    seeds = list(preset.tuning_seeds)
    if len(seeds) < minimum:
        raise ValueError(
            f"env preset {preset.name!r}: tuning_seeds must hold at least {minimum} seeds, "
            f"got {seeds}"
        )
    shared = sorted(set(seeds) & set(preset.seeds))
    if shared:
        raise ValueError(
            f"env preset {preset.name!r}: tuning_seeds {seeds} must be disjoint from the "
            f"reported seeds {list(preset.seeds)}; both hold {shared}"
        )


def tune(
    preset: EnvPreset,
    methods: Sequence[str],
    out_dir: Path,
    execution: Execution,
    steps: int | None = None,
    *,
    min_seeds: int = MIN_TUNING_SEEDS,
) -> dict[str, dict[str, Any]]:
    """Run every method's grid on the tuning seeds (resumable from ``out_dir/tuning_episodes``),
    write the outputs of the module docstring and return the chosen overrides per method."""
    check_tuning_seeds(preset, min_seeds)
    specs, points = [], {}
    for m in methods:
        _, table = load_agent_preset(m, preset.env_id)
        for k, point in enumerate(method_grid(table)):
            overrides = grid_overrides(table, point)
            points[json.dumps(overrides, sort_keys=True)] = json.dumps(point, sort_keys=True)
            specs += make_specs(
                preset,
                [m],
                ["online_mlp"],
                preset.tuning_seeds,
                steps,
                {m: overrides},
                tag=f"__v2grid{k}",
            )
    episodes = run_specs(
        specs,
        out_dir / "tuning_episodes",
        execution,
        source=preset.origin,
        scenario=preset.name,
        tuning=GRID_TUNING,
    )
    rows = [r for r, _, _ in episodes]
    out_dir.mkdir(parents=True, exist_ok=True)
    write_csv(out_dir / "tuning_episodes.csv", rows)
    scores = grid_scores(rows, points)
    write_grid(out_dir, scores)
    chosen = choose(scores)
    doc = {
        "protocol": PROTOCOL,
        "score": SCORE,
        "tuning_seeds": list(preset.tuning_seeds),
        "steps": int(steps or preset.steps),
        "chosen": {
            m: {"overrides": json.loads(s.overrides), "point": json.loads(s.point), **_numbers(s)}
            for m, s in chosen.items()
        },
    }
    write_text(out_dir / "tuning.json", json.dumps(doc, indent=2))
    return {m: json.loads(s.overrides) for m, s in chosen.items()}


def _numbers(s: GridScore) -> dict[str, Any]:
    mean_steps = None if math.isinf(s.mean_steps) else s.mean_steps  # JSON has no inf
    return {
        "episodes": s.episodes,
        "successes": s.successes,
        "mean_steps": mean_steps,
        "total_cost": s.total_cost,
    }


def write_grid(out_dir: Path, scores: Sequence[GridScore]) -> None:
    """Every grid point's score: ``tuning_grid.csv`` and ``tuning_grid.json`` (ranked per
    method, best first) and ``tuning_grid.md`` (:func:`grid_markdown`)."""
    ranked = sorted(scores, key=lambda s: (s.method, score_key(s)))
    with (out_dir / "tuning_grid.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(asdict(ranked[0]).keys()))
        writer.writeheader()
        writer.writerows(asdict(s) for s in ranked)
    doc = [
        {"method": s.method, "point": json.loads(s.point), **_numbers(s)} | {"rank": i}
        for i, s in _ranks(ranked)
    ]
    write_text(out_dir / "tuning_grid.json", json.dumps(doc, indent=2))
    write_text(out_dir / "tuning_grid.md", grid_markdown(doc))


def grid_markdown(doc: Sequence[dict[str, Any]]) -> str:
    """``tuning_grid.json``'s content as one row per method: its own knob, then a cell per grid
    point in the order of :func:`method_grid` (noise multiplier, then lambda, then the own knob's
    low and high value), "successes/episodes (mean steps to success)", the chosen point bold."""
    by_method: dict[str, list[dict[str, Any]]] = {}
    for row in doc:
        by_method.setdefault(row["method"], []).append(row)
    names = [k for k, _ in COMMON_KNOBS]
    heads = [
        f"σ ×{noise:g}, λ = {lam:g}, {level}"
        for noise, lam, level in itertools.product(*(v for _, v in COMMON_KNOBS), ("low", "high"))
    ]
    lines = [
        "| method | own knob (low, high) | " + " | ".join(heads) + " |",
        "|---|---|" + "---|" * len(heads),
    ]
    for method, rows in by_method.items():
        own = next(k for k in rows[0]["point"] if k not in names)
        ordered = sorted(rows, key=lambda r: [r["point"][k] for k in (*names, own)])
        low, high = ordered[0]["point"][own], ordered[1]["point"][own]
        cells = []
        for r in ordered:
            steps = "" if r["mean_steps"] is None else f" ({r['mean_steps']:.0f})"
            cell = f"{r['successes']}/{r['episodes']}{steps}"
            cells.append(f"**{cell}**" if r["rank"] == 1 else cell)
        lines.append(f"| {method} | {own} ({low:g}, {high:g}) | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _ranks(ranked: Sequence[GridScore]) -> list[tuple[int, GridScore]]:
    out, previous, rank = [], None, 0
    for s in ranked:
        rank = 1 if s.method != previous else rank + 1
        previous = s.method
        out.append((rank, s))
    return out
