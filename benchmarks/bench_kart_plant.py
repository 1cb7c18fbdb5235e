"""Speed of the kart plant: numba single car and batch, plain-Python reference, torch twin.

Usage::

    python benchmarks/bench_kart_plant.py [--repeats 5] [--threads 1] [--compile]

Prints single-car control steps per second (numba, including the Python call overhead of one
``step`` call per step, and the reference), car-steps per second of ``step_batch`` at N = 64,
and the time of one set of torch-twin rollouts (K cars, T = 40 steps, float32, CPU) for
K in {1000, 10000}. Every figure is the median over ``--repeats`` runs, as wall time and as
process CPU time (the fairer figure on a shared box). Targets: >= 3000 env
steps/s in one process, >= 50 000 car-steps/s at N = 64.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch

from smppi_gym.envs.kart import vehicle as V
from smppi_gym.envs.kart.vehicle_torch import VehicleTwin

HORIZON = 40


def median_seconds(run: Callable[[], object], repeats: int) -> tuple[float, float]:
    """Median ``(wall, process CPU)`` time (s) of ``run()`` over ``repeats`` calls, after a warm-up.

    The CPU time is the fairer figure on a shared box, where other processes stretch the wall time.
    """
    run()
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        run()
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    return statistics.median(wall), statistics.median(cpu)


def driving_inputs(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(n, 10)`` states at 5-15 m/s, ``(n, 2)`` weaving actions, ``(n,)`` mu in 0.45-1.0."""
    states = np.array([V.make_state(v_x=v) for v in rng.uniform(5.0, 15.0, n)])
    actions = np.stack([rng.uniform(-4.0, 4.0, n), rng.uniform(5.0, 15.0, n)], axis=1)
    return states, actions, rng.uniform(0.45, 1.0, n)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--compile", action="store_true", help="also time the compiled twin")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    params = V.VehicleParams()
    packed = params.pack()
    states, actions, mus = driving_inputs(64, rng)

    n_single = 5000

    def single() -> None:
        state = states[0]
        for i in range(n_single):
            state = V.step(state, actions[i % 64], mus[0], packed)

    n_ref = 100

    def reference() -> None:
        state = states[0]
        for i in range(n_ref):
            state, _ = V.reference_step(state, actions[i % 64], mus[0], params)

    n_batch = 500

    def batch() -> None:
        s = states
        for _ in range(n_batch):
            s = V.step_batch(s, actions, mus, packed)

    for label, run, count, unit in (
        ("single car, numba:    ", single, n_single, "steps/s"),
        ("single car, reference:", reference, n_ref, "steps/s"),
        ("N = 64, step_batch:   ", batch, 64 * n_batch, "car-steps/s"),
    ):
        wall, cpu = median_seconds(run, args.repeats)
        print(f"{label} {count / wall:9.0f} {unit} (per CPU second: {count / cpu:9.0f})")

    for name, compile_twin in [("eager", False), ("compiled", True)][: 1 + args.compile]:
        twin = VehicleTwin(params, dtype=torch.float32, compile=compile_twin)
        for k in (1000, 10000):
            first, (wall, cpu) = time_twin(twin, k, args.repeats, rng)
            print(
                f"torch twin {name:8s} K = {k:5d}, T = {HORIZON}: {1e3 * wall:7.1f} ms per rollout "
                f"set (CPU {1e3 * cpu:7.1f} ms; float32, {args.threads} thread(s); first call "
                f"{first:.1f} s)"
            )


def time_twin(
    twin: VehicleTwin, k: int, repeats: int, rng: np.random.Generator
) -> tuple[float, tuple[float, float]]:
    """``(first call s, (median wall s, median CPU s))`` of K rollouts over ``HORIZON`` steps."""
    states, actions, mus = (
        torch.tensor(a, dtype=twin.dtype, device=twin.device) for a in driving_inputs(k, rng)
    )
    start = time.perf_counter()
    twin.step(states, actions, mus)  # compiles, if the twin is compiled
    first = time.perf_counter() - start

    def rollouts() -> None:
        x = states
        for _ in range(HORIZON):
            x = twin.step(x, actions, mus)

    return first, median_seconds(rollouts, repeats)


if __name__ == "__main__":
    main()
