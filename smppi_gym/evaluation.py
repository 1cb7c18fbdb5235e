"""Run an agent on an env and record what happened at every step."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from smppi_gym.agents.base import Agent


@dataclass
class EpisodeRecord:
    """Per-step records of one episode (N steps).

    Attributes:
        observations: ``(N + 1, obs_dim)`` including the initial one.
        actions: ``(N, m)`` returned by the agent.
        costs: ``(N,)`` minus the env's reward.
        act_seconds: ``(N,)`` wall time of each ``agent.act``.
        states: ``(N + 1, ...)`` ``info["state"]`` where the env provides it.
        effective_sample_size: ``(N,)`` controller ESS (NaN for agents without diagnostics).
        all_nonfinite: ``(N,)`` True where the controller found no finite sample cost and kept
            its previous plan (``diagnostics.all_nonfinite``; False for agents without
            diagnostics). A model that returns NaN every step makes this True throughout
            while the actions stay finite (and look perfectly smooth).
        nominal_plans: ``(N, T, m)`` the updated plan of each step, for chattering plots
            (SMPPI: the action sequence A), when ``keep_plans``.
        trace: per step, each value the agent's ``trace()`` reports after its act (an
            estimated-friction MPC agent: the friction it estimates under the car) and, as
            ``info:<key>``, each of ``info_keys`` of the info the act was given; ``(N,)`` each.
        final_info: the last info dict.
    """

    observations: np.ndarray
    actions: np.ndarray
    costs: np.ndarray
    act_seconds: np.ndarray
    states: np.ndarray | None
    effective_sample_size: np.ndarray
    all_nonfinite: np.ndarray
    nominal_plans: np.ndarray | None
    trace: dict[str, np.ndarray] = field(default_factory=dict)
    final_info: dict[str, Any] = field(default_factory=dict)


def run_episode(
    env: gym.Env,
    agent: Agent,
    *,
    seed: int | None = None,
    options: dict[str, Any] | None = None,
    max_steps: int | None = None,
    keep_plans: bool = False,
    agent_seed: int | None = None,
    stop_on_done: bool = True,
    info_keys: Sequence[str] = (),
) -> EpisodeRecord:
    """Reset ``env`` (``seed``, ``options``) and ``agent`` (``agent_seed``, default ``seed``) and
    run until termination, truncation or ``max_steps``; ``info_keys``: the info values to trace
    (:attr:`EpisodeRecord.trace`)."""
    obs, info = env.reset(seed=seed, options=options)
    missing = [key for key in info_keys if key not in info]
    if missing:
        raise ValueError(f"info_keys {missing} are not in the env's info; it has {sorted(info)}")
    agent.reset(seed if agent_seed is None else agent_seed)
    observations, actions, costs, times, states, ess, plans = [obs], [], [], [], [], [], []
    nonfinite: list[bool] = []
    trace: dict[str, list[float]] = {}
    agent_trace = getattr(agent, "trace", None)
    if "state" in info:
        states.append(np.asarray(info["state"]).copy())
    step = 0
    while max_steps is None or step < max_steps:
        start = time.perf_counter()
        action = agent.act(obs, info)
        times.append(time.perf_counter() - start)
        traced = {f"info:{key}": float(info[key]) for key in info_keys}
        traced |= agent_trace() if callable(agent_trace) else {}
        for key, value in traced.items():
            trace.setdefault(key, []).append(value)
        diag = getattr(agent, "diagnostics", None)
        ess.append(diag.effective_sample_size if diag is not None else np.nan)
        nonfinite.append(bool(getattr(diag, "all_nonfinite", False)))
        if keep_plans and diag is not None:
            plan = diag.nominal_actions if diag.nominal_actions is not None else diag.nominal
            plans.append(plan.cpu().numpy())
        obs, reward, terminated, truncated, info = env.step(action)
        observations.append(obs)
        actions.append(np.asarray(action, dtype=np.float64).reshape(-1))
        costs.append(-float(reward))
        if "state" in info:
            states.append(np.asarray(info["state"]).copy())
        step += 1
        if stop_on_done and (terminated or truncated):
            break
    return EpisodeRecord(
        observations=np.asarray(observations),
        actions=np.asarray(actions),
        costs=np.asarray(costs),
        act_seconds=np.asarray(times),
        states=np.asarray(states) if states else None,
        effective_sample_size=np.asarray(ess, dtype=np.float64),
        all_nonfinite=np.asarray(nonfinite, dtype=bool),
        nominal_plans=np.asarray(plans) if plans else None,
        trace={key: np.asarray(values, dtype=np.float64) for key, values in trace.items()},
        final_info=info,
    )
