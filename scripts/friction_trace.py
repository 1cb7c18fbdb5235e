"""What the friction estimator did in a recorded episode, step by step, and what other rules
would have made of the same drive.

Rebuilds the episode's agent from its stored spec (preset plus the study's updates), re-steps
its env from the same seed with the recorded actions (the env is deterministic, so the agent's
observations come back exactly), and feeds them to the agent's own planning task, which holds
the estimator; the controller never runs, so a 5-lap episode replays in seconds. Printed, as
JSON lines:

- a ``drop`` line each time the drop rule scaled the map (step, s, lap, the scale, the bins);
- with ``--s A B`` (m along the track) or ``--steps A B``: a ``window`` line for each new verdict
  there (the consistent interval ``lo``-``hi``, ``best``, whether both ends are refuted, the
  largest grip the window used in g, v_x);
- a ``summary``: whether the replayed estimate equals the recorded trace bit for bit (it must,
  with the episode's own settings: that proves the replay faithful), and the excited
  corner-laps whose estimate misses 0.05 from lap ``--from-lap`` on, with the recorded estimate
  and with the replayed one.

``--config JSON`` replaces estimator settings (``FrictionEstimatorConfig`` fields) for the
replay: the drive stays the recorded one, so this scores the estimate a rule change would have
given on it, not what the planner would then have done. The script reads the true friction (the
env's info) only to score; the estimator never sees it.

    python scripts/friction_trace.py \
        runs/kart_estimation/validation/episodes/smppi_estimated__learned__margin1__s0__o0.npz
    python scripts/friction_trace.py EPISODE.npz --s 700 770 --steps 1600 1660
    python scripts/friction_trace.py EPISODE.npz --config '{"limit_share": 0.9}'
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

import smppi_gym  # noqa: F401  (registers the envs)
from smppi_gym.agents.factory import make_agent_from_table
from smppi_gym.envs.kart.task import KartEstimatedFrictionTask
from smppi_gym.models.friction_estimator import FrictionEstimator
from smppi_gym.runner.episodes import load_episode
from smppi_gym.runner.specs import agent_table
from smppi_gym.studies.kart_estimation import ERROR_TARGET, corner_passes


def estimator_task(episode: Any, config: dict[str, Any]) -> KartEstimatedFrictionTask:
    """The episode's agent's planning task, its estimator's settings updated by ``config``."""
    spec = episode.spec
    agent = make_agent_from_table(
        spec.env_id, agent_table(spec), name=spec.agent_name, env_kwargs=spec.env_kwargs
    )
    task = getattr(agent, "task", None)
    if not isinstance(task, KartEstimatedFrictionTask) or not isinstance(
        task.estimator, FrictionEstimator
    ):
        raise SystemExit(f"{spec.agent}: not an agent that estimates the friction")
    if config:
        old = task.estimator
        fields = {f.name for f in dataclasses.fields(old.config)}
        unknown = sorted(set(config) - fields)
        if unknown:
            raise SystemExit(f"--config: unknown fields {unknown}; known: {sorted(fields)}")
        new_config = dataclasses.replace(old.config, **config)
        task.estimator = FrictionEstimator(old.model, old.track_length, new_config)
    return task


def in_range(value: float, bounds: list[float] | None) -> bool:
    return bounds is not None and bounds[0] <= value <= bounds[1]


def replay(episode: Any, task: KartEstimatedFrictionTask, args: argparse.Namespace) -> np.ndarray:
    """The estimate under the car ``(N,)`` at every recorded step; prints drops and windows."""
    spec = episode.spec
    estimator = task.estimator
    assert isinstance(estimator, FrictionEstimator)
    env = gym.make(spec.env_id, **spec.env_kwargs)
    obs, info = env.reset(seed=spec.seed, options=spec.options)
    task.reset()
    estimates = np.empty(len(episode.actions))
    verdict = None
    for t, action in enumerate(episode.actions):
        if info.get("off_track", False):
            task.reset()
        before, written_before = estimator.values.copy(), estimator.written.copy()
        task.state_from(np.asarray(obs, np.float64), info)
        estimates[t] = task.trace()["friction_estimate"]
        where = {"step": t, "s": round(float(info["s"]), 1), "lap": int(info["lap"]) + 1}
        new = estimator.last_verdict
        if new is not None and new is not verdict:
            # A drop scales bins an earlier pass wrote, outside the window's own bins.
            others = np.ones(estimator.n_bins, bool)
            others[new.bins] = False
            scaled = others & (written_before >= 0) & (estimator.values < before - 1e-12)
            if scaled.sum() > 1:
                ratio = estimator.values[scaled] / before[scaled]
                line = {"event": "drop", **where, "scale": round(float(np.median(ratio)), 3)}
                print(json.dumps({**line, "bins_scaled": int(scaled.sum())}))
            if in_range(t, args.steps) or in_range(float(info["s"]), args.s):
                # the grip the window used (what limit_share holds its verdict to)
                grip = max(w.grip for w in estimator._window if w.informative)
                window = {
                    "event": "window",
                    **where,
                    "v_x": round(float(obs[0]), 2),
                    "lo": round(new.lo, 3),
                    "hi": round(new.hi, 3),
                    "best": round(new.best, 3),
                    "bounded": new.bounded(np.asarray(estimator.config.hypotheses)),
                    "grip_g": round(grip, 3),
                }
                print(json.dumps(window))
            verdict = new
        task.record(np.asarray(action, np.float64))
        obs, _, _, _, info = env.step(action)
    env.close()
    return estimates


def misses(episode: Any, from_lap: int) -> list[dict[str, Any]]:
    """The excited corner passes from lap ``from_lap`` whose mean estimate misses the target."""
    return [
        {"lap": r["lap"], "corner": r["corner"], "true_mu": round(r["true_mu"], 3)}
        | {"error": round(r["error_mean"], 3)}
        for r in corner_passes(episode)
        if r["excited"] and r["lap"] >= from_lap and abs(r["error_mean"]) > ERROR_TARGET
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("episode", type=Path, help="an episode .npz of an estimated agent")
    parser.add_argument("--config", default="{}", help="FrictionEstimatorConfig fields, JSON")
    parser.add_argument("--s", type=float, nargs=2, metavar=("FROM", "TO"))
    parser.add_argument("--steps", type=int, nargs=2, metavar=("FROM", "TO"))
    parser.add_argument("--from-lap", type=int, default=2, help="misses counted from this lap")
    args = parser.parse_args()
    torch.set_num_threads(1)
    episode = load_episode(args.episode)
    recorded = episode.trace.get("friction_estimate")
    if recorded is None or episode.states is None:
        sys.exit(f"{args.episode}: no friction estimate or states were recorded")
    config = json.loads(args.config)
    estimates = replay(episode, estimator_task(episode, config), args)
    same = bool(np.array_equal(estimates, recorded, equal_nan=True))
    differ = np.flatnonzero(~np.isclose(estimates, recorded, rtol=0.0, atol=0.0, equal_nan=True))
    replayed = dataclasses.replace(episode, trace={**episode.trace, "friction_estimate": estimates})
    summary = {
        "event": "summary",
        "steps": len(estimates),
        "config": config,
        "same_as_recorded": same,
        "first_difference_step": int(differ[0]) if differ.size else None,
        "misses_recorded": misses(episode, args.from_lap),
        "misses_replayed": misses(replayed, args.from_lap),
        "mean_abs_error_replayed": round(
            float(np.nanmean(np.abs(estimates - episode.trace["info:mu"]))), 4
        ),
    }
    print(json.dumps(summary))
    if not config and not same:
        sys.exit("the replay does not reproduce the recorded estimate")


if __name__ == "__main__":
    main()
