"""One KartTrack MPC ``act`` at the paper's size, against its compute floor.

Builds the shipped ``mppi`` and ``smppi`` presets for ``smppi_gym/KartTrack-v0`` through the
agent factory (``--models``: the learned vehicle model with its default h = 4 and its
paper-protocol h = 2 weights, the friction-aware h = 2 models of the kart studies told the
friction, the ``_estimated`` presets that estimate it, the oracle twin, the twin compiled),
drives the
validation scenario from a standing start with the reference driver for a few seconds so the
states are realistic, then times ``agent.act`` on the observations that follow. Every variant
sees the same observations, and calls are interleaved round-robin so load from other processes
hits them alike; each cell is the median over the rounds.

The floor is the learned network's arithmetic over K x T (the folded network the rollout runs,
and the paper's network as written: 3.73 GFLOP at h = 2) at the sgemm rate measured
in the same process (a 2048^3 float32 matmul), once per round: on a shared machine whose speed
drifts by up to 1.6x between minutes, each act is set against the rate of its own round.
Reported: median act ms, its sampling (noise, clamp, SMPPI's integration) and rollout (model and
cost) parts, the floor ms at the median rate, the median over rounds of act / floor (the oracle
has no floor: it is no network).

``--with-torch-threads`` adds, for each learned agent, a twin whose act keeps torch's threads
(``one_torch_thread=False``; the row's method ends in ``/torch-threads``) to show what
:func:`smppi_gym.parallel.one_torch_thread` buys, side by side in the same rounds.

``--tail N`` measures instead the tail a 10 Hz loop meets: each agent drives the validation
scenario in closed loop from a standing start for N consecutive acts (its own actions, not the
reference driver's), and the table gives p50, p95, p99 and max of those acts and the fraction
over 100 ms (the control period), with the load average before and after.

Usage::

    python benchmarks/bench_kart_mpc.py          # K in {1000, 10000}, both learned models
    python benchmarks/bench_kart_mpc.py --models oracle oracle-compiled --samples 2000 10000
    python benchmarks/bench_kart_mpc.py --threads 1 --rounds 5 --out runs/bench/kart_mpc.json
    python benchmarks/bench_kart_mpc.py --models paper --samples 10000 --with-torch-threads
    python benchmarks/bench_kart_mpc.py --models mu --samples 10000 --tail 300
    python benchmarks/bench_kart_mpc.py --models mu_low estimated --samples 10000
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

import smppi_gym  # noqa: F401  (registers the envs)
from smppi_gym.agents.factory import make_mpc_agent
from smppi_gym.agents.reference_driver import ReferenceDriver
from smppi_gym.envs.kart.scenario import make_scenario
from smppi_gym.models.learned_vehicle import LearnedVehicleModel
from smppi_gym.models.vehicle_training import load_default_vehicle_model, load_vehicle_variant
from smppi_gym.presets import load_agent_preset

KART_ID = "smppi_gym/KartTrack-v0"
HORIZON = 40


def sgemm_rate(size: int = 2048, repeats: int = 5) -> float:
    """FLOP/s of a float32 ``size^3`` matmul, median of ``repeats``."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    a @ b
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - start)
    return 2.0 * size**3 / statistics.median(times)


def network_flops(samples: int, weights: str | None) -> dict[str, float]:
    """FLOPs of the learned model over ``samples`` x T: as run (folded) and as written."""
    net, _ = load_default_vehicle_model() if weights is None else load_vehicle_variant(weights)
    folded = LearnedVehicleModel(net).layers
    per_step_folded = sum(2 * w.shape[0] * w.shape[1] for w, _ in folded)
    linears = [m for m in net.net if isinstance(m, torch.nn.Linear)]
    per_step_paper = sum(2 * m.in_features * m.out_features for m in linears)
    return {
        "folded": float(per_step_folded * samples * HORIZON),
        "paper": float(per_step_paper * samples * HORIZON),
    }


def observations(steps: int, warmup_steps: int, observation: str) -> list[tuple[np.ndarray, dict]]:
    """Observations (``paper``, ``paper_mu`` or ``full``) of the validation scenario after
    ``warmup_steps`` of the reference driver."""
    env = gym.make(KART_ID, scenario="validation", observation=observation)
    scenario = make_scenario("validation")
    driver = ReferenceDriver(scenario.course, scenario.friction, params=scenario.params)
    driver_env = gym.make(KART_ID, scenario="validation")
    obs, info = env.reset(seed=0)
    driver_obs, _ = driver_env.reset(seed=0)
    seen = []
    for t in range(warmup_steps + steps):
        action = driver.act(driver_obs)
        if t >= warmup_steps:
            seen.append((obs, info))
        obs, _, _, _, info = env.step(action)
        driver_obs, *_ = driver_env.step(action)
    env.close()
    driver_env.close()
    return seen


MODELS = ("default", "paper", "mu", "mu_low", "estimated", "oracle", "oracle-compiled")
"""The learned model's shipped weights (default h = 4, the paper-protocol h = 2, the
friction-aware h = 2 ``vehicle_mlp_mu`` and ``vehicle_mlp_mu_low``, told the friction ahead),
``estimated`` (the ``<method>_estimated`` preset: ``vehicle_mlp_mu_low`` on the paper
observation with the friction estimated online, the estimator's scoring inside the act), the
oracle twin, and the twin compiled (``model_options = {compile = true}``)."""


VARIANT = {"mu": "friction", "mu_low": "friction_low", "estimated": "friction_low"}
"""The shipped variant name of a ``--models`` name, where they differ."""


def observation_of(model: str) -> str:
    """The env observation an agent planning with ``model`` reads."""
    if model.startswith("oracle"):
        return "full"
    return "paper_mu" if model in ("mu", "mu_low") else "paper"


def build(method: str, samples: int, model: str) -> Any:
    preset = f"{method}_estimated" if model == "estimated" else method
    _, table = load_agent_preset(preset, KART_ID)
    env_kwargs: dict[str, Any] = {"scenario": "validation", "observation": observation_of(model)}
    if model.startswith("oracle"):
        table = dict(table, model="oracle", model_options={"compile": model == "oracle-compiled"})
    elif model not in ("default", "estimated"):
        table = dict(table, model_options={"weights": f"vehicle_mlp_{model}"})
    return make_mpc_agent(
        KART_ID,
        table,
        name=f"{method}/{model}/K={samples}",
        overrides={"num_samples": samples},
        env_kwargs=env_kwargs,
    )


class PartTimer:
    """Wall time per act spent in the controller's sampling (noise, clamp, SMPPI's integration)
    and in the rollout (model and cost over K x T); the rest of an act is the update."""

    def __init__(self, controller: Any) -> None:
        self.seconds = {"sample": 0.0, "rollout": 0.0}
        controller._sample = self._timed(controller._sample, "sample")
        controller._rollout = self._timed(controller._rollout, "rollout")
        integration = getattr(controller, "integration", None)
        if integration is not None:
            integration.samples = self._timed(integration.samples, "sample")

    def _timed(self, fn: Any, part: str) -> Any:
        def timed(*args: Any) -> Any:
            start = time.perf_counter()
            out = fn(*args)
            self.seconds[part] += time.perf_counter() - start
            return out

        return timed

    def take(self) -> dict[str, float]:
        taken, self.seconds = self.seconds, dict.fromkeys(self.seconds, 0.0)
        return taken


def time_acts(
    agents: dict[tuple[str, str, int], Any], obs: dict[str, list], rounds: int
) -> tuple[dict[tuple[str, str, int], dict[str, list[float]]], list[float]]:
    """Per agent, the wall time of each act and of its parts (s), over ``rounds`` interleaved
    rounds after one warm-up act each; and the sgemm rate (FLOP/s) of each round."""
    timers = {key: PartTimer(agent.controller) for key, agent in agents.items()}
    times: dict[tuple[str, str, int], dict[str, list[float]]] = {
        key: {"act": [], "sample": [], "rollout": []} for key in agents
    }
    for key, agent in agents.items():  # warm-up: first calls allocate the buffers and compile
        agent.reset(seed=0)
        agent.act(*obs[observation_of(key[1])][0])
        timers[key].take()
    keys = list(agents)
    rates = []
    for r in range(rounds):
        rates.append(sgemm_rate(repeats=1))
        time.sleep(0.05)  # the matmul's OpenMP threads spin on for a while; not into an act
        for key in keys[r % len(keys) :] + keys[: r % len(keys)]:
            o, info = obs[observation_of(key[1])][r + 1]
            start = time.perf_counter()
            agents[key].act(o, info)
            times[key]["act"].append(time.perf_counter() - start)
            for part, seconds in timers[key].take().items():
                times[key][part].append(seconds)
    return times, rates


PERIOD_S = 0.1
"""The control period of KartTrack-v0 (10 Hz): an act longer than this misses its deadline."""


def tail_acts(agent: Any, model: str, steps: int) -> list[float]:
    """The wall time (s) of each of ``steps`` consecutive acts of ``agent`` driving the
    validation scenario in closed loop from a standing start (after one warm-up act)."""
    env = gym.make(KART_ID, scenario="validation", observation=observation_of(model))
    obs, info = env.reset(seed=0)
    agent.reset(seed=0)
    agent.act(obs, info)  # warm-up: the first call allocates the buffers
    agent.reset(seed=0)
    seconds = []
    for _ in range(steps):
        start = time.perf_counter()
        action = agent.act(obs, info)
        seconds.append(time.perf_counter() - start)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            obs, info = env.reset(seed=0)
    env.close()
    return seconds


def tail_row(seconds: list[float]) -> dict[str, float]:
    """p50, p95, p99 and max (ms) of ``seconds`` and the fraction over :data:`PERIOD_S`."""
    ms = 1e3 * np.asarray(seconds)
    p50, p95, p99 = np.percentile(ms, [50, 95, 99])
    return {
        "acts": len(ms),
        "p50_ms": float(p50),
        "p95_ms": float(p95),
        "p99_ms": float(p99),
        "max_ms": float(ms.max()),
        "over_period": float(np.mean(ms > 1e3 * PERIOD_S)),
    }


def run_tail(agents: dict[tuple[str, str, int], Any], steps: int) -> list[dict[str, Any]]:
    """:func:`tail_row` of each agent's closed-loop acts, printed as a table."""
    rows = []
    print("| method | model | K | acts | p50 ms | p95 ms | p99 ms | max ms | over 100 ms |")
    print("|---|---|---|---|---|---|---|---|---|")
    for (method, model, k), agent in agents.items():
        row = {"method": method, "model": model, "num_samples": k}
        row.update(tail_row(tail_acts(agent, model, steps)))
        rows.append(row)
        print(
            f"| {method} | {model} | {k} | {row['acts']} | {row['p50_ms']:.1f} | "
            f"{row['p95_ms']:.1f} | {row['p99_ms']:.1f} | {row['max_ms']:.1f} | "
            f"{100 * row['over_period']:.1f} % |",
            flush=True,
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, nargs="+", default=[1000, 10000])
    parser.add_argument("--methods", nargs="+", default=["mppi", "smppi"])
    parser.add_argument("--models", nargs="+", choices=MODELS, default=["default", "paper"])
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("--with-torch-threads", action="store_true")
    parser.add_argument("--tail", type=int, metavar="N", help="N closed-loop acts per agent")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.tail is not None:
        agents = {
            (method, model, k): build(method, k, model)
            for method in args.methods
            for model in args.models
            for k in args.samples
        }
        load_before = os.getloadavg()
        rows = run_tail(agents, args.tail)
        meta = {
            "threads": args.threads,
            "machine": platform.node(),
            "load_before": load_before,
            "load_after": os.getloadavg(),
        }
        print(f"threads {args.threads}, load {meta['load_before']} -> {meta['load_after']}")
        if args.out is not None:
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
        return
    kinds = sorted({observation_of(m) for m in args.models})
    obs = {kind: observations(args.rounds + 2, 30, kind) for kind in kinds}
    agents = {
        (method, model, k): build(method, k, model)
        for method in args.methods
        for model in args.models
        for k in args.samples
    }
    if args.with_torch_threads:
        for (method, model, k), agent in list(agents.items()):
            if agent.one_torch_thread:
                twin = build(method, k, model)
                twin.one_torch_thread = False
                agents[(f"{method}/torch-threads", model, k)] = twin
    times, rates = time_acts(agents, obs, args.rounds)
    rate = statistics.median(rates)
    rows = []
    for (method, model, k), parts in times.items():
        row: dict[str, Any] = {"method": method, "model": model, "num_samples": k}
        row.update({f"{p}_ms": 1e3 * statistics.median(ts) for p, ts in parts.items()})
        if not model.startswith("oracle"):
            flops = network_flops(k, None if model == "default" else VARIANT.get(model, model))
            row["floor_ms"] = 1e3 * flops["folded"] / rate
            row["paper_net_floor_ms"] = 1e3 * flops["paper"] / rate
            for name, net in (("ratio", "folded"), ("ratio_paper_net", "paper")):
                per_round = [a * r / flops[net] for a, r in zip(parts["act"], rates, strict=True)]
                row[name] = statistics.median(per_round)
        rows.append(row)
    spread = f"{min(rates) / 1e9:.0f}-{max(rates) / 1e9:.0f}"
    print(
        f"threads {args.threads}, sgemm median {rate / 1e9:.0f} GFLOP/s (rounds: {spread}), "
        f"load {os.getloadavg()}"
    )
    print(
        "| method | model | K | act ms | sample / rollout ms | floor ms (folded / paper net) "
        "| ratio |"
    )
    print("|---|---|---|---|---|---|---|")
    for row in rows:
        floor = ratio = "-"
        if "floor_ms" in row:
            floor = f"{row['floor_ms']:.1f} / {row['paper_net_floor_ms']:.1f}"
            ratio = f"{row['ratio']:.2f} / {row['ratio_paper_net']:.2f}"
        print(
            f"| {row['method']} | {row['model']} | {row['num_samples']} | {row['act_ms']:.1f} | "
            f"{row['sample_ms']:.1f} / {row['rollout_ms']:.1f} | {floor} | {ratio} |"
        )
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        meta = {
            "threads": args.threads,
            "sgemm_gflops": rate / 1e9,
            "sgemm_gflops_per_round": [r / 1e9 for r in rates],
            "machine": platform.node(),
            "load": os.getloadavg(),
        }
        args.out.write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
