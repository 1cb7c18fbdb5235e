"""The controller's memory estimate per command against the memory a command really takes.

Builds the MPC agent of an agent preset on an env preset's env with the given K and T, runs two
commands, and prints the growth of the process's peak resident memory over those commands
(``ru_maxrss`` after them minus the resident memory before the agent is built, one torch
thread, after a warm-up agent at K = 8, T = 2 has loaded every code path) beside the estimate
the controller checked at construction
(:func:`smppi_gym.control.memory.act_memory_bytes`). Run each size in a fresh process:
the peak is the process's.

Usage::

    python benchmarks/bench_act_memory.py ENV_ID AGENT_PRESET K T ENV_PRESET
    python benchmarks/bench_act_memory.py smppi_gym/KartTrack-v0 smppi 20000 200 kart_tiny
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import resource

import gymnasium as gym
import torch

import smppi_gym  # noqa: F401  (registers the envs)
from smppi_gym.agents.factory import make_mpc_agent
from smppi_gym.control import controllers
from smppi_gym.presets import load_agent_preset, load_env_preset


def resident_bytes() -> int:
    """The process's resident memory now (Linux ``/proc/self/statm``)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("env_id")
    parser.add_argument("agent_preset")
    parser.add_argument("num_samples", type=int)
    parser.add_argument("horizon", type=int)
    parser.add_argument("env_preset")
    args = parser.parse_args()
    torch.set_num_threads(1)
    kwargs = load_env_preset(args.env_preset).kwargs
    env = gym.make(args.env_id, **kwargs)
    obs, info = env.reset(seed=0)
    _, table = load_agent_preset(args.agent_preset, args.env_id)
    estimates: list[int] = []
    check = controllers.check_act_memory

    def recording_check(*a: object) -> int:
        estimates.append(check(*a))  # type: ignore[arg-type]
        return estimates[-1]

    controllers.check_act_memory = recording_check  # type: ignore[assignment]

    def agent(k: int, t: int) -> object:
        overrides = {"num_samples": k, "horizon": t}
        return make_mpc_agent(args.env_id, table, overrides=overrides, env_kwargs=kwargs)

    warm = agent(8, 2)
    warm.reset(0)  # type: ignore[attr-defined]
    for _ in range(2):
        warm.act(obs, info)  # type: ignore[attr-defined]
    del warm
    gc.collect()
    before = resident_bytes()
    peak_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    mpc = agent(args.num_samples, args.horizon)
    mpc.reset(0)  # type: ignore[attr-defined]
    for _ in range(2):
        action = mpc.act(obs, info)  # type: ignore[attr-defined]
        obs, _, _, _, info = env.step(action)
    peak = max(peak_before, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)
    print(
        json.dumps(
            {
                "env": args.env_id,
                "preset": args.agent_preset,
                "K": args.num_samples,
                "T": args.horizon,
                "estimate_MiB": round(estimates[-1] / 2**20, 1),
                "measured_MiB": round((peak - before) / 2**20, 1),
            }
        )
    )


if __name__ == "__main__":
    main()
