"""The kart's learned vehicle model: ``smppi-gym collect-data``, ``train-model``, ``dagger`` and
``model-errors``."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from smppi_gym.cli.arguments import nonneg_int, positive_float, positive_int, shipped


def _collect_data(args: argparse.Namespace) -> int:
    from smppi_gym.envs.kart.vehicle import VehicleParams
    from smppi_gym.models.vehicle_data import save_segments
    from smppi_gym.studies import vehicle_data as data

    start = time.perf_counter()
    mu_values = args.mu or list(data.TRAINING_MU)
    manoeuvres = data.MANOEUVRES + ((data.LIMIT_MANOEUVRE,) if args.limit else ())
    train = data.collect(
        mu_values=mu_values,
        manoeuvres=manoeuvres,
        duration=args.duration,
        seed=args.seed,
        progress=not args.no_progress,
        highspeed=args.highspeed,
    )
    validation = data.collect_validation(duration=args.duration, seed=args.seed)
    out = Path(args.out)
    common = {
        "plant_hash": VehicleParams().plant_hash(),
        "seed": args.seed,
        "duration_s": args.duration,
        "highspeed": args.highspeed,
        "limit": args.limit,
    }
    train_path = save_segments(out / "vehicle_train.npz", train, kind="train", **common)
    val_path = save_segments(
        out / "vehicle_validation.npz", validation, kind="validation", **common
    )
    steps = sum(len(s.actions) for s in train)
    print(
        f"wrote {train_path} ({len(train)} segments, {steps} steps = {steps / 600:.0f} min at "
        f"10 Hz, mu {mu_values}) and {val_path} ({len(validation)} segments) in "
        f"{time.perf_counter() - start:.0f} s"
    )
    return 0


def _train_model(args: argparse.Namespace) -> int:
    import torch

    from smppi_gym.models.vehicle_mlp import TrainingConfig
    from smppi_gym.models.vehicle_training import DEFAULT_WEIGHTS, FRICTION_WEIGHTS, run_training

    torch.set_num_threads(args.threads)
    data = Path(args.data)
    start = time.perf_counter()
    report = run_training(
        data / "vehicle_train.npz",
        data / "vehicle_validation.npz",
        args.out,
        histories=args.history,
        config=TrainingConfig(epochs=args.epochs, seed=args.seed),
        ship_to=(FRICTION_WEIGHTS if args.friction else DEFAULT_WEIGHTS) if args.ship else None,
        friction=args.friction,
    )
    print(report)
    print(
        f"wrote {args.out}/report.md, report.json, predictions.png and the weights "
        f"in {time.perf_counter() - start:.0f} s"
    )
    return 0


def _dagger(args: argparse.Namespace) -> int:
    import torch

    from smppi_gym.models.vehicle_mlp import TrainingConfig
    from smppi_gym.models.vehicle_mlp_files import load_model, save_model
    from smppi_gym.models.vehicle_training import DEFAULT_WEIGHTS
    from smppi_gym.studies.vehicle_dagger import DaggerConfig, run_dagger

    torch.set_num_threads(args.threads)
    config = DaggerConfig(
        history=args.history,
        rounds=args.rounds,
        runs_per_round=args.runs_per_round,
        agents=tuple(args.agents),
        num_samples=args.num_samples,
        steps=args.steps,
        mu_low=args.mu_range[0],
        mu_high=args.mu_range[1],
        base_low=args.base_range[0],
        base_high=args.base_range[1],
        tuning=json.loads(args.tuning),
        seed=args.seed,
        training=TrainingConfig(epochs=args.epochs),
    )
    data, out = Path(args.data), Path(args.out)
    result = run_dagger(data / "vehicle_train.npz", data / "vehicle_validation.npz", out, config)
    if args.ship:
        net, meta = load_model(out / "vehicle_mlp")
        save_model(net, DEFAULT_WEIGHTS, meta)
    print(
        f"chose round {result['chosen_round']} of {len(result['rounds'])}; wrote "
        f"{out}/dagger.json, vehicle_mlp.pt/.json, aggregate.npz, tuning_runs.npz in "
        f"{result['seconds']:.0f} s"
    )
    return 0


def _model_errors(args: argparse.Namespace) -> int:
    from smppi_gym.studies.vehicle_dagger import model_error_report

    variants = {}
    for item in args.model:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise ValueError(f"--model takes NAME=PATH, got {item!r}")
        variants[name] = path
    table = model_error_report(
        variants,
        args.data,
        args.out,
        agents=args.agents,
        steps=args.steps,
        num_samples=args.num_samples,
        seed=args.seed,
        min_grip=args.min_grip,
    )
    print(table)
    print(f"wrote {args.out}/model_errors.md, model_errors.json and mpc_runs.npz")
    return 0


def add_collect_data(sub: Any) -> None:
    d = sub.add_parser(
        "collect-data",
        help="drive the kart plant through the paper's manoeuvres (training and validation data)",
        description=(
            "Zig-zag and high-speed driving in both directions and sliding on the flat area, 2 "
            "minutes each per friction level, plus the validation-friction runs; seeded."
        ),
    )
    d.add_argument("--out", default="data", help="folder for vehicle_train.npz, *_validation.npz")
    d.add_argument(
        "--mu", nargs="+", type=positive_float, help="friction levels (default 0.4 ... 1.0)"
    )
    d.add_argument("--duration", type=positive_float, default=120.0, help="seconds per manoeuvre")
    d.add_argument("--seed", type=nonneg_int, default=0, help="seed of the manoeuvres")
    d.add_argument(
        "--highspeed",
        choices=["aware", "blind"],
        default="aware",
        help="high-speed runs with the friction-aware driver (default) or the blind one",
    )
    d.add_argument(
        "--limit",
        action="store_true",
        help="add circles held at 0.6-1.1 of the grip limit at 9-16 m/s (not in the paper)",
    )
    d.add_argument("--no-progress", action="store_true", help="no progress bar")
    d.set_defaults(func=_collect_data)


def add_train_model(sub: Any) -> None:
    m = sub.add_parser(
        "train-model",
        help="train the learned vehicle model (sweep over h) and print the error tables",
        description="Train the paper's history MLP on collected data, one model per h.",
    )
    m.add_argument("--data", default="data", help="folder written by collect-data")
    m.add_argument("--out", default="runs/vehicle_model", help="output folder")
    m.add_argument(
        "--history", nargs="+", type=positive_int, default=[1, 2, 4, 8], help="values of h"
    )
    m.add_argument(
        "--friction",
        action="store_true",
        help="beyond the paper: the net also reads the road friction (h chosen on the test "
        "split; --ship writes vehicle_mlp_mu)",
    )
    _add_model_training_flags(m, "also overwrite the weights shipped in the package")
    m.set_defaults(func=_train_model)


def _add_model_training_flags(parser: Any, ship_help: str) -> None:
    """The flags ``train-model`` and ``dagger`` share: epochs, seed, threads, ship."""
    parser.add_argument(
        "--epochs", type=positive_int, default=200, help="upper bound (early stopping)"
    )
    parser.add_argument("--seed", type=nonneg_int, default=0, help="seed of the training")
    parser.add_argument("--threads", type=positive_int, default=1, help="torch threads")
    parser.add_argument("--ship", action="store_true", help=ship_help)


def add_dagger(sub: Any) -> None:
    g = sub.add_parser(
        "dagger",
        help="closed-loop data aggregation for the vehicle model (MPC runs at training frictions)",
        description=(
            "Train on collect-data's manoeuvres, then in rounds: run the MPC on the current model "
            "round the kart track at random per-corner training frictions, add the plant's "
            "transitions, retrain; stop when SMPPI laps the tuning scenario without a reset. "
            "The validation friction is never driven. Seeded."
        ),
    )
    g.add_argument("--data", default="data", help="folder written by collect-data")
    g.add_argument("--out", default="runs/dagger", help="output folder")
    g.add_argument("--history", type=positive_int, default=2, help="h of the model")
    g.add_argument(
        "--rounds", type=nonneg_int, default=4, help="aggregation rounds at most (0: train only)"
    )
    g.add_argument(
        "--runs-per-round", type=positive_int, default=4, help="closed-loop runs per round"
    )
    g.add_argument(
        "--agents",
        nargs="+",
        default=["smppi", "mppi"],
        help=f"MPC agent presets ({shipped('agents')})",
    )
    g.add_argument(
        "--num-samples", type=positive_int, default=2000, help="K of the MPC in the runs"
    )
    g.add_argument("--steps", type=positive_int, default=1100, help="control steps per run")
    g.add_argument(
        "--mu-range", nargs=2, type=float, default=[0.55, 1.0], help="per-corner friction range"
    )
    g.add_argument(
        "--base-range", nargs=2, type=float, default=[0.7, 0.95], help="friction range elsewhere"
    )
    g.add_argument(
        "--tuning",
        default='{"scenario": "appendix"}',
        help="env kwargs (JSON) of the tuning scenario of the stopping rule",
    )
    _add_model_training_flags(g, "also overwrite the default weights in the package")
    g.set_defaults(func=_dagger)


def add_model_errors(sub: Any) -> None:
    e = sub.add_parser(
        "model-errors",
        help="one- and 10-step errors of vehicle models, along MPC trajectories too",
        description=(
            "Errors of each model on the test split, smooth validation driving and the plant's "
            "trajectories of the MPC planning through each model at uniform mu = 0.75."
        ),
    )
    e.add_argument("--model", nargs="+", required=True, help="NAME=PATH of each weights file")
    e.add_argument("--data", default="data", help="folder written by collect-data")
    e.add_argument("--out", default="runs/model_errors", help="output folder")
    e.add_argument(
        "--agents",
        nargs="+",
        default=["smppi", "mppi"],
        help=f"MPC agent presets ({shipped('agents')})",
    )
    e.add_argument(
        "--num-samples", type=positive_int, default=2000, help="K of the MPC in the runs"
    )
    e.add_argument("--steps", type=positive_int, default=1100, help="control steps per run")
    e.add_argument("--seed", type=nonneg_int, default=0, help="seed of the MPC's sampler")
    e.add_argument(
        "--min-grip", type=float, default=0.8, help="near-limit rows: |v_x r| / (mu g) at least"
    )
    e.set_defaults(func=_model_errors)
