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

import math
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


def worst_excited_error(rows: Sequence[dict[str, Any]], from_lap: int = 2) -> float:
    """The largest |error| over the excited corner passes from lap ``from_lap`` on; NaN when
    there is none."""
    errors = [abs(r["error_mean"]) for r in rows if r["excited"] and r["lap"] >= from_lap]
    return max(errors) if errors else math.nan
