"""The kart study's outputs: the markdown table beside the paper's, the figures and the GIF
(:func:`write_outputs`), from the rows of :func:`smppi_gym.studies.kart.episode_row`."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from smppi_gym.suites.kart_figures import CORNERS

# The paper's kart table (Kim et al. 2022, section V). None = N/A (failed).
PAPER_CORNER_TIMES: dict[str, tuple[float | None, ...]] = {
    "MPPI": (11.08, 9.60, None, None, None, None),
    "MPPI + SGF(eps)": (11.75, 9.90, None, None, None, None),
    "MPPI + SGF(U)": (7.82, None, None, None, None, None),
    "SMPPI w/o Omega": (8.39, 7.71, 11.64, 8.77, 9.86, 13.11),
    "SMPPI w/ Omega": (7.36, 7.66, 10.83, 8.47, 9.39, 12.86),
}
PAPER_MIN_SPEED_KMH = (24.71, 20.37, 23.30, 36.51, 28.24, 29.77)
PAPER_MAX_SLIP_DEG = (5.34, 11.09, 9.64, 2.91, 5.32, 4.94)

Row = Mapping[str, Any]
MAIN_COLUMNS = (
    ("laps", "laps", 1),
    ("resets", "resets", 1),
    ("lap time s", "lap_time_mean_s", 1),
    *[(f"C{c} s", f"C{c}_s", 2) for c in CORNERS],
    ("min corner speed km/h", "min_speed_kmh", 1),
    ("max slip deg", "max_slip_deg", 1),
    ("mean abs d steer rad", "da_steer_rad", 3),
    ("mean abs d v_des m/s", "da_speed_mps", 3),
    ("plan change steer", "plan_change_steer", 4),
    ("plan change v_des", "plan_change_speed", 4),
    ("act ms", "act_ms_median", 0),
)


def cell(values: Sequence[float], digits: int) -> str:
    """Mean of the finite values; ``N/A`` when none; ``(k/n)`` when only k of n are finite."""
    finite = [float(v) for v in values if math.isfinite(float(v))]
    if not finite:
        return "N/A"
    text = f"{np.mean(finite):.{digits}f}"
    return text if len(finite) == len(values) else f"{text} ({len(finite)}/{len(values)})"


def _groups(rows: Sequence[Row]) -> dict[tuple[str, str], list[Row]]:
    """Rows by (model, method), in first-seen order (learned, oracle, then the baselines)."""
    groups: dict[tuple[str, str], list[Row]] = {}
    for r in sorted(rows, key=lambda r: r["model"] == "none"):
        groups.setdefault((str(r["model"]), str(r["method"])), []).append(r)
    return groups


def _paper_cells(values: Sequence[float | None]) -> list[str]:
    return ["N/A" if v is None else f"{v:.2f}" for v in values]


def markdown_table(rows: Sequence[Row], title: str) -> str:
    """Our rows (mean over seeds) with the paper's rows below them, then the per-corner min
    speed and max slip of every method beside the paper's SMPPI w/ Omega row."""
    head = ["method", "model", "seeds", *[h for h, _, _ in MAIN_COLUMNS]]
    lines = [f"### {title}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    groups = _groups(rows)
    for (model, _), mine in groups.items():
        cells = [cell([r[k] for r in mine], d) for _, k, d in MAIN_COLUMNS]
        lines.append(f"| {mine[0]['label']} | {model} | {len(mine)} | " + " | ".join(cells) + " |")
    pad = len(MAIN_COLUMNS) - 3 - len(CORNERS)
    for label, times in PAPER_CORNER_TIMES.items():
        lines.append(
            f"| paper: {label} | CarMaker | - | - | - | - | "
            + " | ".join(_paper_cells(times))
            + " | -" * pad
            + " |"
        )
    lines += ["", "Per corner: min speed km/h / max slip deg (mean over seeds).", ""]
    head2 = ["method", "model", *[f"C{c}" for c in CORNERS]]
    lines += ["| " + " | ".join(head2) + " |", "|" + "---|" * len(head2)]
    for (model, _), mine in groups.items():
        cells = [
            cell([r[f"C{c}_min_speed_kmh"] for r in mine], 1)
            + " / "
            + cell([r[f"C{c}_max_slip_deg"] for r in mine], 1)
            for c in CORNERS
        ]
        lines.append(f"| {mine[0]['label']} | {model} | " + " | ".join(cells) + " |")
    paper = [
        f"{v:.2f} / {s:.2f}" for v, s in zip(PAPER_MIN_SPEED_KMH, PAPER_MAX_SLIP_DEG, strict=True)
    ]
    lines.append("| paper: SMPPI w/ Omega | CarMaker | " + " | ".join(paper) + " |")
    return "\n".join(lines) + "\n"


def _first_seed(episodes: Sequence[Any]) -> list[Any]:
    """One episode per (model, method): the lowest seed's."""
    seed = min(ep.spec.seed for ep in episodes)
    return [ep for ep in episodes if ep.spec.seed == seed]


def _model(ep: Any) -> str:
    return str(ep.spec.table_updates.get("model", "none"))


def write_figures(episodes: Sequence[Any], folder: Path, scenario: str) -> list[Path]:
    """Per model (with the baselines in each): the speed-coloured trajectory figure, the
    per-corner bars and the MPPI vs SMPPI command figure."""
    from smppi_gym.suites.kart_figures import plot_corner_times
    from smppi_gym.suites.kart_study_figures import plot_commands, plot_speed_paths

    written = []
    models = [m for m in dict.fromkeys(_model(ep) for ep in episodes) if m != "none"] or ["none"]
    for model in models:
        mine = [ep for ep in episodes if _model(ep) in (model, "none")]
        what = f"KartTrack {scenario}, {model} model"
        first = _first_seed(mine)
        written.append(
            plot_speed_paths(
                first, folder / f"kart_paths_{model}.png", f"{what}, seed {first[0].spec.seed}"
            )
        )
        written.append(
            plot_corner_times(mine, folder, name=f"kart_corners_{model}.png", title=f"{what}: ")
        )
        pair = [ep for ep in first if ep.spec.agent in ("mppi", "smppi") and _model(ep) == model]
        if pair:
            written.append(
                plot_commands(
                    pair,
                    folder / f"kart_commands_{model}.png",
                    f"{what}: applied commands, seed {pair[0].spec.seed}",
                )
            )
    return written


def gif_pair(episodes: Sequence[Any], model: str = "learned") -> list[Any]:
    """MPPI and SMPPI of ``model`` (lowest seed) for the GIF, or an empty list."""
    pair = [
        ep
        for ep in _first_seed(episodes)
        if ep.spec.agent in ("mppi", "smppi") and _model(ep) == model
    ]
    return sorted(pair, key=lambda ep: ep.spec.agent) if len(pair) == 2 else []


def gif_end_s(pair: Sequence[Any], corner: int = 2, cap_s: float = 60.0) -> float:
    """The GIF's end (s): the later exit of ``corner`` among the pair plus 2 s, capped at
    ``cap_s`` (also where neither completed it)."""
    from smppi_gym.suites.kart_study_figures import corner_window

    ends = [w[1] for ep in pair if (w := corner_window(ep, corner)) is not None]
    return min(max(ends), cap_s) if ends else cap_s
