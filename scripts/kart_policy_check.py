"""One KartTrack lap from a standing start per agent on development frictions: the tuning friction
(envs/kart_tuning.toml's corners) and ``--random`` frictions drawn with corners U(0.35, 1.0) and
the base U(0.5, 1.0) from ``numpy.random.default_rng(--draw-seed)``; a markdown table of laps,
resets and the lap time. For agents that do not plan (the kart SAC policies), as a check of a
policy before any held-out run; none of these frictions is a held-out preset's.

    python scripts/kart_policy_check.py --agents sac_blind sac_heldout --steps 1400
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import smppi_gym  # noqa: F401  (registers the envs)
from smppi_gym.agents import agent_env_kwargs, make_agent

KART_ID = "smppi_gym/KartTrack-v0"
TUNING = ([0.7, 0.9, 0.6, 1.0, 0.8, 0.5], 0.85)


def one_lap(agent_name: str, corner_mu: list[float], base_mu: float, steps: int, seed: int) -> str:
    """The cell of one agent on one friction: laps, resets and the lap time."""
    friction = {"scenario": "custom", "corner_mu": corner_mu, "base_mu": base_mu, "n_laps": 1}
    kwargs = agent_env_kwargs(KART_ID, agent_name, friction)
    env = gym.make(KART_ID, max_episode_steps=steps, **kwargs)
    agent = make_agent(KART_ID, agent_name, env_kwargs=kwargs)
    obs, info = env.reset(seed=seed)
    agent.reset(seed=seed)
    for _ in range(steps):
        obs, _, terminated, truncated, info = env.step(agent.act(obs, info))
        if terminated or truncated:
            break
    summary = env.unwrapped.episode_summary()
    laps, resets = summary["laps"], summary["resets"]
    if laps:
        return f"{laps} lap, {resets} resets, {summary['lap_times'][0]:.2f} s"
    return f"no lap in {steps / 10:g} s, {resets} resets"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--agents", nargs="+", default=["sac_heldout"], help="agent presets")
    parser.add_argument("--random", type=int, default=3, help="random frictions besides tuning")
    parser.add_argument("--draw-seed", type=int, default=2026, help="numpy seed of the draws")
    parser.add_argument("--steps", type=int, default=1100, help="steps per lap attempt")
    parser.add_argument("--seed", type=int, default=100, help="env and agent seed")
    args = parser.parse_args()
    rng = np.random.default_rng(args.draw_seed)
    roads = [("tuning", *TUNING)]
    for _ in range(args.random):
        corners = np.round(rng.uniform(0.35, 1.0, 6), 3).tolist()
        roads.append(("random", corners, round(float(rng.uniform(0.5, 1.0)), 3)))
    print("| friction (corners; base) | " + " | ".join(f"`{a}`" for a in args.agents) + " |")
    print("|---|" + "---|" * len(args.agents))
    for name, corners, base in roads:
        label = f"{name} ({', '.join(f'{c:g}' for c in corners)}; {base:g})"
        cells = [one_lap(a, corners, base, args.steps, args.seed) for a in args.agents]
        print(f"| {label} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
