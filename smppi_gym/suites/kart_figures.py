"""The KartTrack comparison figures: each agent's path over the track and its corner times."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from smppi_gym.runner.outputs import save_figure

CORNERS = tuple(range(1, 7))
"""The circuit's six corners, C1..C6."""


def figures(episodes: Sequence[Any], out: Path) -> list[Path]:
    """``kart_trajectories.png`` and ``kart_corners.png`` of a KartTrack comparison."""
    return [plot_trajectory_figure(episodes, out), plot_corner_times(episodes, out)]


def _first_paths(episodes: Sequence[Any]) -> tuple[tuple[int, int], dict[str, np.ndarray]]:
    """Per agent, the (X, Y) path (N + 1, 2) of the first (seed, option) episode, NaN-broken at
    off-track resets (a jump of more than 10 m), keyed by a label with its laps and resets."""
    first = min((ep.spec.seed, ep.spec.option_index) for ep in episodes)
    paths: dict[str, np.ndarray] = {}
    for ep in episodes:
        s = ep.spec
        if (s.seed, s.option_index) != first or ep.states is None:
            continue
        xy = np.asarray(ep.states, dtype=float)[:, :2]
        jump = np.flatnonzero(np.hypot(*np.diff(xy, axis=0).T) > 10.0) + 1  # resets
        xy = np.insert(xy, jump, np.nan, axis=0)
        laps = ep.scores.get("laps", float("nan"))
        resets = ep.scores.get("resets", float("nan"))
        paths[f"{s.label} ({laps:.0f} laps, {resets:.0f} resets)"] = xy
    return first, paths


def plot_trajectory_figure(episodes: Sequence[Any], out: Path) -> Path:
    """``kart_trajectories.png``: each agent's path over the track (first seed and reset option,
    broken at off-track resets), on the friction map of the episodes' scenario."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from smppi_gym.envs.kart.env import plot_trajectories
    from smppi_gym.envs.kart.scenario import scenario_from_env_kwargs

    spec0 = episodes[0].spec
    scenario = scenario_from_env_kwargs(spec0.env_kwargs)
    first, paths = _first_paths(episodes)
    fig, ax = plt.subplots(figsize=(8, 8), layout="constrained")
    mappable = plot_trajectories(ax, scenario.course, paths, scenario.friction)
    if mappable is not None:
        fig.colorbar(
            mappable, ax=ax, label=f"road friction μ ({scenario.friction.name})", shrink=0.6
        )
    ax.set_title(
        f"{spec0.env_id}: seed {first[0]}, option {first[1]} (× = last position)", fontsize=10
    )
    path = out / "kart_trajectories.png"
    return save_figure(fig, path, dpi=100)


def plot_corner_times(
    episodes: Sequence[Any], out: Path, name: str = "kart_corners.png", title: str = ""
) -> Path:
    """``out/name`` (default ``kart_corners.png``): per corner, each agent's mean traversal time
    over its episodes (no bar where the corner was never completed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    agents = list(dict.fromkeys(ep.spec.agent_name for ep in episodes))
    labels = {ep.spec.agent_name: ep.spec.label for ep in episodes}
    fig, ax = plt.subplots(figsize=(8, 3.8), layout="constrained")
    width = 0.8 / max(len(agents), 1)
    x = np.arange(len(CORNERS))
    for i, a in enumerate(agents):
        mine = [ep for ep in episodes if ep.spec.agent_name == a]
        means = []
        for c in CORNERS:
            vals = np.array([ep.scores.get(f"C{c}_s", np.nan) for ep in mine], dtype=float)
            vals = vals[np.isfinite(vals)]
            means.append(vals.mean() if len(vals) else np.nan)
        pos = x + (i - (len(agents) - 1) / 2) * width
        ax.bar(pos, np.nan_to_num(np.asarray(means), nan=0.0), width, label=labels[a])
        for p, m in zip(pos, means, strict=True):
            if not np.isfinite(m):
                ax.text(p, 0.1, "N/A", ha="center", va="bottom", rotation=90, fontsize=7)
    ax.set_xticks(x, [f"C{c}" for c in CORNERS])
    ax.set_ylabel("mean traversal time (s)")
    ax.set_title(f"{title}corner traversal times (N/A: never completed)", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    path = out / name
    return save_figure(fig, path, dpi=100)
