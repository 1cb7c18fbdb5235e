"""One KartTrack lap of an MPC agent preset, with the resets and the corner of each.

The diagnostic behind docs/kart_study.md ("Why the learned-model MPC leaves the track"):

    python scripts/kart_lap_check.py --agent smppi --scenario validation --seed 0
    python scripts/kart_lap_check.py --agent smppi --integration unbounded --track-margin 1

With a friction-aware preset the env gives the preset's observation; ``--told MU`` overwrites
the friction it carries with ``MU`` everywhere (the "told a constant" probe). With an
estimated-friction preset it also prints, per corner pass, the true friction and the mean of
the estimate the planner read under the car (``estimate``: the script reads the true friction,
the agent never does).

``--integration unbounded`` swaps in, for this process only, an earlier reading of
SMPPI's cumulative integration (``clamp(a_{-1} + cumsum(V) dt)``, the unclipped noise in the
update, the plan integrated the same way), which winds up past the action bounds;
it is here to compare against, not offered by the package.
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import torch

import smppi_gym  # noqa: F401  (registers the envs)
from smppi_gym.agents.factory import agent_env_kwargs, make_mpc_agent
from smppi_gym.control import bounds
from smppi_gym.envs.kart.geometry import TrackGeometry
from smppi_gym.envs.kart.scenario import scenario_from_env_kwargs
from smppi_gym.presets import load_agent_preset

KART_ID = "smppi_gym/KartTrack-v0"
SCENARIOS = {
    "validation": {"scenario": "validation"},
    # envs/kart_tuning.toml's friction
    "tuning": {"scenario": "custom", "corner_mu": [0.7, 0.9, 0.6, 1.0, 0.8, 0.5], "base_mu": 0.85},
}


class UnboundedCumulative(bounds.Cumulative):
    """The earlier cumulative reading: clamp after the cumsum, noise not clipped."""

    def samples(self, derivs, plan_u, plan_a, start):  # type: ignore[no-untyped-def]
        actions = self.box.clamp_(torch.cumsum(derivs, dim=-2).mul_(self.dt).add_(start))
        return actions, torch.sub(derivs, plan_u, out=self._eps)

    def plan(self, plan_u, plan_a, start):  # type: ignore[no-untyped-def]
        return plan_u, self.box.clamp_(torch.cumsum(plan_u, dim=-2).mul_(self.dt).add_(start))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--agent", default="smppi", help="an MPC agent preset")
    parser.add_argument("--scenario", default="validation", choices=sorted(SCENARIOS))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=1100)
    parser.add_argument("--integration", default="bounded", choices=["bounded", "unbounded"])
    parser.add_argument("--track-margin", type=float, default=0.0, help="cost.track_margin (m)")
    parser.add_argument("--samples", type=int, default=None, help="K (default: the preset's)")
    parser.add_argument("--told", type=float, default=None, help="paper_mu's friction := MU")
    parser.add_argument("--laps", type=int, default=1, help="n_laps (--steps: the total)")
    parser.add_argument(
        "--weights", default=None, help="model_options.weights (a shipped stem or a .pt path)"
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.integration == "unbounded":
        bounds.Cumulative = UnboundedCumulative  # type: ignore[misc]
    _, table = load_agent_preset(args.agent, KART_ID)
    if args.track_margin:
        table = {**table, "cost": {**table.get("cost", {}), "track_margin": args.track_margin}}
    if args.weights is not None:
        options = {**table.get("model_options", {}), "weights": args.weights}
        table = {**table, "model_options": options}
    overrides = {} if args.samples is None else {"num_samples": args.samples}
    kwargs = agent_env_kwargs(
        KART_ID, args.agent, {**SCENARIOS[args.scenario], "n_laps": args.laps}
    )
    agent = make_mpc_agent(KART_ID, table, name=args.agent, env_kwargs=kwargs, overrides=overrides)
    env = gym.make(KART_ID, **kwargs, max_episode_steps=args.steps)
    truth = scenario_from_env_kwargs(kwargs)
    geometry = TrackGeometry(truth.course, truth.friction)
    estimator = getattr(agent.task, "estimator", None)
    obs, info = env.reset(seed=args.seed)
    agent.reset(seed=args.seed)
    corners: list[int] = []
    passes: list[dict[str, float]] = []  # one per corner pass: true mu, estimates read
    start, steps_run = time.perf_counter(), 0
    while steps_run < args.steps:
        steps_run += 1
        corner = int(info["corner"])
        if args.told is not None:
            obs = obs.copy()
            obs[6:] = args.told
        action = agent.act(obs, info)
        if estimator is not None and corner:
            s = float(agent.task._s)
            if not passes or passes[-1]["corner"] != corner:
                passes.append({"corner": corner, "lap": int(info["lap"]), "true": geometry.mu(s)})
                passes[-1]["read"] = []  # type: ignore[assignment]
            passes[-1]["read"].append(estimator.value_at(s))  # type: ignore[attr-defined]
        obs, _, terminated, truncated, info = env.step(action)
        if info["off_track"]:
            corners.append(corner)
        if terminated or truncated:
            break
    summary = {**vars(args), "resets": len(corners), "reset_corners": corners}
    summary |= {"laps": int(info["lap"]), "steps_run": steps_run}
    episode = env.unwrapped.episode_summary()  # type: ignore[attr-defined]
    summary["lap_time_s"], summary["lap_times_s"] = episode["mean_lap_time"], episode["lap_times"]
    summary["wall_s"] = round(time.perf_counter() - start)
    if passes:
        summary["estimate"] = [
            {
                "corner": p["corner"],
                "lap": p["lap"],
                "true": p["true"],
                "mean": round(sum(p["read"]) / len(p["read"]), 3),  # type: ignore[arg-type]
                "last": round(p["read"][-1], 3),  # type: ignore[index]
            }
            for p in passes
        ]
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
