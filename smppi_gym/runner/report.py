"""The comparison's written outputs: one CSV row per episode, the per-agent summary, the
markdown table (with the env suite's extra columns) and the action arrays."""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from smppi_gym.runner.episodes import EpisodeResult
from smppi_gym.runner.outputs import write_atomic, write_text
from smppi_gym.runner.provenance import PRESET_TUNING, provenance
from smppi_gym.suites import find_suite


def _fmt(values: Sequence[float] | np.ndarray, digits: int) -> str:
    return "/".join("-" if not np.isfinite(v) else f"{v:.{digits}f}" for v in values)


def _dim_columns(prefix: str, values: Sequence[float]) -> dict[str, float]:
    if len(values) == 1:
        return {prefix: float(values[0])}
    return {f"{prefix}_{i}": float(v) for i, v in enumerate(values)}


def episode_row(ep: EpisodeResult) -> dict[str, Any]:
    spec, costs, act = ep.spec, np.asarray(ep.costs), np.asarray(ep.act_seconds)
    n = len(costs)
    tail = costs[-max(1, n // 5) :] if n else costs
    row: dict[str, Any] = {
        "episode_id": spec.episode_id,
        "agent": spec.agent_name,
        "label": spec.label,
        "env_id": spec.env_id,
        "seed": spec.seed,
        "option_index": spec.option_index,
        "options": json.dumps(spec.options, sort_keys=True),
        "steps": n,
        "total_cost": float(costs.sum()),
        "mean_cost": float(costs.mean()) if n else float("nan"),
        "final_mean_cost": float(tail.mean()) if n else float("nan"),
        "nonfinite_commands": int(ep.nonfinite_commands),
        **{k: float(v) for k, v in ep.scores.items()},
    }
    for key, values in ep.metrics.items():
        row.update(_dim_columns(key, values))
    row.update(
        act_ms_mean=float(act.mean() * 1e3) if n else float("nan"),
        act_ms_median=float(np.median(act) * 1e3) if n else float("nan"),
        act_ms_max=float(act.max() * 1e3) if n else float("nan"),
        wall_s=float(ep.wall_s),
        overhead_ms_per_step=float((ep.wall_s - act.sum()) / max(n, 1) * 1e3),
    )
    return row


def summarise(episodes: Sequence[EpisodeResult]) -> dict[str, dict[str, Any]]:
    """Per agent: episode count and mean / std of every numeric column over episodes."""
    out: dict[str, dict[str, Any]] = {}
    rows = [episode_row(ep) for ep in episodes]
    for agent in dict.fromkeys(r["agent"] for r in rows):
        mine = [r for r in rows if r["agent"] == agent]
        entry: dict[str, Any] = {"label": mine[0]["label"], "episodes": len(mine)}
        skip = {"seed", "option_index"}
        for key, value in mine[0].items():
            if isinstance(value, float) or (isinstance(value, int) and key not in skip):
                vals = np.array([float(r[key]) for r in mine])
                finite = vals[np.isfinite(vals)]
                entry[key] = {
                    "mean": float(finite.mean()) if len(finite) else None,
                    "std": float(finite.std()) if len(finite) else None,
                }
        out[agent] = entry
    return out


def markdown_table(episodes: Sequence[EpisodeResult]) -> str:
    """One row per agent: successes (where scored), costs, smoothness, plan change, act time."""
    if not episodes:
        return "(no finished episodes)"
    by_agent: dict[str, list[EpisodeResult]] = {}
    for ep in episodes:
        by_agent.setdefault(ep.spec.agent_name, []).append(ep)
    has_success = all("success" in ep.scores for ep in episodes)
    suite = find_suite(episodes[0].spec.env_id)
    extra = suite.table_columns if suite is not None else ()
    header = ["agent", "episodes"]
    if has_success:
        header += ["success", "steps to success"]
    header += [h for h, _, _ in extra]
    header += [
        "total cost",
        "final cost / step",
        "mean abs da",
        "mean abs d2a",
        "Sm",
        "plan change",
        "act ms (median)",
        "non-finite cmds",
    ]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for eps in by_agent.values():
        rows = [episode_row(e) for e in eps]
        cells = [eps[0].spec.label, str(len(eps))]
        if has_success:
            ok = [r["steps_to_success"] for r in rows if r["success"] > 0]
            cells += [
                f"{len(ok)}/{len(rows)}",
                f"{np.mean(ok):.0f} ± {np.std(ok):.0f}" if ok else "-",
            ]
        for _, key, digits in extra:
            vals = np.array([r.get(key, np.nan) for r in rows], dtype=float)
            vals = vals[np.isfinite(vals)]
            cells.append(f"{vals.mean():.{digits}f}" if len(vals) else "N/A")
        total = np.array([r["total_cost"] for r in rows])
        final = np.array([r["final_mean_cost"] for r in rows])

        def dims(key: str, _eps: list[EpisodeResult] = eps) -> np.ndarray:
            return np.nanmean(np.array([e.metrics[key] for e in _eps], dtype=float), axis=0)

        act = np.concatenate([np.asarray(e.act_seconds) for e in eps]) * 1e3
        plan = np.array([e.metrics["plan_change"] for e in eps], dtype=float)
        cells += [
            f"{total.mean():.0f} ± {total.std():.0f}",
            f"{final.mean():.3f}",
            _fmt(dims("mean_abs_diff"), 4),
            _fmt(dims("mean_abs_diff2"), 4),
            _fmt(dims("smoothness_sm"), 5),
            _fmt(np.nanmean(plan, axis=0), 4) if np.isfinite(plan).any() else "-",
            f"{np.median(act):.2f}" if len(act) else "-",
            str(sum(e.nonfinite_commands for e in eps)),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


class NonFiniteCommandsWarning(RuntimeWarning):
    """An agent's controller found no finite sample cost at some steps (see
    :func:`nonfinite_warnings`)."""


def nonfinite_warnings(episodes: Sequence[EpisodeResult]) -> list[str]:
    """One line per agent whose controller found no finite sample cost at some step (it then
    keeps its old plan, so a model that always fails reads as a perfectly smooth agent)."""
    by_agent: dict[str, list[EpisodeResult]] = {}
    for ep in episodes:
        by_agent.setdefault(ep.spec.agent_name, []).append(ep)
    lines = []
    for agent, eps in by_agent.items():
        bad = sum(e.nonfinite_commands for e in eps)
        if bad:
            steps = sum(len(e.costs) for e in eps)
            hit = sum(1 for e in eps if e.nonfinite_commands)
            lines.append(
                f"agent {agent!r}: {bad} of {steps} commands in {hit} episode(s) had no finite "
                "sample cost (its model or cost returned NaN/inf; the controller kept its old "
                "plan), so its costs and smoothness do not describe a working controller"
            )
    return lines


def write_csv(path: Path, episodes: Sequence[EpisodeResult], scenario: str) -> None:
    """One :func:`episode_row` per episode and the run's provenance (``scenario``, the env
    preset's name, and :func:`~smppi_gym.runner.provenance.provenance`'s other columns), written
    atomically."""
    rows = [{**episode_row(ep), **provenance(ep.spec, scenario, PRESET_TUNING)} for ep in episodes]
    fields = list(dict.fromkeys(k for r in rows for k in r))
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=fields)
    writer.writeheader()
    writer.writerows(rows)
    write_text(path, text.getvalue())


def write_actions(path: Path, episodes: Sequence[EpisodeResult]) -> None:
    """``<episode_id>/actions`` (N, m), ``/costs`` (N,), ``/act_seconds`` (N,) per episode,
    written atomically."""
    arrays: dict[str, np.ndarray] = {}
    for ep in episodes:
        key = ep.spec.episode_id
        for name in ("actions", "costs", "act_seconds"):
            arrays[f"{key}/{name}"] = np.asarray(getattr(ep, name))
    write_atomic(path, lambda f: np.savez_compressed(f, **arrays))  # type: ignore[arg-type]
