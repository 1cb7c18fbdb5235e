"""The kart MPC's cost-quality curve over K: laps, resets, smoothness and act time.

MPPI and SMPPI planning through the friction-aware learned model (``mppi_mu``, ``smppi_mu``:
told the true road friction ahead) with the MPC cost's 1 m track margin drive the validation
friction for 2 laps from a standing start, seeds 0 1 2, at K in {250, 500, 1000, 2000, 5000,
10000} with T = 40 and at K = 10000 with T = 20; everything else is the preset's. With
``--friction estimated`` the same grid runs ``mppi_estimated`` and ``smppi_estimated`` (the
friction estimated online) on the tuning friction instead (``..._estimated`` files). One episode
runs at a time, its acts on ``--threads`` torch threads (2: the machine's cores), each act timed
in closed loop, so the act columns are the latency a 10 Hz loop meets on this machine.

Per episode (``OUT/episodes/<method>_K<K>_T<T>_seed<s>.json``, kept: a rerun skips what is
there): laps, resets (the car put back at the start), lap times, mean |delta a| per action
dimension (steering-wheel angle rad, desired speed m/s), act p50 / p99 / max and the share over
the 100 ms control period, the load average before and after. ``--docs`` then writes
``docs/results/kart_k_sweep.csv`` (one row per episode) and ``docs/figures/kart_k_sweep.png``
(resets and steering smoothness against act time, one line per method); the tables in
``docs/results/kart_k_sweep.md`` and the README's sentence come from that CSV through
``scripts/make_tables.py``.

Usage::

    python benchmarks/kart_k_sweep.py --docs             # every cell (about 40 min on 2 cores)
    python benchmarks/kart_k_sweep.py --friction estimated --docs
    python benchmarks/kart_k_sweep.py --samples 250 500 --seeds 0 --out /tmp/sweep
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

import smppi_gym
from smppi_gym.agents.factory import agent_env_kwargs, make_mpc_agent
from smppi_gym.metrics import mean_abs_diff
from smppi_gym.presets import load_agent_preset
from smppi_gym.runner import outputs
from smppi_gym.runner.outputs import save_figure, write_text

KART_ID = "smppi_gym/KartTrack-v0"
ROOT = Path(__file__).resolve().parent.parent
FRICTION = {
    "true": ({"mppi": "mppi_mu", "smppi": "smppi_mu"}, "validation"),
    "estimated": ({"mppi": "mppi_estimated", "smppi": "smppi_estimated"}, "tuning"),
}
"""``--friction``: the presets per method and the road. ``true``: told the true friction ahead
(``paper_mu``), on the validation friction; ``estimated``: the friction estimated online from
the car's motion, on the tuning friction only (envs/kart_tuning.toml's corners), so that the
validation friction stays unseen by them until the unknown-friction study's final runs."""
ROADS = {
    "validation": {"scenario": "validation"},
    "tuning": {"scenario": "custom", "corner_mu": [0.7, 0.9, 0.6, 1.0, 0.8, 0.5], "base_mu": 0.85},
}
"""The env kwargs of each road (``tuning``: envs/kart_tuning.toml's friction)."""
CONFIGS = ((250, 40), (500, 40), (1000, 40), (2000, 40), (5000, 40), (10000, 40), (10000, 20))
"""(K, T) cells: the K grid at the paper's T = 40, and the paper's K at half the horizon."""
PERIOD_MS = 100.0
"""KartTrack-v0's control period: an act longer than this misses its deadline."""
COLUMNS = (
    "method",
    "preset",
    "num_samples",
    "horizon",
    "seed",
    "laps",
    "resets",
    "steps",
    "lap_time_mean_s",
    "lap_times_s",
    "da_steer_rad",
    "da_speed_mps",
    "act_p50_ms",
    "act_p99_ms",
    "act_max_ms",
    "over_period",
    "threads",
    "load_before",
    "load_after",
    "scenario",
    "track_margin_m",
    "laps_asked",
    "version",
    "date",
)


def episode_name(method: str, k: int, horizon: int, seed: int) -> str:
    return f"{method}_K{k}_T{horizon}_seed{seed}"


def run_episode(
    method: str,
    k: int,
    horizon: int,
    seed: int,
    *,
    laps: int,
    steps: int,
    margin: float,
    friction: str = "true",
) -> dict[str, Any]:
    """One closed-loop episode; the row of :data:`COLUMNS`."""
    presets, road = FRICTION[friction]
    preset = presets[method]
    _, table = load_agent_preset(preset, KART_ID)
    table = {**table, "cost": {**table.get("cost", {}), "track_margin": margin}}
    kwargs = agent_env_kwargs(KART_ID, preset, {**ROADS[road], "n_laps": laps})
    agent = make_mpc_agent(
        KART_ID,
        table,
        name=preset,
        env_kwargs=kwargs,
        overrides={"num_samples": k, "horizon": horizon},
    )
    env = gym.make(KART_ID, **kwargs, max_episode_steps=steps)
    obs, info = env.reset(seed=seed)
    agent.reset(seed=seed)
    load_before = os.getloadavg()[0]
    actions, seconds = [], []
    for _ in range(steps):
        start = time.perf_counter()
        action = agent.act(obs, info)
        seconds.append(time.perf_counter() - start)
        actions.append(np.asarray(action, dtype=np.float64))
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    summary = env.unwrapped.episode_summary()  # type: ignore[attr-defined]
    env.close()
    ms = 1e3 * np.asarray(seconds)
    da = mean_abs_diff(np.stack(actions))
    return {
        "method": method,
        "preset": preset,
        "num_samples": k,
        "horizon": horizon,
        "seed": seed,
        "laps": int(summary["laps"]),
        "resets": int(summary["resets"]),
        "steps": len(actions),
        "lap_time_mean_s": summary["mean_lap_time"],
        "lap_times_s": json.dumps([round(t, 3) for t in summary["lap_times"]]),
        "da_steer_rad": float(da[0]),
        "da_speed_mps": float(da[1]),
        "act_p50_ms": float(np.percentile(ms, 50)),
        "act_p99_ms": float(np.percentile(ms, 99)),
        "act_max_ms": float(ms.max()),
        "over_period": float(np.mean(ms > PERIOD_MS)),
        "threads": torch.get_num_threads(),
        "load_before": load_before,
        "load_after": os.getloadavg()[0],
        "scenario": road,
        "track_margin_m": margin,
        "laps_asked": laps,
        "version": smppi_gym.__version__,
        "date": datetime.date.today().isoformat(),
    }


def read_episodes(folder: Path) -> list[dict[str, Any]]:
    """Every episode row kept in ``folder/episodes``, in :data:`CONFIGS` order."""
    rows = [json.loads(p.read_text()) for p in sorted((folder / "episodes").glob("*.json"))]
    order = {cell: i for i, cell in enumerate(CONFIGS)}
    return sorted(
        rows, key=lambda r: (r["method"], order[(r["num_samples"], r["horizon"])], r["seed"])
    )


def write_csv(rows: list[dict[str, Any]], path: Path) -> None:
    """``rows`` as CSV in :data:`COLUMNS` order, floats to 6 significant digits, no lap as NaN."""

    def cell(value: Any) -> Any:
        value = math.nan if value is None else value  # no lap completed
        return f"{value:.6g}" if isinstance(value, float) else value

    outputs.write_csv(path, [{key: cell(row[key]) for key in COLUMNS} for row in rows])


def cells(rows: list[dict[str, Any]]) -> dict[tuple[str, int, int], list[dict[str, Any]]]:
    out: dict[tuple[str, int, int], list[dict[str, Any]]] = {}
    for row in rows:
        out.setdefault((row["method"], int(row["num_samples"]), int(row["horizon"])), []).append(
            row
        )
    return out


def figure(rows: list[dict[str, Any]], path: Path, friction: str = "true") -> None:
    """Resets (all seeds) and mean |delta steering| against the median act p50, per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_resets, ax_smooth) = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    groups = cells(rows)
    # MPPI's labels above its points, SMPPI's below: both lines run along zero resets.
    for method, color, offset in (("mppi", "tab:orange", (3, 4)), ("smppi", "tab:blue", (3, -11))):
        for horizon, style in ((40, "-o"), (20, "s")):
            keys = sorted(k for k in groups if k[0] == method and k[2] == horizon)
            if not keys:
                continue
            act = [float(np.median([r["act_p50_ms"] for r in groups[k]])) for k in keys]
            resets = [sum(int(r["resets"]) for r in groups[k]) for k in keys]
            smooth = [float(np.mean([r["da_steer_rad"] for r in groups[k]])) for k in keys]
            label = f"{method.upper()}, T = {horizon}"
            ax_resets.plot(act, resets, style, color=color, label=label)
            ax_smooth.plot(act, smooth, style, color=color, label=label)
            for x, y_r, y_s, key in zip(act, resets, smooth, keys, strict=True):
                ax_resets.annotate(
                    f"{key[1]}", (x, y_r), textcoords="offset points", xytext=offset, fontsize=7
                )
                ax_smooth.annotate(
                    f"{key[1]}", (x, y_s), textcoords="offset points", xytext=offset, fontsize=7
                )
    seeds = len({r["seed"] for r in rows})
    for ax in (ax_resets, ax_smooth):
        ax.set_xscale("log")
        ax.set_xlabel("act time, median p50 (ms, 2 threads)")
        ax.axvline(PERIOD_MS, color="grey", lw=0.8, ls=":")
        ax.grid(alpha=0.3)
    ax_resets.set_ylabel(f"resets, {seeds} seeds x 2 laps")
    ax_smooth.set_ylabel("mean |delta steering| (rad per step)")
    ax_resets.legend()
    title = {
        "true": "KartTrack validation friction, told the true friction",
        "estimated": "KartTrack tuning friction, friction estimated online",
    }[friction]
    fig.suptitle(f"{title}, friction-aware model, 1 m margin (labels: K)")
    save_figure(fig, path, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--friction", choices=sorted(FRICTION), default="true")
    parser.add_argument(
        "--methods", nargs="+", choices=["mppi", "smppi"], default=["mppi", "smppi"]
    )
    parser.add_argument("--samples", type=int, nargs="+", help="only these K (default: all)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--laps", type=int, default=2)
    parser.add_argument("--steps", type=int, default=2400, help="step limit per episode")
    parser.add_argument("--track-margin", type=float, default=1.0)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", type=Path, help="default: runs/kart_k_sweep[_estimated]")
    parser.add_argument("--docs", action="store_true", help="write the CSV and the figure")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    suffix = "" if args.friction == "true" else f"_{args.friction}"
    args.out = args.out or ROOT / "runs" / f"kart_k_sweep{suffix}"
    (args.out / "episodes").mkdir(parents=True, exist_ok=True)
    for method in args.methods:
        for k, horizon in CONFIGS:
            if args.samples is not None and k not in args.samples:
                continue
            for seed in args.seeds:
                path = args.out / "episodes" / f"{episode_name(method, k, horizon, seed)}.json"
                if path.exists():
                    continue
                row = run_episode(
                    method, k, horizon, seed, laps=args.laps, steps=args.steps,
                    margin=args.track_margin, friction=args.friction,
                )  # fmt: skip
                write_text(path, json.dumps(row, indent=1))
                print(
                    f"{method} K={k} T={horizon} seed {seed}: {row['laps']} laps, "
                    f"{row['resets']} resets, lap {row['lap_time_mean_s']}, act p50/p99 "
                    f"{row['act_p50_ms']:.1f}/{row['act_p99_ms']:.1f} ms "
                    f"(load {row['load_before']:.1f})",
                    flush=True,
                )
    if args.docs:
        rows = read_episodes(args.out)
        name = f"kart_k_sweep{suffix}"
        write_csv(rows, ROOT / "docs" / "results" / f"{name}.csv")
        figure(rows, ROOT / "docs" / "figures" / f"{name}.png", args.friction)
        print(f"wrote docs/results/{name}.csv ({len(rows)} episodes) and the figure")


if __name__ == "__main__":
    main()
