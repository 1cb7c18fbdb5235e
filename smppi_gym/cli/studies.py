"""``smppi-gym pendulum-study`` and ``kart-study``: the paper's two studies."""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path
from typing import Any

from smppi_gym.cli.arguments import (
    BACKEND_HELP,
    add_trusted_flag,
    failed_status,
    nonneg_float,
    nonneg_int,
    positive_int,
    shipped,
)

KART_TUNING_RULES = ("lap-time", "smooth")
"""``kart-study --tuning-rule`` (the keys of ``studies.kart.TUNING_RULES``; named here so the
parser is built without importing the study)."""
QUICK_METHODS = ("mppi", "mppi_action_cost", "mppi_sgf_noise", "mppi_sgf_control", "smppi")


def _pendulum_study(args: argparse.Namespace) -> int:
    from smppi_gym.presets import load_env_preset
    from smppi_gym.runner.backends import Execution
    from smppi_gym.runner.provenance import load_tuned, tuning_label
    from smppi_gym.studies import pendulum as study
    from smppi_gym.studies import pendulum_failures, pendulum_tuning

    preset = load_env_preset(args.env_preset)
    if args.tuning_seeds:
        preset = dataclasses.replace(preset, tuning_seeds=tuple(args.tuning_seeds))
    out = Path(args.out)
    tuned = args.tuned
    overrides = load_tuned(args.tuned, "pendulum-study") if args.tuned else {}
    if args.quick:
        methods = list(args.methods or QUICK_METHODS)
        seeds, steps, models = [0], args.steps or 500, ["online_mlp"]
    else:
        methods = list(args.methods or study.DEFAULT_METHODS)
        seeds = args.seeds or list(preset.seeds)
        steps, models = args.steps, args.models
    execution = Execution(
        workers=args.workers,
        backend=args.backend,
        address=args.address,
        progress=not args.no_progress,
        trusted=args.trusted,
    )
    start = time.perf_counter()
    if args.replot:
        study.write_outputs(study.load_study(out), out)
        print((out / "table.md").read_text())
        return 0
    if args.tune:
        # --quick is for smoke runs: any number of tuning seeds.
        min_seeds = 1 if args.quick else pendulum_tuning.MIN_TUNING_SEEDS
        overrides = pendulum_tuning.tune(
            preset, methods, out, execution, steps, min_seeds=min_seeds
        )
        tuned = str(out / "tuning.json")
        print((out / "tuning.json").read_text())
    study.run_study(
        preset,
        out,
        methods=methods,
        models=models,
        seeds=seeds,
        steps=steps,
        execution=execution,
        overrides=overrides,
        tuning=tuning_label(tuned),
    )
    print((out / "table.md").read_text())
    if args.failures:
        pendulum_failures.analyse(out, execution)
        print((out / "failures.md").read_text())
    print(
        f"wrote {out}/episodes.csv, table.md, costs.npz and figures in "
        f"{time.perf_counter() - start:.0f} s"
    )
    return 0


def _kart_study(args: argparse.Namespace) -> int:
    from smppi_gym.runner.provenance import load_tuned
    from smppi_gym.studies import kart as study
    from smppi_gym.studies.kart_estimation import estimation_methods

    if args.estimation and args.tune:
        raise ValueError("--estimation runs the study's rows at the presets' settings; no --tune")
    if args.tuning_rule is not None and not args.tune:
        raise ValueError(f"--tuning-rule {args.tuning_rule} needs --tune (it picks the grid point)")
    rule = args.tuning_rule or "lap-time"
    size = study.QUICK if args.quick else study.StudySize()
    if args.laps is not None:
        size = dataclasses.replace(size, laps=args.laps)
    if args.steps is not None:
        size = dataclasses.replace(size, steps=args.steps)
    if args.track_margin:
        size = dataclasses.replace(size, track_margin=args.track_margin)
    if args.weights:
        size = dataclasses.replace(size, weights=args.weights)
    if args.compile_oracle:
        size = dataclasses.replace(size, compile_oracle=True)
    seeds = args.seeds or ([0] if args.quick else None)
    out = Path(args.out)
    start = time.perf_counter()
    models = args.models or (["learned"] if args.tune else list(study.MODELS))
    common = {
        "scenario": args.scenario,
        "models": models,
        "size": size,
        "workers": args.workers,
        "backend": args.backend,
        "progress": not args.no_progress,
        "trusted": args.trusted,
    }
    if args.tune:
        methods = [m for m in (args.methods or study.MPC_METHODS) if study.is_mpc(m)]
        tuned = study.tune(out, methods=methods, seeds=args.tuning_seeds, rule=rule, **common)
        print(json.dumps(tuned["chosen"], indent=2))
        print(
            f"wrote {out / args.scenario}/tuning.csv and {study.tuning_file(rule)} in "
            f"{time.perf_counter() - start:.0f} s"
        )
        return 0
    methods = list(args.methods or study.METHODS)
    if args.estimation:
        if args.methods or args.weights or args.models or args.tuned:
            raise ValueError(
                "--estimation runs the unknown-friction study's own rows (each preset names its "
                "model); leave out --methods, --weights, --models and --tuned"
            )
        methods = list(estimation_methods(args.scenario))
        common["models"] = ["learned"]
    overrides = load_tuned(args.tuned, "kart-study") if args.tuned else None
    result = study.run_study(
        out,
        methods=methods,
        seeds=seeds,
        overrides=overrides,
        tuned=args.tuned,
        gif=not args.no_gif,
        **common,
    )
    print(result.table)
    print(
        f"wrote {out / args.scenario}/episodes.csv, table.md and {len(result.figures)} figures "
        f"in {time.perf_counter() - start:.0f} s"
    )
    return failed_status(result.failures)


def add_pendulum_study(sub: Any) -> None:
    p = sub.add_parser(
        "pendulum-study",
        help="the paper's pendulum study (section IV): methods x initial velocities, online model",
        description="Run every method on every initial velocity with an online-learned model.",
    )
    p.add_argument(
        "--env-preset",
        default="pendulum_swingup",
        help=f"env preset name or .toml path ({shipped('envs')})",
    )
    p.add_argument(
        "--methods",
        nargs="+",
        help="agent preset names or .toml paths (default: the paper's five methods, "
        "smppi_no_omega, smppi_offset, smppi_last_action and smppi_explore; with --quick the "
        f"paper's five; {shipped('agents')})",
    )
    p.add_argument(
        "--models",
        nargs="+",
        default=["online_mlp"],
        choices=["online_mlp", "analytic"],
        help="what the MPC plans through: the MLP learned online (the paper's) or the "
        "pendulum's own equations",
    )
    p.add_argument("--seeds", nargs="+", type=nonneg_int, help="override the preset's seeds")
    p.add_argument("--steps", type=positive_int, help="override the preset's steps per episode")
    p.add_argument(
        "--workers", type=positive_int, default=2, help="worker processes (one torch thread each)"
    )
    p.add_argument("--backend", default="local", choices=["local", "ray"], help=BACKEND_HELP)
    p.add_argument("--address", help="an existing Ray cluster (with --backend ray)")
    p.add_argument("--no-progress", action="store_true", help="no line per finished episode")
    p.add_argument("--out", default="runs/pendulum_study", help="output folder")
    p.add_argument(
        "--quick",
        action="store_true",
        help="5 methods, 1 seed, 500 steps (with --tune: any number of tuning seeds)",
    )
    p.add_argument(
        "--tune",
        action="store_true",
        help="first run the tuning protocol (v2, studies/pendulum_tuning.py) on the tuning "
        "seeds, then the study with each method's chosen setting",
    )
    p.add_argument(
        "--failures",
        action="store_true",
        help="then classify every failing run and replay it (analytic model; exploratory data)",
    )
    p.add_argument(
        "--tuning-seeds", nargs="+", type=nonneg_int, help="override the preset's tuning seeds"
    )
    p.add_argument("--tuned", help="tuning.json whose chosen settings override the presets")
    p.add_argument(
        "--replot", action="store_true", help="redraw table.md and figures from a finished --out"
    )
    add_trusted_flag(p)
    p.set_defaults(func=_pendulum_study)


def add_kart_study(sub: Any) -> None:
    k = sub.add_parser(
        "kart-study",
        help="the paper's kart study (section V): every method, SAC and the driver, 5 laps",
        description=(
            "Every smoothing method (learned model and oracle), SAC and the reference driver on "
            "the validation (or appendix) friction, 5 laps, the off-track rule, seeds 0-2; "
            "episodes are kept in OUT/<scenario>/episodes/ and skipped on a rerun. --tune runs "
            "the fair tuning grid on envs/kart_tuning.toml; --tuned applies its tuning.json. "
            "See docs/kart_study.md."
        ),
    )
    k.add_argument(
        "--scenario",
        default="validation",
        choices=["validation", "appendix", "rain", "low"],
        help="the friction scenario: the paper's validation or appendix friction, or (beyond the "
        "paper) rain (validation, then x 0.75 from lap 3) or low (every corner and the base 0.5)",
    )
    k.add_argument(
        "--methods",
        nargs="+",
        help=f"agent presets or .toml paths (default: the six MPC methods, sac and "
        f"reference_driver; {shipped('agents')})",
    )
    k.add_argument(
        "--models",
        nargs="+",
        choices=["learned", "oracle"],
        help="planning models (default: both; with --tune: learned)",
    )
    k.add_argument(
        "--seeds", nargs="+", type=nonneg_int, help="override the preset's seeds (0 1 2)"
    )
    k.add_argument("--laps", type=positive_int, help="laps per episode (default 5)")
    k.add_argument(
        "--steps", type=positive_int, help="override the steps per episode (default 6000)"
    )
    k.add_argument(
        "--workers", type=positive_int, default=2, help="parallel workers (one torch thread)"
    )
    k.add_argument("--backend", default="local", choices=["local", "ray"], help=BACKEND_HELP)
    k.add_argument(
        "--track-margin",
        type=nonneg_float,
        default=0.0,
        help="beyond the paper: every MPC row's cost counts a state this many m inside the "
        "edge as off the track (default 0, the paper's cost)",
    )
    k.add_argument(
        "--weights",
        default=None,
        help="the learned rows plan with this shipped vehicle model, e.g. vehicle_mlp_mu (the "
        "friction-aware one, beyond the paper); default: the default model",
    )
    k.add_argument(
        "--compile-oracle",
        action="store_true",
        help="the oracle rows torch.compile the plant's twin (2.5-3x faster per act)",
    )
    k.add_argument("--out", default="runs/kart_study", help="output folder")
    k.add_argument(
        "--quick",
        action="store_true",
        help="smoke run: 1 seed, 150 steps (15 s: too short for a lap), K = 64, T = 10",
    )
    k.add_argument(
        "--estimation",
        action="store_true",
        help="the unknown-friction study's rows (validation, rain or low): SMPPI and MPPI with "
        "the friction estimated, told the truth and assuming 0.8 (on validation also the other "
        "four methods estimated), sac_heldout and the reference driver; learned model only",
    )
    k.add_argument("--tune", action="store_true", help="run the tuning grid instead")
    k.add_argument("--tuning-seeds", nargs="+", type=nonneg_int, help="override the tuning seeds")
    k.add_argument(
        "--tuning-rule",
        choices=KART_TUNING_RULES,
        help="with --tune, how it picks each method's point: lap-time (the default, the declared "
        "protocol, "
        "tuning.json) or smooth (lap times within 2%% of the best tie, the smoothest wins; "
        "tuning_smooth.json); a rerun over a finished grid only rescores it",
    )
    k.add_argument("--tuned", help="tuning.json whose chosen settings override the presets")
    k.add_argument("--no-gif", action="store_true", help="skip the MPPI/SMPPI GIF")
    k.add_argument("--no-progress", action="store_true", help="no progress output")
    add_trusted_flag(k)
    k.set_defaults(func=_kart_study)
