"""Time one ``command()`` of smppi_gym's MPPI and SMPPI against pytorch_mppi (``pytorch-mppi``).

Both libraries plan on the same batched pendulum dynamics and running cost
(:class:`smppi_gym.envs.pendulum_task.PendulumTask`), in one process, float32, CPU, with the
same K, T, lambda, Sigma and bounds. Our control-cost weight is tied to lambda
(``control_cost_weight=None``), which is pytorch_mppi's ``lambda * u' Sigma^-1 eps`` term; for
SMPPI both use the offset integration ``a = A + v dt`` and the same weight on squared action
differences. Calls are interleaved round-robin (the order rotates every round) so that load from
other processes hits every variant alike; each cell is the median over the rounds.

Variants:

- ``ours``: the default, eager rollout.
- ``ours+c``: ``compile_rollout=True`` (the whole horizon loop through ``torch.compile``), when the
  installed smppi_gym has that keyword.
- ``theirs``: pytorch_mppi eager.
- ``theirs+c``: pytorch_mppi after its own ``compile()`` (``torch.compile`` of its dynamics and
  running-cost callables, still called once per horizon step).

Every call, ours and theirs, runs under ``torch.inference_mode()`` (ours does so by itself).

Usage::

    python benchmarks/bench_mppi.py            # full run
    python benchmarks/bench_mppi.py --quick    # a short run
    python benchmarks/bench_mppi.py --out runs/bench/bench_mppi.json
"""

from __future__ import annotations

import argparse
import importlib.metadata
import inspect
import json
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from smppi_gym.control.config import MPPIConfig, SMPPIConfig
from smppi_gym.control.controllers import MPPI, SMPPI
from smppi_gym.envs.pendulum_task import PendulumTask

LAMBDA = 1.0  # temperature
SIGMA = 1.0  # MPPI action-noise variance (N m)^2
U_MAX = 2.0  # |torque| bound, N m
DT = 0.05  # SMPPI plan step, s
D_MAX = 40.0  # SMPPI |torque rate| bound, N m / s (2 N m per step)
D_SIGMA = 100.0  # SMPPI derivative-noise variance, (N m / s)^2
OMEGA = 1.0  # SMPPI weight on squared action differences
STATE = (3.14159, 0.0)  # hanging down

Command = Callable[[torch.Tensor], Any]


def _has_compile_option() -> bool:
    return "compile_rollout" in inspect.signature(MPPI.__init__).parameters


def _ours(kind: str, k: int, t: int, task: PendulumTask, compile_rollout: bool) -> Command:
    extra = {"compile_rollout": True} if compile_rollout else {}
    ctrl: MPPI | SMPPI
    if kind == "MPPI":
        cfg = MPPIConfig(
            num_samples=k,
            horizon=t,
            temperature=LAMBDA,
            noise_sigma=SIGMA,
            action_low=-U_MAX,
            action_high=U_MAX,
        )
        ctrl = MPPI(task.dynamics, task.running_cost, cfg, **extra)  # type: ignore[arg-type]
    else:
        scfg = SMPPIConfig(
            num_samples=k,
            horizon=t,
            temperature=LAMBDA,
            noise_sigma=D_SIGMA,
            derivative_low=-D_MAX,
            derivative_high=D_MAX,
            action_low=-U_MAX,
            action_high=U_MAX,
            dt=DT,
            omega=OMEGA,
            integration="offset",
        )
        ctrl = SMPPI(task.dynamics, task.running_cost, scfg, **extra)  # type: ignore[arg-type]
    return ctrl.command


def _theirs(kind: str, k: int, t: int, task: PendulumTask, compiled: bool) -> Command:
    import pytorch_mppi

    def running_cost(states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return task.running_cost(states, actions, 0)

    common: dict[str, Any] = {
        "num_samples": k,
        "horizon": t,
        "lambda_": LAMBDA,
        "device": "cpu",
    }
    ctrl: Any
    if kind == "MPPI":
        ctrl = pytorch_mppi.MPPI(
            task.dynamics,
            running_cost,
            2,
            torch.tensor([[SIGMA]]),
            u_min=torch.tensor([-U_MAX]),
            u_max=torch.tensor([U_MAX]),
            **common,
        )
    else:
        ctrl = pytorch_mppi.SMPPI(
            task.dynamics,
            running_cost,
            2,
            torch.tensor([[D_SIGMA]]),
            u_min=torch.tensor([-D_MAX]),
            u_max=torch.tensor([D_MAX]),
            action_min=torch.tensor([-U_MAX]),
            action_max=torch.tensor([U_MAX]),
            delta_t=DT,
            w_action_seq_cost=OMEGA,
            **common,
        )
    if compiled:
        ctrl.compile()

    def command(state: torch.Tensor) -> Any:
        with torch.inference_mode():
            return ctrl.command(state)

    return command


def _time_once(fn: Command, state: torch.Tensor) -> float:
    start = time.perf_counter()
    fn(state)
    return (time.perf_counter() - start) * 1e3


def bench_case(
    kind: str, k: int, t: int, reps: int, warmup: int, variants: list[str]
) -> dict[str, Any]:
    """Median ms per command of each variant, calls interleaved round-robin."""
    torch._dynamo.reset()  # every case compiles afresh: first-call times are per case
    task = PendulumTask()
    state = torch.tensor(STATE, dtype=torch.float32)
    makers: dict[str, Callable[[], Command]] = {
        "ours": lambda: _ours(kind, k, t, task, False),
        "ours+c": lambda: _ours(kind, k, t, task, True),
        "theirs": lambda: _theirs(kind, k, t, task, False),
        "theirs+c": lambda: _theirs(kind, k, t, task, True),
    }
    fns: dict[str, Command] = {}
    first_ms: dict[str, float] = {}
    for name in variants:
        fns[name] = makers[name]()
        first_ms[name] = _time_once(fns[name], state)  # includes any compilation
    for _ in range(warmup):
        for name in variants:
            fns[name](state)
    times: dict[str, list[float]] = {name: [] for name in variants}
    for r in range(reps):
        shift = r % len(variants)
        for name in variants[shift:] + variants[:shift]:
            times[name].append(_time_once(fns[name], state))
    return {
        "controller": kind,
        "K": k,
        "T": t,
        "reps": reps,
        "median_ms": {n: statistics.median(v) for n, v in times.items()},
        "first_call_ms": first_ms,
        # Median over rounds of the per-round ratio: robust to load that spans a whole round.
        "paired_ratio_theirs_over_ours": {
            f"{a}/{b}": statistics.median(x / y for x, y in zip(times[a], times[b], strict=True))
            for a, b in _ratio_pairs(variants)
        },
    }


def _ratio_pairs(variants: list[str]) -> list[tuple[str, str]]:
    pairs = [("theirs", "ours"), ("theirs+c", "ours")]
    if "ours+c" in variants:
        pairs += [("theirs", "ours+c"), ("theirs+c", "ours+c")]
    return [(a, b) for a, b in pairs if a in variants and b in variants]


def markdown(results: list[dict[str, Any]], variants: list[str]) -> str:
    pairs = _ratio_pairs(variants)
    head = ["ctrl", "K", "T", *[f"{v} ms" for v in variants], *[f"{a}/{b}" for a, b in pairs]]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for res in results:
        med = res["median_ms"]
        cells = [res["controller"], str(res["K"]), str(res["T"])]
        cells += [f"{med[v]:.2f}" for v in variants]
        cells += [f"{med[a] / med[b]:.2f}" for a, b in pairs]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="few rounds (a smoke run)")
    parser.add_argument("--reps", type=int, default=None, help="timed rounds per case")
    parser.add_argument("--warmup", type=int, default=None, help="untimed rounds per case")
    parser.add_argument("--threads", type=int, default=1, help="torch.set_num_threads")
    parser.add_argument("--samples", type=int, nargs="+", default=[1000, 10000], help="K values")
    parser.add_argument("--horizons", type=int, nargs="+", default=[20, 40], help="T values")
    parser.add_argument(
        "--controllers", nargs="+", default=["MPPI", "SMPPI"], choices=["MPPI", "SMPPI"]
    )
    parser.add_argument("--no-compile", action="store_true", help="skip the compiled variants")
    parser.add_argument("--out", type=Path, default=None, help="write the results as JSON")
    args = parser.parse_args(argv)

    reps = args.reps if args.reps is not None else (10 if args.quick else 100)
    warmup = args.warmup if args.warmup is not None else (2 if args.quick else 10)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    variants = ["ours", "theirs"]
    if not args.no_compile:
        variants = ["ours", "ours+c", "theirs", "theirs+c"]
        if not _has_compile_option():
            variants.remove("ours+c")

    results = []
    for kind in args.controllers:
        for k in args.samples:
            for t in args.horizons:
                res = bench_case(kind, k, t, reps, warmup, variants)
                results.append(res)
                first = ", ".join(f"{n} {ms / 1e3:.1f}s" for n, ms in res["first_call_ms"].items())
                print(f"# {kind} K={k} T={t}: first call (incl. compile) {first}", flush=True)

    meta = {
        "torch": torch.__version__,
        "pytorch_mppi": importlib.metadata.version("pytorch-mppi"),
        "python": platform.python_version(),
        "machine": platform.machine(),
        "threads": args.threads,
        "dtype": "float32",
        "device": "cpu",
        "reps": reps,
        "warmup": warmup,
        "settings": {
            "lambda": LAMBDA,
            "sigma": SIGMA,
            "u_max": U_MAX,
            "smppi_dt": DT,
            "smppi_d_max": D_MAX,
            "smppi_d_sigma": D_SIGMA,
            "smppi_omega": OMEGA,
        },
    }
    print()
    print(
        f"median ms per command(); torch {meta['torch']}, {args.threads} thread(s), {reps} rounds."
    )
    print()
    print(markdown(results, variants))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"meta": meta, "results": results}, indent=2) + "\n")


if __name__ == "__main__":
    main()
