"""Learned vehicle-model rollouts against their compute floor.

The floor is the same matrix multiplications alone (``addmm`` chain on preallocated inputs); the
rollout adds the history shift, the pose integration and the normalisation (folded into the
weights). Reports the median of several repeats; the machine is shared, so read the ratio.

    python benchmarks/bench_vehicle_model.py [--history 4] [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from smppi_gym.models.vehicle_mlp import LearnedVehicleModel, VehicleMLP


def median_seconds(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--history", type=int, default=4)
    parser.add_argument("--horizon", type=int, default=40)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = LearnedVehicleModel(VehicleMLP(args.history))
    print(f"h={args.history}, T={args.horizon}, float32, CPU, {args.threads} thread(s)")
    print("| K | rollout ms | matmul floor ms | ratio |")
    print("|---|---|---|---|")

    @torch.inference_mode()
    def rollout(states: torch.Tensor, actions: torch.Tensor) -> None:
        x = states
        for t in range(args.horizon):
            x = model.step(x, actions[t])

    @torch.inference_mode()
    def floor(features: torch.Tensor) -> None:
        for _ in range(args.horizon):
            z = features
            for weight, bias in model.layers:
                z = torch.addmm(bias, z, weight)

    for k in (1000, 10000):
        states = torch.randn(k, model.state_size)
        actions = torch.randn(args.horizon, k, 2)
        features = torch.randn(k, model.net.input_size)
        r = median_seconds(lambda s=states, a=actions: rollout(s, a), args.repeats)
        f = median_seconds(lambda x=features: floor(x), args.repeats)
        print(f"| {k} | {r * 1e3:.1f} | {f * 1e3:.1f} | {r / f:.2f} |")


if __name__ == "__main__":
    main()
