"""Time SMPPI's integration of sampled derivatives into actions, (K, T, m) float32 on CPU.

- ``cumsum``: the plain running sum ``start + cumsum(V) dt`` (what the unbounded reading does).
- ``cumsum+clamp``: main before the wind-up fix: the running sum clamped afterwards, and the
  noise ``V - U``.
- ``scan``: the per-step clipped scan ``a_t = clip(a_{t-1} + v_t dt)`` alone.
- ``cumulative``: the bounded cumulative reading as SMPPI runs it: the scan and the realised
  noise ``(a_t - a_{t-1}) / dt - U``.
- ``offset``: the bounded offset reading, ``clip(A + V dt)`` and its realised noise.

Each cell is the median of ``torch.utils.benchmark`` medians over the rounds.

Usage::

    python benchmarks/bench_smppi_integration.py            # K = 10000, T = 40, m = 2
    python benchmarks/bench_smppi_integration.py --samples 1000 --horizon 15 --dims 1
"""

from __future__ import annotations

import argparse
import statistics
from collections.abc import Callable

import torch
import torch.utils.benchmark as benchmark

from smppi_gym.control.bounds import Box, Cumulative, Offset

DT = 0.1


def _cases(k: int, t: int, m: int) -> dict[str, Callable[[], object]]:
    gen = torch.Generator().manual_seed(0)
    derivs = torch.randn(k, t, m, generator=gen) * 20
    plan_u, plan_a = torch.randn(t, m, generator=gen), torch.rand(t, m, generator=gen)
    start = torch.full((m,), 0.3)
    # Per-dimension bounds (as on the kart), so the clamps run per dimension.
    box = Box(-torch.arange(1.0, m + 1), torch.arange(1.0, m + 1))
    cumulative = Cumulative(DT, box, (k, t, m), derivs)
    offset = Offset(DT, box, (k, t, m), derivs)
    eps = torch.empty_like(derivs)

    def cumsum() -> object:
        return torch.cumsum(derivs, dim=-2).mul_(DT).add_(start)

    def cumsum_clamp() -> object:
        torch.sub(derivs, plan_u, out=eps)
        return box.clamp_(torch.cumsum(derivs, dim=-2).mul_(DT).add_(start))

    def scan() -> object:
        out = cumulative._actions_tmk
        rates = derivs.permute(1, 2, 0)
        return cumulative._scan(rates, start[:, None], out, lambda a: box.clamp_(a, dim=0))

    return {
        "cumsum": cumsum,
        "cumsum+clamp": cumsum_clamp,
        "scan": scan,
        "cumulative": lambda: cumulative.samples(derivs, plan_u, plan_a, start),
        "offset": lambda: offset.samples(derivs, plan_u, plan_a, start),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=10000)
    parser.add_argument("--horizon", type=int, default=40)
    parser.add_argument("--dims", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    cases = _cases(args.samples, args.horizon, args.dims)
    times: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(args.rounds):
        for name, fn in cases.items():
            timer = benchmark.Timer("fn()", globals={"fn": fn})
            times[name].append(timer.blocked_autorange(min_run_time=0.5).median)
    shape = (args.samples, args.horizon, args.dims)
    print(f"(K, T, m) = {shape}, float32, {torch.get_num_threads()} threads")
    for name, values in times.items():
        print(f"{name:14s} {statistics.median(values) * 1e6:8.0f} us")


if __name__ == "__main__":
    main()
