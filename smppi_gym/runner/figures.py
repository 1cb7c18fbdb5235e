"""The comparison's generic figures (cost curves, action traces, amplitude spectra; one line per
agent) plus the env suite's own (:attr:`smppi_gym.suites.Suite.figures`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from smppi_gym.metrics import amplitude_spectrum
from smppi_gym.runner.episodes import EpisodeResult
from smppi_gym.runner.outputs import save_figure
from smppi_gym.suites import find_suite


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> Path:
    """``fig`` as ``path``, written atomically (a killed or failed run leaves no partial PNG)."""
    fig.tight_layout()
    return save_figure(fig, path, dpi=100)


class _Legend:
    """Agents in order of appearance, their labels and colours, and the reset options' texts."""

    def __init__(self, episodes: Sequence[EpisodeResult]) -> None:
        self.agents = list(dict.fromkeys(ep.spec.agent_name for ep in episodes))
        self.labels = {ep.spec.agent_name: ep.spec.label for ep in episodes}
        self.colors = {a: f"C{i % 10}" for i, a in enumerate(self.agents)}
        self.options = sorted({ep.spec.option_index for ep in episodes})
        self.option_text = {ep.spec.option_index: option_text(ep.spec.options) for ep in episodes}
        suite = find_suite(episodes[0].spec.env_id)
        named = suite.action_labels if suite is not None else ()
        m = _actions(episodes[0]).shape[1]
        self.action_labels = [named[d] if d < len(named) else f"action[{d}]" for d in range(m)]


def option_text(options: dict[str, Any]) -> str:
    """A reset option as a panel title: ``theta_dot = -2`` (``default reset`` when empty)."""
    if not options:
        return "default reset"
    return ", ".join(
        f"{k} = {v:g}" if isinstance(v, (int, float)) and not isinstance(v, bool) else f"{k} = {v}"
        for k, v in options.items()
    )


def _actions(ep: EpisodeResult) -> np.ndarray:
    return np.asarray(ep.actions).reshape(len(ep.costs), -1)


def plot_costs(episodes: Sequence[EpisodeResult], out: Path, legend: _Legend) -> Path:
    """``costs.png``: cost per step, one panel per reset option (mean over seeds) and one over
    all episodes, log scale clamped at 0.01."""
    plt = _pyplot()
    panels: list[int | None] = [*legend.options[:7], None]
    ncol = min(4, len(panels))
    nrow = int(np.ceil(len(panels) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(4 * ncol, 3.2 * nrow), squeeze=False)
    for ax, opt in zip(axes.flat, panels, strict=False):
        for a in legend.agents:
            curves = [
                np.asarray(ep.costs)
                for ep in episodes
                if ep.spec.agent_name == a and (opt is None or ep.spec.option_index == opt)
            ]
            if not curves:
                continue
            n = min(len(c) for c in curves)
            mean = np.mean([c[:n] for c in curves], axis=0)
            ax.plot(np.maximum(mean, 1e-2), color=legend.colors[a], label=legend.labels[a], lw=1.2)
        ax.set_yscale("log")
        ax.set_title("all episodes" if opt is None else legend.option_text[opt], fontsize=9)
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(panels) :]:
        ax.axis("off")
    axes[0, 0].set_ylabel("cost per step (minus the reward; clamped at 0.01)")
    axes.flat[len(panels) - 1].legend(fontsize=8)
    fig.suptitle(f"{episodes[0].spec.env_id}: cost per step (mean over seeds)")
    return _save(fig, out / "costs.png")


def plot_actions(episodes: Sequence[EpisodeResult], out: Path, legend: _Legend) -> Path:
    """``actions.png``: the action traces of the first seed per reset option (up to four), one
    row per action dimension."""
    plt = _pyplot()
    first_seed = min(ep.spec.seed for ep in episodes)
    m = _actions(episodes[0]).shape[1]
    shown = legend.options[:4]
    fig, axes = plt.subplots(
        m, len(shown), figsize=(4.5 * len(shown), 2.6 * m), squeeze=False, sharex=True
    )
    for j, opt in enumerate(shown):
        for ep in episodes:
            s = ep.spec
            if s.option_index != opt or s.seed != first_seed:
                continue
            acts = _actions(ep)
            t = np.arange(len(acts)) / ep.sample_rate
            for d in range(m):
                axes[d, j].plot(
                    t,
                    acts[:, d],
                    color=legend.colors[s.agent_name],
                    lw=0.9,
                    label=legend.labels[s.agent_name],
                )
        axes[0, j].set_title(f"seed {first_seed}, {legend.option_text[opt]}", fontsize=9)
        axes[-1, j].set_xlabel("time (s)")
    for d in range(m):
        axes[d, 0].set_ylabel(legend.action_labels[d])
    axes[0, 0].legend(fontsize=8)
    return _save(fig, out / "actions.png")


def plot_spectra(episodes: Sequence[EpisodeResult], out: Path, legend: _Legend) -> Path:
    """``spectra.png``: amplitude spectra of the range-normalised actions, mean over episodes."""
    plt = _pyplot()
    m = _actions(episodes[0]).shape[1]
    fig, axes = plt.subplots(1, m, figsize=(5.5 * m, 3.5), squeeze=False)
    for a in legend.agents:
        mine = [ep for ep in episodes if ep.spec.agent_name == a and len(ep.costs) > 2]
        if not mine:
            continue
        n = min(len(ep.costs) for ep in mine)
        rng = np.asarray(mine[0].action_range, dtype=float)
        rng_arg = rng if np.all(np.isfinite(rng) & (rng > 0)) else None
        spectra = []
        for ep in mine:
            freqs, amps = amplitude_spectrum(_actions(ep)[:n], ep.sample_rate, rng_arg)
            spectra.append(amps)
        mean = np.mean(spectra, axis=0)
        for d in range(m):
            axes[0, d].plot(
                freqs,
                np.maximum(mean[:, d], 1e-6),
                color=legend.colors[a],
                lw=1.0,
                label=legend.labels[a],
            )
    for d in range(m):
        axes[0, d].set_yscale("log")
        axes[0, d].set_xlabel("frequency (Hz)")
        axes[0, d].set_title(f"amplitude spectrum: {legend.action_labels[d]}", fontsize=9)
        axes[0, d].set_ylabel("amplitude (fraction of the action range)")
        axes[0, d].grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    return _save(fig, out / "spectra.png")


def plot_figures(episodes: Sequence[EpisodeResult], out: Path) -> list[Path]:
    """The generic figures, then the env suite's; returns the written paths."""
    if not episodes:
        return []
    legend = _Legend(episodes)
    paths = [plot_fn(episodes, out, legend) for plot_fn in (plot_costs, plot_actions, plot_spectra)]
    suite = find_suite(episodes[0].spec.env_id)
    if suite is not None and suite.figures is not None:
        paths += suite.figures(episodes, out)
    return paths
