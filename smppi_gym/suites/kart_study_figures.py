"""The kart study's figures: the paper's trajectory figure (each method's path coloured by
speed, off-track points marked), the chattering figure (steering and speed commands, MPPI vs
SMPPI, one corner zoomed) and an animated GIF of two episodes side by side, rendered by
replaying their recorded actions in the env (a replay with the episode's seed, reset options and
actions reproduces its trajectory: :func:`replay`).

Every function takes the comparison runner's episode records
(:class:`smppi_gym.runner.episodes.EpisodeResult`): ``states`` ``(N + 1, 10)`` are the full plant
states of ``info["state"]`` (X, Y, psi, v_x, v_y, ...), ``actions`` ``(N, 2)`` the applied actions.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from smppi_gym.runner.outputs import save_figure, write_atomic

RESET_JUMP_M = 10.0
"""A step moving the car further than this is an off-track reset (back to the start)."""


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def reset_steps(states: np.ndarray) -> np.ndarray:
    """Indices i where the car jumped back to the start between ``states[i]`` and
    ``states[i + 1]`` ``(N + 1, >= 2)``: ``states[i]`` is the last position before leaving."""
    xy = np.asarray(states, dtype=np.float64)[:, :2]
    return np.flatnonzero(np.hypot(*np.diff(xy, axis=0).T) > RESET_JUMP_M)


def physical_actions(episode: Any) -> np.ndarray:
    """The episode's applied actions in physical units ``(N, 2)`` [steering-wheel rad, desired
    speed m/s] (an RL policy acts on the normalised [-1, 1] box)."""
    from smppi_gym.envs.kart.scenario import scenario_from_env_kwargs

    actions = np.asarray(episode.actions, dtype=np.float64).reshape(-1, 2)
    if not episode.spec.env_kwargs.get("normalize_actions", False):
        return actions
    params = scenario_from_env_kwargs(episode.spec.env_kwargs).params
    low, high = np.asarray(params.action_low), np.asarray(params.action_high)
    return low + (actions + 1.0) * 0.5 * (high - low)


def _speed_panel(ax: Any, episode: Any, course: Any, friction: Any, norm: Any) -> Any:
    """One method's path over the grey friction map, coloured by speed; red x = left the track."""
    from matplotlib.collections import LineCollection

    from smppi_gym.envs.kart.track_plot import plot_track

    plot_track(ax, course, friction, cmap="Greys", mu_range=(0.0, 1.6), labels=True)
    states = np.asarray(episode.states, dtype=np.float64)
    xy, speed = states[:, :2], np.hypot(states[:, 3], states[:, 4]) * 3.6
    segments = np.stack([xy[:-1], xy[1:]], axis=1)
    keep = np.ones(len(segments), dtype=bool)
    jumps = reset_steps(states)
    keep[jumps] = False
    lines = LineCollection(list(segments[keep]), cmap="plasma", norm=norm, linewidths=1.4)
    lines.set_array(0.5 * (speed[:-1] + speed[1:])[keep])
    ax.add_collection(lines)
    if len(jumps):
        ax.plot(xy[jumps, 0], xy[jumps, 1], "x", color="red", markersize=9, mew=2)
    s = episode.scores
    ax.set_title(
        f"{episode.spec.label}: {s.get('laps', np.nan):.0f} laps, "
        f"{s.get('resets', np.nan):.0f} resets",
        fontsize=9,
    )
    return lines


def plot_speed_paths(episodes: Sequence[Any], path: Path, title: str) -> Path:
    """The paper's trajectory figure: one panel per episode (pass one seed per method), the path
    coloured by speed (km/h), red x where the car left the track (then reset to the start)."""
    import matplotlib as mpl

    from smppi_gym.envs.kart.scenario import scenario_from_env_kwargs

    plt = _pyplot()
    shown = [ep for ep in episodes if ep.states is not None]
    if not shown:
        raise ValueError("plot_speed_paths needs episodes with recorded states")
    scenario = scenario_from_env_kwargs(shown[0].spec.env_kwargs)
    ncols = min(4, len(shown))
    nrows = -(-len(shown) // ncols)
    fig, axes = plt.subplots(
        nrows, ncols, figsize=(4.2 * ncols, 4.0 * nrows), squeeze=False, layout="constrained"
    )
    vmax = max(float(np.hypot(ep.states[:, 3], ep.states[:, 4]).max()) * 3.6 for ep in shown)
    norm = mpl.colors.Normalize(0.0, max(vmax, 1.0))
    lines = None
    for ax, ep in zip(axes.flat, shown, strict=False):
        lines = _speed_panel(ax, ep, scenario.course, scenario.friction, norm)
        ax.set_xlabel("X (m)")
        ax.set_ylabel("Y (m)")
    for ax in axes.flat[len(shown) :]:
        ax.set_visible(False)
    fig.colorbar(lines, ax=axes, label="speed (km/h)", shrink=0.6)
    fig.suptitle(f"{title} (grey: road friction, red x: left the track)", fontsize=11)
    return save_figure(fig, path, dpi=90)


def corner_window(episode: Any, corner: int, pad_s: float = 2.0) -> tuple[float, float] | None:
    """(start, end) time (s) of the episode's first completed traversal of ``corner``, padded."""
    for t in (episode.env_summary or {}).get("traversals", []):
        if int(t["corner"]) == corner:
            return float(t["entry_time"]) - pad_s, float(t["exit_time"]) + pad_s
    return None


def plot_commands(episodes: Sequence[Any], path: Path, title: str, corner: int = 2) -> Path:
    """The chattering figure: steering-wheel angle and desired speed over time for each episode
    (e.g. MPPI and SMPPI), whole run on the left, the first pass of ``corner`` zoomed on the
    right (the first 30 s where no episode completed it)."""
    plt = _pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(13, 6), layout="constrained", sharex="col")
    window = next((w for ep in episodes if (w := corner_window(ep, corner))), None)
    zoom = window if window is not None else (0.0, 30.0)
    names = ("steering-wheel angle (rad)", "desired speed (m/s)")
    for ep in episodes:
        a = physical_actions(ep)
        t = np.arange(len(a)) / ep.sample_rate
        for row in range(2):
            for col in range(2):
                axes[row, col].plot(t, a[:, row], lw=0.9, label=ep.spec.label)
    for row in range(2):
        axes[row, 0].set_ylabel(names[row])
        axes[row, 1].set_xlim(*zoom)
        for ax in axes[row]:
            ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("time (s)")
    axes[0, 0].set_title("whole run", fontsize=10)
    what = f"first pass of C{corner}" if window is not None else f"first 30 s (no C{corner} pass)"
    axes[0, 1].set_title(f"zoom: {what}", fontsize=10)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(title, fontsize=11)
    return save_figure(fig, path, dpi=90)


def replay(
    episode: Any,
    render: bool = False,
    frame_every: int = 1,
    until_s: float | None = None,
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Replay the episode's recorded actions in a fresh env built from its spec (seed, reset
    options, env kwargs). Returns the plant states ``(n + 1, 10)`` and, with ``render``, every
    ``frame_every``-th ``rgb_array`` frame (numpy renderer), up to ``until_s`` seconds."""
    import gymnasium as gym

    spec = episode.spec
    extra: dict[str, Any] = (
        {"render_mode": "rgb_array", "render_backend": "numpy"} if render else {}
    )
    env = gym.make(spec.env_id, **{**spec.env_kwargs, **extra})
    frames: list[np.ndarray] = []
    try:
        _, info = env.reset(seed=spec.seed, options=spec.options)
        states = [np.asarray(info["state"], dtype=np.float64).copy()]
        dt = float(env.unwrapped.dt)  # type: ignore[attr-defined]
        for i, action in enumerate(np.asarray(episode.actions)):
            if until_s is not None and i * dt > until_s:
                break
            if render and i % frame_every == 0:
                frames.append(np.asarray(env.render()))
            _, _, terminated, truncated, info = env.step(action)
            states.append(np.asarray(info["state"], dtype=np.float64).copy())
            if terminated or truncated:
                break
    finally:
        env.close()
    return np.asarray(states), frames


def _crop_rows(episode: Any, frame_height: int, y_window: tuple[float, float]) -> slice:
    """The pixel rows of a whole-track frame showing world ``y_window`` (m)."""
    from smppi_gym.envs.kart.render_numpy import frame_extent
    from smppi_gym.envs.kart.scenario import scenario_from_env_kwargs
    from smppi_gym.envs.kart.track import Track

    course = scenario_from_env_kwargs(episode.spec.env_kwargs).course
    if not isinstance(course, Track):
        raise ValueError("a cropped GIF needs the circuit, not the open area")
    _, _, y_lo, y_hi, _ = frame_extent(course, 600)
    scale = frame_height / (y_hi - y_lo)
    top = max(0, int((y_hi - y_window[1]) * scale))
    bottom = min(frame_height, int(np.ceil((y_hi - y_window[0]) * scale)))
    return slice(top, bottom)


def _label(frame: np.ndarray, text: str) -> Any:
    from PIL import Image, ImageDraw

    image = Image.fromarray(np.ascontiguousarray(frame[..., :3]))
    ImageDraw.Draw(image).text((10, 8), text, fill=(0, 0, 0))
    return image


def write_side_by_side_gif(
    episodes: Sequence[Any],
    path: Path,
    until_s: float,
    frame_every: int = 3,
    width: int = 720,
    y_window: tuple[float, float] | None = (-25.0, 62.0),
    progress: Callable[[str], None] | None = None,
) -> Path:
    """An animated GIF of the episodes side by side (real time), replayed from their actions up
    to ``until_s`` seconds, each frame cropped to the world rows ``y_window`` (m; the default
    shows C1-C3 and the start, None: the whole track), ``width`` px wide, labelled with the
    method and time."""
    from PIL import Image

    clips = []
    for ep in episodes:
        _, frames = replay(ep, render=True, frame_every=frame_every, until_s=until_s)
        clips.append(frames)
        if progress is not None:
            progress(f"rendered {len(frames)} frames of {ep.spec.label}")
    n = min(len(c) for c in clips)
    if n == 0:
        raise ValueError("no frames to write")
    dt = 1.0 / episodes[0].sample_rate
    rows = (
        _crop_rows(episodes[0], clips[0][0].shape[0], y_window)
        if y_window is not None
        else slice(None)
    )
    out = []
    for k in range(n):
        tiles = [
            _label(c[k][rows], f"{ep.spec.label}  t = {k * frame_every * dt:5.1f} s")
            for c, ep in zip(clips, episodes, strict=True)
        ]
        tiles = [t.resize((width, round(t.height * width / t.width))) for t in tiles]
        canvas = Image.new("RGB", (width * len(tiles), tiles[0].height), "white")
        for i, tile in enumerate(tiles):
            canvas.paste(tile, (i * width, 0))
        out.append(canvas.quantize(colors=64))
    return write_atomic(
        path,
        lambda f: out[0].save(
            f,
            format="GIF",
            save_all=True,
            append_images=out[1:],
            duration=round(1000 * frame_every * dt),
            loop=0,
            optimize=True,
        ),
    )
