"""Throughput of the comparison runner (``smppi_gym.compare``) and its overhead per step.

Runs the same episodes (pendulum swing-up; MPPI with K = 1000, T = 15 on the online-learned
model by default, ``--model analytic`` for the analytic twin; and the shipped SAC policy) with
1 worker (in-process) and with 2 worker processes (spawned, one torch thread each; the time
includes starting them), each into a fresh folder so nothing is resumed. Reports episodes per
minute per setting and the speed-up, and, per agent, the runner's overhead per step (episode
wall time minus the time inside ``agent.act``, divided by the steps: env step, recording, plan
copies) beside the agent's own act time.

The machine's load average is printed too: on a small shared box the 2-worker speed-up is
bounded by the cores other jobs leave free.

Usage::

    python benchmarks/bench_compare.py                 # 8 episodes x 200 steps per setting
    python benchmarks/bench_compare.py --quick         # 4 episodes x 60 steps
    python benchmarks/bench_compare.py --backend ray   # also time the Ray backend (2 workers)
    python benchmarks/bench_compare.py --out runs/bench/bench_compare.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path
from typing import Any

from smppi_gym.compare import run_comparison

MPPI_TOML = """[default]
controller = "mppi"
label = "MPPI ({model}, K=1000, T=15)"
model = "{model}"
[default.config]
num_samples = 1000
horizon = 15
temperature = 10.0
noise_sigma = 1.0
action_low = -2.0
action_high = 2.0
control_cost_weight = 0.1
zero_mean_fraction = 0.01
"""


def env_toml(steps: int, seeds: int) -> str:
    return (
        'env_id = "smppi_gym/PendulumSwingUp-v0"\n'
        f"steps = {steps}\nseeds = {list(range(seeds))}\n"
        "reset_options = [{ theta_dot = -2.0 }, { theta_dot = 2.0 }]\n"
    )


def time_setting(
    env: str, agents: list[str], root: Path, workers: int, backend: str
) -> dict[str, Any]:
    out = root / f"{backend}_w{workers}"
    start = time.perf_counter()
    res = run_comparison(
        env, agents, out, workers=workers, backend=backend, progress=False, figures=False
    )
    wall = time.perf_counter() - start
    if res.failures:
        raise RuntimeError(f"failures: {res.failures}")
    per_agent = {}
    for name, entry in res.summary["per_agent"].items():
        per_agent[name] = {
            "act_ms_mean": entry["act_ms_mean"]["mean"],
            "overhead_ms_per_step": entry["overhead_ms_per_step"]["mean"],
            "episode_wall_s": entry["wall_s"]["mean"],
        }
    return {
        "backend": backend,
        "workers": workers,
        "episodes": res.ran,
        "wall_s": wall,
        "episodes_per_minute": 60.0 * res.ran / wall,
        "per_agent": per_agent,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="4 episodes x 60 steps per setting")
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--seeds", type=int, default=2, help="seeds (x 2 reset options x agents)")
    parser.add_argument("--backend", choices=["local", "ray"], default="local")
    parser.add_argument(
        "--model", choices=["online_mlp", "analytic"], default="online_mlp", help="MPPI's model"
    )
    parser.add_argument("--out", help="write the results as JSON here")
    args = parser.parse_args()
    steps, seeds = (60, 1) if args.quick else (args.steps, args.seeds)
    results: dict[str, Any] = {
        "platform": platform.platform(),
        "cpus": os.cpu_count(),
        "load_average_before": os.getloadavg(),
        "steps": steps,
        "settings": [],
    }
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        (root / "env.toml").write_text(env_toml(steps, seeds))
        (root / "mppi_k1000.toml").write_text(MPPI_TOML.format(model=args.model))
        agents = [str(root / "mppi_k1000.toml"), "sac"]
        env = str(root / "env.toml")
        settings = [("local", 1), ("local", 2)]
        if args.backend == "ray":
            settings.append(("ray", 2))
        for backend, workers in settings:
            r = time_setting(env, agents, root, workers, backend)
            results["settings"].append(r)
            print(
                f"{backend:5s} workers={workers}: {r['episodes']} episodes in {r['wall_s']:.1f} s "
                f"= {r['episodes_per_minute']:.1f} episodes/min"
            )
            for name, a in r["per_agent"].items():
                print(
                    f"    {name:12s} act {a['act_ms_mean']:7.3f} ms/step, runner overhead "
                    f"{a['overhead_ms_per_step']:6.3f} ms/step"
                )
    base = results["settings"][0]["episodes_per_minute"]
    for r in results["settings"][1:]:
        r["speed_up"] = r["episodes_per_minute"] / base
        print(f"speed-up {r['backend']} x{r['workers']} over 1 worker: {r['speed_up']:.2f}")
    results["load_average_after"] = os.getloadavg()
    print(
        f"load average before/after: {results['load_average_before']} / "
        f"{results['load_average_after']}"
    )
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(results, indent=2, default=float) + "\n")


if __name__ == "__main__":
    main()
