"""The comparison runner (``smppi-gym compare``): every agent on the same seeded episodes.

An env preset (``envs/*.toml``) gives the env id, kwargs, seeds, reset options and steps; every
agent preset runs every (seed, reset option) pair, the env and the agent both seeded with the
seed. Per step the runner records the action, the cost (minus the reward) and the wall time of
each ``act``; per episode the smoothness metrics of :mod:`smppi_gym.metrics` (normalised by the
action range), the i-axis plan change for MPC agents, and any env-specific scores registered in
:data:`EPISODE_SCORERS` (the pendulum's success test; the kart adds its laps and corners).

Outputs in ``OUT``: ``episodes/<episode_id>.npz`` (one per finished episode, written atomically
as soon as it finishes: a rerun skips them), ``episodes.csv``, ``summary.json``, ``actions.npz``,
``table.md`` and figures (``costs.png``, ``actions.png``, ``spectra.png`` plus any registered in
:data:`EXTRA_FIGURES`).

Backends: ``local`` runs episodes in spawned processes with one torch thread each (in-process
when ``workers <= 1``); ``ray`` runs them as Ray tasks on a local instance bound to 127.0.0.1
(dashboard and usage statistics off) or on an existing cluster (``address``). The episode
function is the same, so both give the same numbers for the same seeds. A failing episode is
reported with its id and does not stop the others; a worker process that dies is retried in
isolation so that only the episode that kills it fails.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from smppi_gym.metrics import amplitude_spectrum, plan_change, smoothness_summary
from smppi_gym.presets import EnvPreset, load_agent_preset, load_env_preset, merge_env_kwargs

DEFAULT_ENV_PRESET = "pendulum_compare"
DEFAULT_AGENTS = ("mppi", "smppi", "sac")
EPISODE_FORMAT = "smppi_gym.compare-episode/1"

Scorer = Callable[[dict[str, Any]], dict[str, float]]
"""``scorer(episode) -> {column: value}``; ``episode`` holds ``costs``, ``actions``, ``states``
and, for envs with an ``episode_summary()`` method (the kart), its result as ``env_summary``."""
EPISODE_SCORERS: dict[str, Scorer] = {}
FigureHook = Callable[[Sequence[dict[str, Any]], Path], list[Path]]
EXTRA_FIGURES: dict[str, FigureHook] = {}


def _pendulum_scores(episode: dict[str, Any]) -> dict[str, float]:
    from smppi_gym.studies.pendulum import success_step

    step = success_step(np.asarray(episode["costs"]))
    return {"success": float(step >= 0), "steps_to_success": float(step)}


EPISODE_SCORERS["smppi_gym/PendulumSwingUp-v0"] = _pendulum_scores

KART_ID = "smppi_gym/KartTrack-v0"
KART_CORNERS = tuple(range(1, 7))


def _nan_if_none(value: Any) -> float:
    return float("nan") if value is None else float(value)


def _kart_scores(episode: dict[str, Any]) -> dict[str, float]:
    """Laps, mean lap time, resets, mean traversal time of C1..C6 (NaN: none completed), the
    slowest completed corner's minimum speed and the max |slip angle|, from the env's
    :meth:`~smppi_gym.envs.kart.env.KartTrackEnv.episode_summary` (``episode["env_summary"]``,
    its corner keys as strings after the JSON round trip)."""
    summary = episode.get("env_summary")
    if not summary:
        raise ValueError("a KartTrack episode needs the env's episode summary ('env_summary')")
    corners = {str(k): v for k, v in summary["corner_times"].items()}
    scores = {
        "laps": float(summary["laps"]),
        "lap_time_mean_s": _nan_if_none(summary["mean_lap_time"]),
        "resets": float(summary["resets"]),
    }
    for c in KART_CORNERS:
        scores[f"C{c}_s"] = _nan_if_none(corners.get(str(c)))
    scores["min_speed_mps"] = _nan_if_none(summary["min_speed"])
    scores["max_slip_deg"] = float(np.degrees(summary["max_slip"]))
    return scores


EPISODE_SCORERS[KART_ID] = _kart_scores

TableColumn = tuple[str, str, int]
"""``(header, score column, digits)`` of an env's extra columns in :func:`markdown_table`."""
TABLE_COLUMNS: dict[str, list[TableColumn]] = {
    KART_ID: [
        ("laps", "laps", 1),
        ("lap time s", "lap_time_mean_s", 2),
        ("resets", "resets", 1),
        *[(f"C{c} s", f"C{c}_s", 2) for c in KART_CORNERS],
        ("min corner speed m/s", "min_speed_mps", 2),
        ("max slip deg", "max_slip_deg", 1),
    ],
}


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode: which agent on which seeded env. ``fingerprint`` hashes the resolved agent
    table so a rerun after a preset change recomputes the episode instead of skipping it."""

    episode_id: str
    agent: str
    agent_name: str
    label: str
    env_id: str
    env_kwargs: dict[str, Any]
    seed: int
    option_index: int
    options: dict[str, Any]
    steps: int
    fingerprint: str

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)


@dataclass
class ComparisonResult:
    out: Path
    table: str
    summary: dict[str, Any]
    ran: int
    skipped: int
    failures: list[dict[str, str]] = field(default_factory=list)


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


def make_specs(
    preset: EnvPreset,
    agents: Sequence[str],
    *,
    steps: int | None = None,
    seeds: Sequence[int] | None = None,
) -> list[EpisodeSpec]:
    """Every agent x seed x reset option of ``preset``, in that order.

    Each spec's ``env_kwargs`` are the preset's ``kwargs`` plus the agent preset's own
    ``env_kwargs`` (its interface to the env, e.g. an RL policy's observation mode and action
    normalisation); a key both set differently raises ``ValueError`` (see
    :func:`smppi_gym.presets.merge_env_kwargs`)."""
    specs = []
    names_seen: set[str] = set()
    for agent in agents:
        name, table = load_agent_preset(agent, preset.env_id)
        if name in names_seen:
            raise ValueError(f"agent {name!r} is listed twice")
        names_seen.add(name)
        fingerprint = hashlib.sha256(
            json.dumps(table, sort_keys=True, default=str).encode()
        ).hexdigest()[:16]
        env_kwargs = merge_env_kwargs(
            preset.kwargs,
            table.get("env_kwargs", {}),
            agent=name,
            source=f"env preset {preset.name!r}",
        )
        for seed in seeds or preset.seeds:
            for i, opt in enumerate(preset.reset_options):
                specs.append(
                    EpisodeSpec(
                        episode_id=f"{_safe(name)}__s{seed}__o{i}",
                        agent=agent,
                        agent_name=name,
                        label=str(table.get("label", name)),
                        env_id=preset.env_id,
                        env_kwargs=env_kwargs,
                        seed=int(seed),
                        option_index=i,
                        options=dict(opt),
                        steps=int(steps or preset.steps),
                        fingerprint=fingerprint,
                    )
                )
    return specs


def env_sample_rate(env: Any) -> float:
    """Control steps per second: the env's ``dt`` (or ``params.dt``), else its render fps."""
    base = env.unwrapped
    for holder in (base, getattr(base, "params", None)):
        dt = getattr(holder, "dt", None)
        if isinstance(dt, (int, float)) and dt > 0:
            return 1.0 / float(dt)
    fps = base.metadata.get("render_fps")
    return float(fps) if fps else 1.0


def run_spec(spec: EpisodeSpec) -> dict[str, Any]:
    """Run one episode (in a worker); returns arrays and scalars (see :func:`save_episode`)."""
    import gymnasium as gym
    import torch

    import smppi_gym  # noqa: F401  (registers the envs in a fresh worker)
    from smppi_gym.agents.factory import make_agent_from_table
    from smppi_gym.evaluation import run_episode

    torch.set_num_threads(1)
    _, table = load_agent_preset(spec.agent, spec.env_id)
    agent = make_agent_from_table(
        spec.env_id, table, name=spec.agent_name, env_kwargs=spec.env_kwargs
    )
    env = gym.make(spec.env_id, **spec.env_kwargs)
    try:
        is_mpc = getattr(agent, "diagnostics", None) is not None or hasattr(agent, "controller")
        start = time.perf_counter()
        rec = run_episode(
            env,
            agent,
            seed=spec.seed,
            options=spec.options,
            max_steps=spec.steps,
            keep_plans=is_mpc,
            stop_on_done=True,
        )
        wall = time.perf_counter() - start
        space = env.action_space
        low = np.asarray(getattr(space, "low", np.nan), dtype=np.float64).reshape(-1)
        high = np.asarray(getattr(space, "high", np.nan), dtype=np.float64).reshape(-1)
        action_range = high - low
        sample_rate = env_sample_rate(env)
        summary_fn = getattr(env.unwrapped, "episode_summary", None)
        env_summary = summary_fn() if callable(summary_fn) else None
    finally:
        env.close()
    rng = action_range if np.all(np.isfinite(action_range) & (action_range > 0)) else None
    m = rec.actions.shape[1] if rec.actions.ndim == 2 and len(rec.actions) else 1
    metrics = {k: v.tolist() for k, v in smoothness_summary(rec.actions, sample_rate, rng).items()}
    plans = rec.nominal_plans
    metrics["plan_change"] = (
        plan_change(plans, rng).tolist() if plans is not None else [float("nan")] * m
    )
    episode: dict[str, Any] = {
        "spec": asdict(spec),
        "actions": rec.actions,
        "costs": rec.costs,
        "act_seconds": rec.act_seconds,
        "states": rec.states,
        "wall_s": wall,
        "sample_rate": sample_rate,
        "action_range": action_range.tolist(),
        "metrics": metrics,
    }
    if env_summary is not None:
        episode["env_summary"] = json.loads(json.dumps(env_summary, default=float))
    scorer = EPISODE_SCORERS.get(spec.env_id)
    episode["scores"] = scorer(episode) if scorer is not None else {}
    return episode


def save_episode(folder: Path, episode: dict[str, Any]) -> Path:
    """Write ``folder/<episode_id>.npz`` atomically (temporary file, then rename)."""
    folder.mkdir(parents=True, exist_ok=True)
    spec = episode["spec"]
    path = folder / f"{spec['episode_id']}.npz"
    scalars = {
        k: v for k, v in episode.items() if k not in ("actions", "costs", "act_seconds", "states")
    }
    arrays = {
        "actions": np.asarray(episode["actions"], dtype=np.float64),
        "costs": np.asarray(episode["costs"], dtype=np.float64),
        "act_seconds": np.asarray(episode["act_seconds"], dtype=np.float64),
        "meta": np.array(json.dumps({"format": EPISODE_FORMAT, **scalars}, default=float)),
    }
    if episode.get("states") is not None:
        arrays["states"] = np.asarray(episode["states"], dtype=np.float64)
    buf = io.BytesIO()
    np.savez(buf, **arrays)  # type: ignore[arg-type]
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with tmp.open("wb") as f:
        f.write(buf.getvalue())
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


def load_episode(path: Path) -> dict[str, Any]:
    """An episode written by :func:`save_episode`; ValueError if unreadable."""
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            episode = dict(meta)
            for key in ("actions", "costs", "act_seconds"):
                episode[key] = data[key]
            episode["states"] = data["states"] if "states" in data else None
    except Exception as err:
        raise ValueError(f"{path}: unreadable episode file ({err})") from err
    if episode.get("format") != EPISODE_FORMAT:
        raise ValueError(f"{path}: not a comparison episode file")
    return episode


def finished_episode(folder: Path, spec: EpisodeSpec) -> dict[str, Any] | None:
    """The stored episode for ``spec`` if it exists, is readable and was made from this spec."""
    path = folder / f"{spec.episode_id}.npz"
    if not path.is_file():
        return None
    try:
        episode = load_episode(path)
    except ValueError:
        return None
    return episode if episode["spec"] == asdict(spec) else None


# --------------------------------------------------------------------------------------------
# Backends: each calls ``done(spec, episode)`` or ``failed(spec, message)`` per episode.

Done = Callable[[EpisodeSpec, dict[str, Any]], None]
Failed = Callable[[EpisodeSpec, str], None]


def _init_worker() -> None:
    import torch

    torch.set_num_threads(1)
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def run_serial(specs: Sequence[EpisodeSpec], done: Done, failed: Failed) -> None:
    for spec in specs:
        try:
            episode = run_spec(spec)
        except Exception as err:
            failed(spec, f"{type(err).__name__}: {err}")
        else:
            done(spec, episode)


def run_local(specs: Sequence[EpisodeSpec], workers: int, done: Done, failed: Failed) -> None:
    """Spawned worker processes (one torch thread each). A process that dies breaks the pool:
    the episodes then in flight are rerun one per fresh process (so only the culprit fails) and
    the queued ones go to a fresh pool."""
    import multiprocessing as mp

    if workers <= 1:
        run_serial(specs, done, failed)
        return
    ctx = mp.get_context("spawn")
    in_flight: list[EpisodeSpec] = []
    queued: list[EpisodeSpec] = []
    pool = ProcessPoolExecutor(min(workers, len(specs)), mp_context=ctx, initializer=_init_worker)
    try:
        futures: dict[Future[dict[str, Any]], EpisodeSpec] = {
            pool.submit(run_spec, s): s for s in specs
        }
        pending: set[Future[dict[str, Any]]] = set(futures)
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            broken = False
            for fut in finished:
                spec = futures[fut]
                try:
                    episode = fut.result()
                except BrokenProcessPool:
                    broken = True
                    in_flight.append(spec)
                except Exception as err:
                    failed(spec, f"{type(err).__name__}: {err}")
                else:
                    done(spec, episode)
            if broken:  # the rest fail with BrokenProcessPool too; split running from queued
                for fut in pending:
                    (in_flight if fut.running() or fut.done() else queued).append(futures[fut])
                pending = set()
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True, cancel_futures=True)
    for spec in in_flight:  # isolate: one process per episode that was running
        with ProcessPoolExecutor(1, mp_context=ctx, initializer=_init_worker) as single:
            try:
                episode = single.submit(run_spec, spec).result()
            except BrokenProcessPool:
                failed(spec, "the worker process died (killed or crashed) running this episode")
            except Exception as err:
                failed(spec, f"{type(err).__name__}: {err}")
            else:
                done(spec, episode)
    if queued:
        run_local(queued, workers, done, failed)


LOOPBACK_ENV = {
    "RAY_USAGE_STATS_ENABLED": "0",
    # Ray (2.61) turns a node IP of 127.0.0.1 into the host's routable address and binds its gRPC
    # servers there (or on ::) unless it believes it runs single-node, as on macOS/Windows.
    "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0",
}


def ray_init_kwargs(address: str | None, workers: int) -> dict[str, Any]:
    """``ray.init`` arguments: a local instance bound to loopback, or an existing cluster.

    For a local instance this also sets :data:`LOOPBACK_ENV` (inherited by Ray's processes),
    so call it before ``ray.init``.
    """
    kwargs: dict[str, Any] = {
        "address": address,
        "include_dashboard": False,
        "log_to_driver": False,
    }
    if address is None:
        os.environ.update(LOOPBACK_ENV)
        try:  # read at call time by ray._private.services.get_node_ip_address
            from ray._private import ray_constants

            ray_constants.ENABLE_RAY_CLUSTER = False
        except (ImportError, AttributeError):  # pragma: no cover - other Ray versions
            pass
        kwargs.update(num_cpus=max(1, workers), _node_ip_address="127.0.0.1")
    return kwargs


def run_ray(
    specs: Sequence[EpisodeSpec],
    workers: int,
    done: Done,
    failed: Failed,
    address: str | None = None,
) -> None:
    """Episodes as Ray tasks (``num_cpus=1`` each, no retries). Starts (and stops) a local
    instance bound to 127.0.0.1 unless Ray is already initialised or ``address`` is given; a
    remote cluster needs smppi-gym installed on its nodes."""
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
    if address is None:
        os.environ.update(LOOPBACK_ENV)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    package_root = str(Path(__file__).resolve().parent.parent)
    paths = os.environ.get("PYTHONPATH", "").split(os.pathsep)
    if package_root not in paths:  # local workers inherit this: they find smppi_gym
        os.environ["PYTHONPATH"] = os.pathsep.join([package_root, *[p for p in paths if p]])
    try:
        import ray
    except ImportError as err:
        raise ValueError(
            "the ray backend needs Ray: pip install 'smppi-gym[ray]' (or pip install ray)"
        ) from err
    started = not ray.is_initialized()
    if started:
        ray.init(**ray_init_kwargs(address, workers))
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(run_spec)
        refs = {remote.remote(s): s for s in specs}
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1)
            for ref in ready:
                spec = refs.pop(ref)
                try:
                    episode = ray.get(ref)
                except Exception as err:
                    cause = getattr(err, "cause", None) or err
                    failed(spec, f"{type(cause).__name__}: {cause}")
                else:
                    done(spec, episode)
    finally:
        if started:
            ray.shutdown()


# --------------------------------------------------------------------------------------------
# Outputs


def _fmt(values: Sequence[float] | np.ndarray, digits: int) -> str:
    return "/".join("-" if not np.isfinite(v) else f"{v:.{digits}f}" for v in values)


def _dim_columns(prefix: str, values: Sequence[float]) -> dict[str, float]:
    if len(values) == 1:
        return {prefix: float(values[0])}
    return {f"{prefix}_{i}": float(v) for i, v in enumerate(values)}


def episode_row(ep: dict[str, Any]) -> dict[str, Any]:
    spec, costs, act = ep["spec"], np.asarray(ep["costs"]), np.asarray(ep["act_seconds"])
    n = len(costs)
    tail = costs[-max(1, n // 5) :] if n else costs
    row: dict[str, Any] = {
        "episode_id": spec["episode_id"],
        "agent": spec["agent_name"],
        "label": spec["label"],
        "env_id": spec["env_id"],
        "seed": spec["seed"],
        "option_index": spec["option_index"],
        "options": json.dumps(spec["options"], sort_keys=True),
        "steps": n,
        "total_cost": float(costs.sum()),
        "mean_cost": float(costs.mean()) if n else float("nan"),
        "final_mean_cost": float(tail.mean()) if n else float("nan"),
        **{k: float(v) for k, v in ep["scores"].items()},
    }
    for key, values in ep["metrics"].items():
        row.update(_dim_columns(key, values))
    row.update(
        act_ms_mean=float(act.mean() * 1e3) if n else float("nan"),
        act_ms_median=float(np.median(act) * 1e3) if n else float("nan"),
        act_ms_max=float(act.max() * 1e3) if n else float("nan"),
        wall_s=float(ep["wall_s"]),
        overhead_ms_per_step=float((ep["wall_s"] - act.sum()) / max(n, 1) * 1e3),
    )
    return row


def summarise(episodes: Sequence[dict[str, Any]]) -> dict[str, dict[str, Any]]:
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


def markdown_table(episodes: Sequence[dict[str, Any]]) -> str:
    """One row per agent: successes (where scored), costs, smoothness, plan change, act time."""
    if not episodes:
        return "(no finished episodes)"
    by_agent: dict[str, list[dict[str, Any]]] = {}
    for ep in episodes:
        by_agent.setdefault(ep["spec"]["agent_name"], []).append(ep)
    has_success = all("success" in ep["scores"] for ep in episodes)
    extra = TABLE_COLUMNS.get(episodes[0]["spec"]["env_id"], [])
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
    ]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for eps in by_agent.values():
        rows = [episode_row(e) for e in eps]
        cells = [eps[0]["spec"]["label"], str(len(eps))]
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

        def dims(key: str, _eps: list[dict[str, Any]] = eps) -> np.ndarray:
            return np.nanmean(np.array([e["metrics"][key] for e in _eps], dtype=float), axis=0)

        act = np.concatenate([np.asarray(e["act_seconds"]) for e in eps]) * 1e3
        plan = np.array([e["metrics"]["plan_change"] for e in eps], dtype=float)
        cells += [
            f"{total.mean():.0f} ± {total.std():.0f}",
            f"{final.mean():.3f}",
            _fmt(dims("mean_abs_diff"), 4),
            _fmt(dims("mean_abs_diff2"), 4),
            _fmt(dims("smoothness_sm"), 5),
            _fmt(np.nanmean(plan, axis=0), 4) if np.isfinite(plan).any() else "-",
            f"{np.median(act):.2f}" if len(act) else "-",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_csv(path: Path, episodes: Sequence[dict[str, Any]]) -> None:
    rows = [episode_row(ep) for ep in episodes]
    fields = list(dict.fromkeys(k for r in rows for k in r))
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)
    os.replace(tmp, path)


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def write_actions(path: Path, episodes: Sequence[dict[str, Any]]) -> None:
    """``<episode_id>/actions`` (N, m), ``/costs`` (N,), ``/act_seconds`` (N,) per episode."""
    arrays: dict[str, np.ndarray] = {}
    for ep in episodes:
        key = ep["spec"]["episode_id"]
        for name in ("actions", "costs", "act_seconds"):
            arrays[f"{key}/{name}"] = np.asarray(ep[name])
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(tmp, **arrays)  # type: ignore[arg-type]
    os.replace(tmp, path)


def plot_figures(episodes: Sequence[dict[str, Any]], out: Path) -> list[Path]:
    """Cost curves, action traces and their amplitude spectra (one line per agent)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not episodes:
        return []
    agents = list(dict.fromkeys(ep["spec"]["agent_name"] for ep in episodes))
    labels = {ep["spec"]["agent_name"]: ep["spec"]["label"] for ep in episodes}
    options = sorted({ep["spec"]["option_index"] for ep in episodes})
    opt_text = {
        ep["spec"]["option_index"]: json.dumps(ep["spec"]["options"]) or "{}" for ep in episodes
    }
    env_id = episodes[0]["spec"]["env_id"]
    colors = {a: f"C{i % 10}" for i, a in enumerate(agents)}
    paths = []

    # cost curves: one panel per reset option (mean over seeds) and one over all episodes
    panels: list[int | None] = [*options[:7], None]
    ncol = min(4, len(panels))
    nrow = int(np.ceil(len(panels) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(4 * ncol, 3.2 * nrow), squeeze=False)
    for ax, opt in zip(axes.flat, panels, strict=False):
        for a in agents:
            curves = [
                np.asarray(ep["costs"])
                for ep in episodes
                if ep["spec"]["agent_name"] == a
                and (opt is None or ep["spec"]["option_index"] == opt)
            ]
            if not curves:
                continue
            n = min(len(c) for c in curves)
            mean = np.mean([c[:n] for c in curves], axis=0)
            ax.plot(np.maximum(mean, 1e-2), color=colors[a], label=labels[a], lw=1.2)
        ax.set_yscale("log")
        ax.set_title("all episodes" if opt is None else opt_text[opt], fontsize=9)
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(panels) :]:
        ax.axis("off")
    axes[0, 0].set_ylabel("cost per step (clamped at 0.01)")
    axes.flat[len(panels) - 1].legend(fontsize=8)
    fig.suptitle(f"{env_id}: cost per step (mean over seeds)")
    fig.tight_layout()
    paths.append(out / "costs.png")
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)

    # action traces of the first seed per reset option, one row per action dimension
    first_seed = min(ep["spec"]["seed"] for ep in episodes)
    m = np.asarray(episodes[0]["actions"]).reshape(len(episodes[0]["costs"]), -1).shape[1]
    shown = options[:4]
    fig, axes = plt.subplots(
        m, len(shown), figsize=(4.5 * len(shown), 2.6 * m), squeeze=False, sharex=True
    )
    for j, opt in enumerate(shown):
        for ep in episodes:
            s = ep["spec"]
            if s["option_index"] != opt or s["seed"] != first_seed:
                continue
            acts = np.asarray(ep["actions"]).reshape(len(ep["costs"]), -1)
            t = np.arange(len(acts)) / ep["sample_rate"]
            for d in range(m):
                axes[d, j].plot(
                    t,
                    acts[:, d],
                    color=colors[s["agent_name"]],
                    lw=0.9,
                    label=labels[s["agent_name"]],
                )
        axes[0, j].set_title(f"seed {first_seed}, {opt_text[opt]}", fontsize=9)
        axes[-1, j].set_xlabel("time (s)")
    for d in range(m):
        axes[d, 0].set_ylabel(f"action[{d}]")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    paths.append(out / "actions.png")
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)

    # amplitude spectra of the normalised actions, mean over episodes
    fig, axes = plt.subplots(1, m, figsize=(5.5 * m, 3.5), squeeze=False)
    for a in agents:
        mine = [ep for ep in episodes if ep["spec"]["agent_name"] == a and len(ep["costs"]) > 2]
        if not mine:
            continue
        n = min(len(ep["costs"]) for ep in mine)
        rng = np.asarray(mine[0]["action_range"], dtype=float)
        rng_arg = rng if np.all(np.isfinite(rng) & (rng > 0)) else None
        spectra = []
        for ep in mine:
            acts = np.asarray(ep["actions"]).reshape(len(ep["costs"]), -1)[:n]
            freqs, amps = amplitude_spectrum(acts, ep["sample_rate"], rng_arg)
            spectra.append(amps)
        mean = np.mean(spectra, axis=0)
        for d in range(m):
            axes[0, d].plot(
                freqs, np.maximum(mean[:, d], 1e-6), color=colors[a], lw=1.0, label=labels[a]
            )
    for d in range(m):
        axes[0, d].set_yscale("log")
        axes[0, d].set_xlabel("frequency (Hz)")
        axes[0, d].set_title(f"amplitude spectrum of action[{d}] / range", fontsize=9)
        axes[0, d].grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    paths.append(out / "spectra.png")
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)

    hook = EXTRA_FIGURES.get(env_id)
    if hook is not None:
        paths += hook(episodes, out)
    return paths


def _kart_figures(episodes: Sequence[dict[str, Any]], out: Path) -> list[Path]:
    """``kart_trajectories.png``: each agent's path over the track (first seed and reset option,
    broken at off-track resets); ``kart_corners.png``: per corner, each agent's mean traversal
    time over its episodes (no bar where the corner was never completed)."""
    import gymnasium as gym
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import smppi_gym  # noqa: F401  (registers the env)
    from smppi_gym.envs.kart.env import plot_trajectories

    spec0 = episodes[0]["spec"]
    env = gym.make(spec0["env_id"], **spec0["env_kwargs"])
    course, friction = env.unwrapped.course, env.unwrapped.friction  # type: ignore[attr-defined]
    env.close()
    agents = list(dict.fromkeys(ep["spec"]["agent_name"] for ep in episodes))
    labels = {ep["spec"]["agent_name"]: ep["spec"]["label"] for ep in episodes}
    first = min((ep["spec"]["seed"], ep["spec"]["option_index"]) for ep in episodes)
    paths: dict[str, np.ndarray] = {}
    for ep in episodes:
        s = ep["spec"]
        if (s["seed"], s["option_index"]) != first or ep.get("states") is None:
            continue
        xy = np.asarray(ep["states"], dtype=float)[:, :2]
        jump = np.flatnonzero(np.hypot(*np.diff(xy, axis=0).T) > 10.0) + 1  # resets
        xy = np.insert(xy, jump, np.nan, axis=0)
        laps = ep["scores"].get("laps", float("nan"))
        resets = ep["scores"].get("resets", float("nan"))
        paths[f"{labels[s['agent_name']]} ({laps:.0f} laps, {resets:.0f} resets)"] = xy
    written = []
    fig, ax = plt.subplots(figsize=(8, 8), layout="constrained")
    mappable = plot_trajectories(ax, course, paths, friction)
    if mappable is not None:
        fig.colorbar(mappable, ax=ax, label=f"road friction μ ({friction.name})", shrink=0.6)
    ax.set_title(
        f"{spec0['env_id']}: seed {first[0]}, option {first[1]} (× = last position)", fontsize=10
    )
    written.append(out / "kart_trajectories.png")
    fig.savefig(written[-1], dpi=100)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 3.8), layout="constrained")
    width = 0.8 / max(len(agents), 1)
    x = np.arange(len(KART_CORNERS))
    for i, a in enumerate(agents):
        mine = [ep for ep in episodes if ep["spec"]["agent_name"] == a]
        means = []
        for c in KART_CORNERS:
            vals = np.array([ep["scores"].get(f"C{c}_s", np.nan) for ep in mine], dtype=float)
            vals = vals[np.isfinite(vals)]
            means.append(vals.mean() if len(vals) else np.nan)
        pos = x + (i - (len(agents) - 1) / 2) * width
        ax.bar(pos, np.nan_to_num(np.asarray(means), nan=0.0), width, label=labels[a])
        for p, m in zip(pos, means, strict=True):
            if not np.isfinite(m):
                ax.text(p, 0.1, "N/A", ha="center", va="bottom", rotation=90, fontsize=7)
    ax.set_xticks(x, [f"C{c}" for c in KART_CORNERS])
    ax.set_ylabel("mean traversal time (s)")
    ax.set_title("corner traversal times (N/A: never completed)", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    written.append(out / "kart_corners.png")
    fig.savefig(written[-1], dpi=100)
    plt.close(fig)
    return written


EXTRA_FIGURES[KART_ID] = _kart_figures


# --------------------------------------------------------------------------------------------


def run_comparison(
    env_preset: str | EnvPreset = DEFAULT_ENV_PRESET,
    agents: Sequence[str] = DEFAULT_AGENTS,
    out: str | Path = "runs/compare",
    *,
    workers: int = 2,
    backend: str = "local",
    address: str | None = None,
    steps: int | None = None,
    seeds: Sequence[int] | None = None,
    figures: bool = True,
    progress: bool = True,
) -> ComparisonResult:
    """Run (or resume) a comparison and write every output; see the module docstring."""
    if backend not in ("local", "ray"):
        raise ValueError(f"backend must be 'local' or 'ray', got {backend!r}")
    if address is not None and backend != "ray":
        raise ValueError("--address needs --backend ray")
    preset = env_preset if isinstance(env_preset, EnvPreset) else load_env_preset(env_preset)
    specs = make_specs(preset, agents, steps=steps, seeds=seeds)
    out = Path(out)
    folder = out / "episodes"
    folder.mkdir(parents=True, exist_ok=True)
    episodes: dict[str, dict[str, Any]] = {}
    for spec in specs:
        ep = finished_episode(folder, spec)
        if ep is not None:
            episodes[spec.episode_id] = ep
    todo = [s for s in specs if s.episode_id not in episodes]
    failures: list[dict[str, str]] = []
    start = time.perf_counter()
    count = [0]

    def done(spec: EpisodeSpec, episode: dict[str, Any]) -> None:
        save_episode(folder, episode)
        episodes[spec.episode_id] = load_episode(folder / f"{spec.episode_id}.npz")
        count[0] += 1
        if progress:
            costs = np.asarray(episode["costs"])
            extra = "".join(f" {k}={v:g}" for k, v in episode["scores"].items())
            print(
                f"[{count[0]}/{len(todo)} {time.perf_counter() - start:5.0f}s] "
                f"{spec.episode_id:28s} cost={costs.sum():.1f}{extra}",
                flush=True,
            )

    def failed(spec: EpisodeSpec, message: str) -> None:
        failures.append({"episode_id": spec.episode_id, "error": message})
        count[0] += 1
        print(f"[{count[0]}/{len(todo)}] FAILED {spec.episode_id}: {message}", file=sys.stderr)

    if progress and len(todo) < len(specs):
        print(f"skipping {len(specs) - len(todo)} finished episode(s) found in {folder}")
    if todo:
        if backend == "ray":
            run_ray(todo, workers, done, failed, address)
        else:
            run_local(todo, workers, done, failed)
    finished = [episodes[s.episode_id] for s in specs if s.episode_id in episodes]
    table = markdown_table(finished)
    summary = {
        "env_preset": preset.name,
        "env_id": preset.env_id,
        "agents": list(dict.fromkeys(s.agent_name for s in specs)),
        "episodes_planned": len(specs),
        "episodes_finished": len(finished),
        "episodes_run_now": len(todo) - len(failures),
        "backend": backend,
        "workers": workers,
        "wall_s_this_run": time.perf_counter() - start,
        "failures": failures,
        "per_agent": summarise(finished),
    }
    _write_atomic(out / "summary.json", json.dumps(summary, indent=2, default=float) + "\n")
    _write_atomic(out / "table.md", table + "\n")
    if finished:
        write_csv(out / "episodes.csv", finished)
        write_actions(out / "actions.npz", finished)
        if figures:
            plot_figures(finished, out)
    return ComparisonResult(
        out=out,
        table=table,
        summary=summary,
        ran=len(todo) - len(failures),
        skipped=len(specs) - len(todo),
        failures=failures,
    )


def iter_specs(result_dir: Path) -> Iterable[dict[str, Any]]:
    """The finished episodes stored under ``result_dir/episodes``."""
    for path in sorted((result_dir / "episodes").glob("*.npz")):
        yield load_episode(path)
