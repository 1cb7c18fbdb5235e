"""Run one episode (in a worker), its typed record, and the per-episode files a rerun resumes
from."""

from __future__ import annotations

import io
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from smppi_gym.metrics import plan_change, smoothness_summary
from smppi_gym.runner.outputs import write_atomic
from smppi_gym.runner.specs import EpisodeSpec, agent_table, input_changes, request_changes
from smppi_gym.suites import find_suite

EPISODE_FORMAT = "smppi_gym.compare-episode/2"
ARRAYS = ("actions", "costs", "act_seconds")


@dataclass
class EpisodeResult:
    """One finished episode of N steps.

    Attributes:
        spec: what ran.
        actions: ``(N, m)`` applied actions; ``costs``: ``(N,)`` minus the reward;
            ``act_seconds``: ``(N,)`` wall time of each ``act``.
        states: ``(N + 1, ...)`` ``info["state"]`` where the env gives it, else None.
        wall_s: wall time of the whole episode; ``sample_rate``: control steps per second.
        action_range: per action dimension, high - low of the env's action box.
        metrics: per metric of :func:`smppi_gym.metrics.smoothness_summary` plus
            ``plan_change``, one value per action dimension (normalised by the range).
        scores: the env suite's scores (:attr:`smppi_gym.suites.Suite.score`).
        env_summary: the env's ``episode_summary()`` (after a JSON round trip), where it has one.
        nonfinite_commands: how many ``act`` calls found no finite sample cost
            (``diagnostics.all_nonfinite``: the controller kept its old plan). Non-zero means
            the agent's model or cost failed and its smoothness numbers say nothing.
        trace: the episode record's per-step trace (:attr:`~smppi_gym.evaluation.
            EpisodeRecord.trace`: the agent's reports and the info values the env's suite
            names in :attr:`~smppi_gym.suites.Suite.trace_info`), ``(N,)`` each.
    """

    spec: EpisodeSpec
    actions: np.ndarray
    costs: np.ndarray
    act_seconds: np.ndarray
    states: np.ndarray | None
    wall_s: float
    sample_rate: float
    action_range: list[float]
    metrics: dict[str, list[float]]
    scores: dict[str, float] = field(default_factory=dict)
    env_summary: dict[str, Any] | None = None
    nonfinite_commands: int = 0
    trace: dict[str, np.ndarray] = field(default_factory=dict)


TRACE_PREFIX = "trace/"
"""The npz key prefix of a trace array (:attr:`EpisodeResult.trace`)."""


def env_sample_rate(env: Any) -> float:
    """Control steps per second: the env's ``dt`` (or ``params.dt``), else its render fps."""
    base = env.unwrapped
    for holder in (base, getattr(base, "params", None)):
        dt = getattr(holder, "dt", None)
        if isinstance(dt, (int, float)) and dt > 0:
            return 1.0 / float(dt)
    fps = base.metadata.get("render_fps")
    return float(fps) if fps else 1.0


def _metrics(rec: Any, action_range: np.ndarray, sample_rate: float) -> dict[str, list[float]]:
    """Smoothness per action dimension, normalised by the range where it is finite."""
    rng = action_range if np.all(np.isfinite(action_range) & (action_range > 0)) else None
    m = rec.actions.shape[1] if rec.actions.ndim == 2 and len(rec.actions) else 1
    metrics = {k: v.tolist() for k, v in smoothness_summary(rec.actions, sample_rate, rng).items()}
    plans = rec.nominal_plans
    metrics["plan_change"] = (
        plan_change(plans, rng).tolist() if plans is not None else [float("nan")] * m
    )
    return metrics


def run_spec(spec: EpisodeSpec, *, trusted: bool = False) -> EpisodeResult:
    """Run one episode (in a worker): the env, then the agent acting in it (from the spec's
    table, with the env's spaces; ``trusted`` allows agents that run code from files), then the
    suite's scores."""
    import gymnasium as gym
    import torch

    import smppi_gym  # noqa: F401  (registers the envs in a fresh worker)
    from smppi_gym.agents.factory import make_agent_from_table
    from smppi_gym.evaluation import run_episode

    torch.set_num_threads(1)
    suite = find_suite(spec.env_id)
    env = gym.make(spec.env_id, **spec.env_kwargs)
    try:
        agent = make_agent_from_table(
            spec.env_id,
            agent_table(spec),
            name=spec.agent_name,
            env_kwargs=spec.env_kwargs,
            spaces=(env.observation_space, env.action_space),
            trusted=trusted,
        )
        is_mpc = getattr(agent, "diagnostics", None) is not None or hasattr(agent, "controller")
        start = time.perf_counter()
        rec = run_episode(
            env,
            agent,
            seed=spec.seed,
            options=spec.options,
            max_steps=spec.steps,
            keep_plans=is_mpc,
            stop_on_done=spec.stop_on_done,
            info_keys=suite.trace_info if suite is not None else (),
        )
        wall = time.perf_counter() - start
        space = env.action_space
        low = np.asarray(getattr(space, "low", np.nan), dtype=np.float64).reshape(-1)
        high = np.asarray(getattr(space, "high", np.nan), dtype=np.float64).reshape(-1)
        sample_rate = env_sample_rate(env)
        summary_fn = getattr(env.unwrapped, "episode_summary", None)
        env_summary = summary_fn() if callable(summary_fn) else None
    finally:
        env.close()
    result = EpisodeResult(
        spec=spec,
        actions=rec.actions,
        costs=rec.costs,
        act_seconds=rec.act_seconds,
        states=rec.states,
        wall_s=wall,
        sample_rate=sample_rate,
        action_range=(high - low).tolist(),
        metrics=_metrics(rec, high - low, sample_rate),
        env_summary=(
            json.loads(json.dumps(env_summary, default=float)) if env_summary is not None else None
        ),
        nonfinite_commands=int(np.count_nonzero(rec.all_nonfinite)),
        trace=rec.trace,
    )
    if suite is not None and suite.score is not None:
        result.scores = suite.score(result)
    return result


def save_episode(folder: Path, episode: EpisodeResult) -> Path:
    """Write ``folder/<episode_id>.npz`` atomically (temporary file, then rename)."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{episode.spec.episode_id}.npz"
    meta = {
        "format": EPISODE_FORMAT,
        "spec": asdict(episode.spec),
        "wall_s": episode.wall_s,
        "sample_rate": episode.sample_rate,
        "action_range": episode.action_range,
        "metrics": episode.metrics,
        "scores": episode.scores,
        "env_summary": episode.env_summary,
        "nonfinite_commands": episode.nonfinite_commands,
    }
    arrays = {k: np.asarray(getattr(episode, k), dtype=np.float64) for k in ARRAYS}
    arrays["meta"] = np.array(json.dumps(meta, default=float))
    if episode.states is not None:
        arrays["states"] = np.asarray(episode.states, dtype=np.float64)
    for key, values in episode.trace.items():
        arrays[TRACE_PREFIX + key] = np.asarray(values, dtype=np.float64)
    buf = io.BytesIO()
    np.savez(buf, **arrays)  # type: ignore[arg-type]
    return write_atomic(path, lambda f: f.write(buf.getvalue()), fsync=True)


def load_episode(path: Path) -> EpisodeResult:
    """An episode written by :func:`save_episode`; ValueError if unreadable."""
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            if meta.get("format") != EPISODE_FORMAT:
                raise ValueError("not a comparison episode file")
            episode = EpisodeResult(
                spec=EpisodeSpec(**meta["spec"]),
                **{k: data[k] for k in ARRAYS},
                states=data["states"] if "states" in data else None,
                wall_s=float(meta["wall_s"]),
                sample_rate=float(meta["sample_rate"]),
                action_range=list(meta["action_range"]),
                metrics=dict(meta["metrics"]),
                scores=dict(meta["scores"]),
                env_summary=meta["env_summary"],
                nonfinite_commands=int(meta.get("nonfinite_commands", 0)),
                trace={
                    k.removeprefix(TRACE_PREFIX): data[k]
                    for k in data.files
                    if k.startswith(TRACE_PREFIX)
                },
            )
    except Exception as err:
        raise ValueError(f"{path}: unreadable episode file ({err})") from err
    return episode


@dataclass(frozen=True)
class Stored:
    """What ``folder`` holds for a spec (:func:`stored_episode`): ``episode`` when it is still
    valid; otherwise ``stale`` (why it reruns: an input changed, the file is unreadable) or
    ``conflict`` (it answers another request: another run's result), both empty when there is
    no file."""

    episode: EpisodeResult | None = None
    stale: tuple[str, ...] = ()
    conflict: tuple[str, ...] = ()


def stored_episode(folder: Path, spec: EpisodeSpec) -> Stored:
    """Whether ``folder/<episode_id>.npz`` is a valid result for ``spec``: the same request
    (:data:`~smppi_gym.runner.specs.REQUEST_FIELDS`) and the same inputs (the resolved agent
    table's hash, the sha256 of every file the agent reads, the package version)."""
    path = folder / f"{spec.episode_id}.npz"
    if not path.is_file():
        return Stored()
    try:
        episode = load_episode(path)
    except ValueError:
        return Stored(stale=("unreadable file",))
    if asdict(episode.spec) == asdict(spec):
        return Stored(episode=episode)
    conflict = request_changes(episode.spec, spec)
    if conflict:
        return Stored(conflict=tuple(conflict))
    return Stored(stale=tuple(input_changes(episode.spec, spec)) or ("spec changed",))
