"""How well an estimated-friction agent knew the road: its estimate against the true friction,
per corner pass and lap, and along the track lap by lap.

The agents never read the road's friction; the evaluation does. Each kart episode traces, per
step, what the agent estimated under the car (``friction_estimate``, reported by
:class:`~smppi_gym.envs.kart.task.KartEstimatedFrictionTask`) beside the env's ``s``, ``mu``,
``corner`` and ``lap`` (:attr:`~smppi_gym.suites.Suite.trace_info`). A corner pass is a run of
steps in one corner's friction zone within one lap; it *excites* the grip when the acceleration
measured from the car's motion reaches :data:`EXCITED` of the true ``mu g``: below that every
friction hypothesis predicts the same motion, and no estimator can tell them apart.
"""

from __future__ import annotations

import csv
import json
import math
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from smppi_gym.envs.kart.vehicle import IR, IVX, IVY, IX, IY
from smppi_gym.runner.episodes import EpisodeResult
from smppi_gym.runner.outputs import save_figure, write_csv

GRAVITY = 9.81
EXCITED = 0.7
"""A corner pass excites the grip when the measured acceleration reaches this share of mu g."""
JUMP_M = 5.0
"""A step that moves the car farther than this was a reset to the start, not motion."""
CORNER_COLUMNS = (
    "method",
    "label",
    "seed",
    "lap",
    "corner",
    "steps",
    "true_mu",
    "estimate_mean",
    "estimate_last",
    "error_mean",
    "peak_accel_share",
    "excited",
)


ESTIMATION_METHODS = (
    "smppi_estimated",
    "mppi_estimated",
    "smppi_mu_low",
    "mppi_mu_low",
    "smppi_assumed",
    "mppi_assumed",
    "sac_heldout",
    "sac_blind",
    "reference_driver",
)
"""The unknown-friction study's rows on every scenario (``kart-study --estimation``): SMPPI and
MPPI with the friction estimated, told the truth (the upper bound) and assuming 0.8 everywhere,
all through ``vehicle_mlp_mu_low``; the held-out SAC (told the friction ahead by its
observation) and the SAC not told it (``track_history``); the friction-aware reference
driver."""
ESTIMATION_VALIDATION_METHODS = (
    "mppi_action_cost_estimated",
    "mppi_sgf_noise_estimated",
    "mppi_sgf_control_estimated",
    "smppi_no_omega_estimated",
)
"""On the validation friction also the other four MPC methods, estimated."""


def estimation_methods(scenario: str) -> tuple[str, ...]:
    """The rows of the unknown-friction study on ``scenario`` (docs/kart_study.md)."""
    if scenario not in ("validation", "rain", "low"):
        raise ValueError(
            f"the unknown-friction study runs on validation, rain or low, got {scenario!r}"
        )
    extra = ESTIMATION_VALIDATION_METHODS if scenario == "validation" else ()
    return ESTIMATION_METHODS[:2] + extra + ESTIMATION_METHODS[2:]


def measured_acceleration(states: np.ndarray, dt: float) -> np.ndarray:
    """``(N,)`` |a| (m/s^2) over each step of the plant states ``(N + 1, ...)``: the body-frame
    ``a_x = dv_x/dt - r v_y``, ``a_y = dv_y/dt + r v_x`` (velocities and yaw rate at the step's
    midpoint); NaN across a reset (the car moved farther than :data:`JUMP_M`)."""
    v_x, v_y, r = states[:, IVX], states[:, IVY], states[:, IR]
    mid_v_x, mid_v_y, mid_r = (0.5 * (a[1:] + a[:-1]) for a in (v_x, v_y, r))
    a_x = np.diff(v_x) / dt - mid_r * mid_v_y
    a_y = np.diff(v_y) / dt + mid_r * mid_v_x
    jump = np.hypot(np.diff(states[:, IX]), np.diff(states[:, IY])) > JUMP_M
    return np.where(jump, np.nan, np.hypot(a_x, a_y))


def corner_passes(episode: EpisodeResult) -> list[dict[str, Any]]:
    """One row of :data:`CORNER_COLUMNS` per corner pass of ``episode``; none when the agent
    traced no friction estimate."""
    trace = episode.trace
    if "friction_estimate" not in trace or episode.states is None:
        return []
    estimate, mu = trace["friction_estimate"], trace["info:mu"]
    zone = np.stack([trace["info:lap"], trace["info:corner"]], axis=1).astype(int)
    accel = measured_acceleration(np.asarray(episode.states), 1.0 / episode.sample_rate)
    rows = []
    start = 0
    for t in range(1, len(zone) + 1):
        if t < len(zone) and (zone[t] == zone[start]).all():
            continue
        lap, corner = zone[start]
        if corner != 0:
            steps = slice(start, t)
            true_mu = float(np.mean(mu[steps]))
            peak = float(np.nanmax(accel[steps], initial=0.0)) / (GRAVITY * true_mu)
            rows.append(
                {
                    "method": episode.spec.agent,
                    "label": episode.spec.label,
                    "seed": episode.spec.seed,
                    "lap": int(lap) + 1,
                    "corner": int(corner),
                    "steps": t - start,
                    "true_mu": true_mu,
                    "estimate_mean": float(np.mean(estimate[steps])),
                    "estimate_last": float(estimate[t - 1]),
                    "error_mean": float(np.mean(estimate[steps])) - true_mu,
                    "peak_accel_share": peak,
                    "excited": peak >= EXCITED,
                }
            )
        start = t
    return rows


def estimate_figure(episode: EpisodeResult, path: Path) -> Path:
    """The estimate under the car against the true friction along the track, one colour per
    lap (the lap the car is on), for one episode."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    trace = episode.trace
    s, lap = trace["info:s"], trace["info:lap"].astype(int)
    fig, ax = plt.subplots(figsize=(10, 3.6), constrained_layout=True)
    colors = plt.get_cmap("viridis")(np.linspace(0.0, 0.9, max(1, int(lap.max()) + 1)))
    for n in np.unique(lap):
        on = lap == n
        order = np.argsort(s[on])
        ax.plot(s[on][order], trace["friction_estimate"][on][order], ".", ms=2, color=colors[n],
                label=f"estimate, lap {n + 1}")  # fmt: skip
        ax.plot(s[on][order], trace["info:mu"][on][order], "-", lw=0.8, color=colors[n], alpha=0.6)
    ax.set_xlabel("s along the centre line (m)")
    ax.set_ylabel("friction mu")
    ax.set_title(
        f"{episode.spec.label}, seed {episode.spec.seed}: estimate under the car (dots) "
        "and the road's true friction (lines)"
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=3, markerscale=4)
    save_figure(fig, path, dpi=120)
    plt.close(fig)
    return path


def write_estimates(episodes: Sequence[EpisodeResult], folder: Path) -> list[Path]:
    """``folder/estimate_corners.csv`` (every estimated agent's corner passes) and, for the
    first such episode of each method, ``folder/friction_estimate_<method>.png``; nothing when
    no episode traced an estimate."""
    rows, written = [], []
    drawn: set[str] = set()
    for episode in episodes:
        passes = corner_passes(episode)
        if not passes:
            continue
        rows += passes
        if episode.spec.agent not in drawn:
            drawn.add(episode.spec.agent)
            path = folder / f"friction_estimate_{episode.spec.agent}.png"
            written.append(estimate_figure(episode, path))
    if rows:
        write_csv(folder / "estimate_corners.csv", rows)
        written.insert(0, folder / "estimate_corners.csv")
    return written


def read_passes(path: Path) -> list[dict[str, Any]]:
    """The corner passes of an ``estimate_corners.csv`` (:func:`write_estimates`) with the
    fields :func:`estimation_summary` reads typed: ``lap`` int, ``error_mean`` float,
    ``excited`` bool."""
    with path.open(newline="") as f:
        return [
            {
                **p,
                "lap": int(p["lap"]),
                "error_mean": float(p["error_mean"]),
                "excited": p["excited"] == "True",
            }
            for p in csv.DictReader(f)
        ]


def worst_excited_error(rows: Sequence[dict[str, Any]], from_lap: int = 2) -> float:
    """The largest |error| over the excited corner passes from lap ``from_lap`` on; NaN when
    there is none."""
    errors = [abs(r["error_mean"]) for r in rows if r["excited"] and r["lap"] >= from_lap]
    return max(errors) if errors else math.nan


ESTIMATION_PAIRS = {
    "smppi_estimated": "smppi_mu_low",
    "mppi_estimated": "mppi_mu_low",
    "smppi_assumed": "smppi_mu_low",
    "mppi_assumed": "mppi_mu_low",
}
"""Each friction-unknown row and the true-friction row of the same controller it is held to."""
LAP_TIME_TARGET = 0.03
"""Estimated SMPPI's target: a pooled mean lap time within 3 % of the true-friction row's."""
ERROR_TARGET = 0.05
"""The target on the estimate's error in every excited corner-lap."""


def pooled_lap_time(rows: Sequence[dict[str, Any]]) -> float:
    """Mean over every lap of every episode (``lap_times_s``, a JSON list per row); NaN when no
    lap was finished."""
    times = [t for r in rows for t in json.loads(r["lap_times_s"])]
    return float(np.mean(times)) if times else math.nan


def estimation_section(
    rows: Sequence[dict[str, Any]], passes: Sequence[dict[str, Any]], from_lap: int
) -> str:
    """The study table's unknown-friction section: a sentence saying what it holds, then
    :func:`estimation_summary`."""
    return (
        "Unknown friction: each row's laps, resets and pooled lap time beside the "
        "true-friction row of its controller, and the estimate's error against the true mu "
        f"in every excited corner-lap (peak measured acceleration >= {EXCITED:g} mu g) from "
        f"lap {from_lap} on (estimate_corners.csv).\n\n"
        + estimation_summary(rows, passes, from_lap)
    )


def estimation_summary(
    rows: Sequence[dict[str, Any]], passes: Sequence[dict[str, Any]], from_lap: int = 2
) -> str:
    """Markdown: per method of the study ``rows`` (:func:`smppi_gym.studies.kart.episode_row`)
    its episodes, laps, resets and where (``reset_corners``, each place once with its count;
    0 is a straight), the mean lap time pooled over all laps and seeds, its difference from
    the true-friction row of the same controller (:data:`ESTIMATION_PAIRS`), and, for agents
    that trace an estimate (``passes``, :func:`corner_passes`), the excited corner-laps from
    lap ``from_lap`` on, how many miss :data:`ERROR_TARGET` and the worst |error|."""
    methods = list(dict.fromkeys(r["method"] for r in rows))
    by_method = {m: [r for r in rows if r["method"] == m] for m in methods}
    pooled = {m: pooled_lap_time(by_method[m]) for m in methods}
    lines = [
        f"| method | episodes | laps | resets (where, × how often; 0 = straight) | mean lap s, all "
        f"laps and seeds | vs told the truth | excited corner-laps from lap {from_lap} | "
        f"> {ERROR_TARGET:g} | worst abs error |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for m in methods:
        group = by_method[m]
        where = [c for r in group for c in json.loads(r.get("reset_corners", "[]"))]
        resets = sum(int(float(r["resets"])) for r in group)
        truth = ESTIMATION_PAIRS.get(m)
        versus = "-"
        if truth in pooled and math.isfinite(pooled[m]) and math.isfinite(pooled[truth]):
            versus = f"{pooled[m] / pooled[truth] - 1:+.1%}"
        excited = [
            abs(p["error_mean"])
            for p in passes
            if p["method"] == m and p["excited"] and p["lap"] >= from_lap
        ]
        scored = ["-", "-", "-"]
        if excited:
            miss = sum(e > ERROR_TARGET for e in excited)
            scored = [str(len(excited)), str(miss), f"{max(excited):.3f}"]
        time = f"{pooled[m]:.2f}" if math.isfinite(pooled[m]) else "N/A"
        places = Counter(f"C{c}" if c else "0" for c in where)  # first-seen order
        resets_cell = (
            f"{resets} ({', '.join(p if n == 1 else f'{p} × {n}' for p, n in places.items())})"
            if resets
            else "0"
        )
        lines.append(
            f"| {group[0]['label']} | {len(group)} | {sum(int(float(r['laps'])) for r in group)} | "
            f"{resets_cell} | {time} | {versus} | " + " | ".join(scored) + " |"
        )
    return "\n".join(lines) + "\n"
