"""The ``smppi-gym`` command line."""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import sys
import time
import warnings
from collections.abc import Sequence
from contextlib import nullcontext
from pathlib import Path
from typing import Any, NoReturn

TRAIN_RL_ENV_PRESET = "pendulum_swingup"
RESUMABLE = ("compare", "pendulum-study", "kart-study")
"""Subcommands that keep each finished episode on disk, so a rerun resumes."""
DISTINCT = ("seeds", "tuning_seeds", "history")
"""List options whose values must be distinct (a repeated seed would run one episode twice)."""
FILE_OUT = ("train-rl",)
"""Subcommands whose ``--out`` is a file (the others' is a folder)."""


class _Parser(argparse.ArgumentParser):
    """Bad arguments: one line naming the flag and what it accepts, exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


def _number(text: str, kind: type, low: float, strict: bool) -> Any:
    """``text`` as ``kind`` (int or float), finite, >= ``low`` (> with ``strict``)."""
    import math

    wanted = f"{'an integer' if kind is int else 'a number'} {'>' if strict else '>='} {low:g}"
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be {wanted}, got {text!r}") from None
    if not math.isfinite(value) or value < low or (strict and value == low):
        raise argparse.ArgumentTypeError(f"must be {wanted}, got {text!r}")
    return value


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    return int(_number(text, int, 1, False))


def nonneg_int(text: str) -> int:
    """argparse type: an integer >= 0 (seeds)."""
    return int(_number(text, int, 0, False))


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    return float(_number(text, float, 0, True))


def nonneg_float(text: str) -> float:
    """argparse type: a finite number >= 0."""
    return float(_number(text, float, 0, False))


def _check_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """What argparse's types cannot see: repeated values of :data:`DISTINCT`, and an ``--out``
    that cannot be created or written (under a file, read-only); exits 2 naming the flag."""
    from smppi_gym.runner.outputs import check_output_path

    for dest in DISTINCT:
        values = getattr(args, dest, None) or []
        repeated = sorted({v for v in values if values.count(v) > 1})
        if repeated:
            flag = "--" + dest.replace("_", "-")
            parser.error(f"argument {flag}: each value at most once, got {repeated[0]} twice")
    if getattr(args, "out", None) is not None:
        try:
            check_output_path(args.out, is_file=args.command in FILE_OUT)
        except ValueError as err:
            parser.error(f"argument {err}")


KART_TUNING_RULES = ("lap-time", "smooth")
"""``kart-study --tuning-rule`` (the keys of ``studies.kart.TUNING_RULES``; named here so the
parser is built without importing the study)."""
QUICK_METHODS = ("mppi", "mppi_action_cost", "mppi_sgf_noise", "mppi_sgf_control", "smppi")
BACKEND_HELP = "where episodes run: local worker processes, or ray (Ray tasks)"


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """``--help`` gives each option's default, except where there is none (``None``, a flag's
    ``False``) or the help text names it already."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if action.default is None or action.default is False or "default" in text:
            return text
        return super()._get_help_string(action)


@functools.cache
def shipped(kind: str) -> str:
    """The shipped presets of ``kind`` (``"envs"``, ``"agents"``) for help texts, read from the
    preset folders when the parser is built."""
    from smppi_gym.presets import preset_names

    return "shipped: " + ", ".join(preset_names(kind))


def _pendulum_study(args: argparse.Namespace) -> int:
    from smppi_gym.presets import load_env_preset
    from smppi_gym.runner.backends import Execution
    from smppi_gym.studies import pendulum as study
    from smppi_gym.studies import pendulum_failures, pendulum_tuning
    from smppi_gym.studies.provenance import tuning_label

    preset = load_env_preset(args.env_preset)
    if args.tuning_seeds:
        preset = dataclasses.replace(preset, tuning_seeds=tuple(args.tuning_seeds))
    out = Path(args.out)
    overrides: dict[str, dict[str, float]] = {}
    tuned = args.tuned
    if args.tuned:
        overrides = {
            m: c["overrides"] for m, c in json.loads(Path(args.tuned).read_text())["chosen"].items()
        }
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
    from smppi_gym.studies import kart as study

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
    overrides = study.load_tuned(Path(args.tuned)) if args.tuned else None
    result = study.run_study(
        out,
        methods=args.methods or study.METHODS,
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
    for failure in result.failures:
        print(f"FAILED episode {failure['episode_id']}: {failure['error']}", file=sys.stderr)
    return 1 if result.failures else 0


def _train_rl(args: argparse.Namespace) -> int:
    import torch

    from smppi_gym.rl import train_from_preset

    torch.set_num_threads(args.threads)
    from smppi_gym.presets import load_env_preset

    env_id = args.env or load_env_preset(TRAIN_RL_ENV_PRESET).env_id
    result = train_from_preset(
        env_id,
        args.preset or args.algo,
        timesteps=args.timesteps,
        seed=args.seed,
        out=args.out,
        progress=not args.no_progress,
    )
    meta = result.metadata
    print(
        f"wrote {result.policy_path} ({result.policy_path.stat().st_size / 1024:.0f} KiB) and "
        f"{result.policy_path.with_suffix('.json')}: {meta['algo']} {meta['timesteps']} steps in "
        f"{meta['train_wall_time_s']:.0f} s, evaluation return {meta['eval']['mean_reward']:.1f} "
        f"± {meta['eval']['std_reward']:.1f} over {len(meta['eval']['returns'])} episodes"
    )
    return 0


def _compare(args: argparse.Namespace) -> int:
    from smppi_gym import compare

    start = time.perf_counter()
    with warnings.catch_warnings():  # printed below as WARNING lines instead
        warnings.simplefilter("ignore", compare.NonFiniteCommandsWarning)
        result = compare.run_comparison(
            args.env_preset,
            args.agents,
            args.out,
            workers=args.workers,
            backend=args.backend,
            address=args.address,
            steps=args.steps,
            seeds=args.seeds,
            figures=not args.no_figures,
            trusted=args.trusted,
        )
    print(result.table)
    wrote = [*result.outputs, "summary.json", "table.md"]
    print(
        f"wrote {', '.join(f'{args.out}/{n}' for n in wrote)} in "
        f"{time.perf_counter() - start:.0f} s ({result.ran} episodes run, {result.skipped} "
        f"already on disk, {len(result.failures)} failed)"
        + (f"; removed the earlier run's {', '.join(result.removed)}" if result.removed else "")
    )
    for line in result.warnings:
        print(f"WARNING: {line}", file=sys.stderr)
    for failure in result.failures:
        print(f"FAILED episode {failure['episode_id']}: {failure['error']}", file=sys.stderr)
    return 1 if result.failures else 0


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


def _add_trusted_flag(parser: Any) -> None:
    """``--trusted``, for the commands that build agents from presets."""
    parser.add_argument(
        "--trusted",
        action="store_true",
        help="allow agents that run code from their files: kind = 'python' presets and full "
        "stable-baselines3 model zips (see docs/security.md); only for files you trust",
    )


def _add_pendulum_study(sub: Any) -> None:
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
    _add_trusted_flag(p)
    p.set_defaults(func=_pendulum_study)


def _add_kart_study(sub: Any) -> None:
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
    _add_trusted_flag(k)
    k.set_defaults(func=_kart_study)


def _add_train_rl(sub: Any) -> None:
    t = sub.add_parser(
        "train-rl",
        help="train a stable-baselines3 agent (SAC, TD3, PPO) from an agent preset",
        description="Train an SB3 agent; saves the policy (no optimizer state) and JSON metadata.",
    )
    t.add_argument(
        "--env", help=f"env id (default: the env of the env preset {TRAIN_RL_ENV_PRESET!r})"
    )
    t.add_argument("--algo", default="sac", choices=["sac", "td3", "ppo"], help="SB3 algorithm")
    t.add_argument(
        "--preset",
        help=f"agent preset name or .toml path (default: the algo's; {shipped('agents')})",
    )
    t.add_argument(
        "--timesteps", type=positive_int, help="override the preset's training timesteps"
    )
    t.add_argument("--seed", type=nonneg_int, default=0, help="seed of the training run")
    t.add_argument("--out", help="policy file (.pt); metadata goes beside it as .json")
    t.add_argument("--threads", type=positive_int, default=1, help="torch threads")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.set_defaults(func=_train_rl)


def _add_compare(sub: Any) -> None:
    c = sub.add_parser(
        "compare",
        help="every agent on the same seeded episodes of an env preset: table, CSV, figures",
        description=(
            "Compare agents on the same seeded episodes. With no arguments: the short pendulum "
            "comparison (MPPI, SMPPI, SAC; 3 initial velocities, 1 seed, 1000 steps). Finished "
            "episodes are kept in OUT/episodes/ and skipped when the command is rerun."
        ),
    )
    c.add_argument(
        "--env-preset",
        default="pendulum_compare",
        help=f"env preset or .toml path ({shipped('envs')})",
    )
    c.add_argument(
        "--agents",
        nargs="+",
        help=f"agent presets or paths (default: the env suite's agents; {shipped('agents')})",
    )
    c.add_argument("--out", default="runs/compare", help="output folder")
    c.add_argument(
        "--workers", type=positive_int, default=2, help="parallel workers (one torch thread)"
    )
    c.add_argument("--backend", default="local", choices=["local", "ray"], help=BACKEND_HELP)
    c.add_argument("--address", help="Ray cluster address (default: start a local instance)")
    c.add_argument("--steps", type=positive_int, help="override the preset's steps per episode")
    c.add_argument("--seeds", nargs="+", type=nonneg_int, help="override the preset's seeds")
    c.add_argument("--no-figures", action="store_true", help="skip the figures")
    _add_trusted_flag(c)
    c.set_defaults(func=_compare)


def _add_collect_data(sub: Any) -> None:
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


def _add_train_model(sub: Any) -> None:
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


def _add_dagger(sub: Any) -> None:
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
    g.add_argument("--rounds", type=positive_int, default=4, help="aggregation rounds at most")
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


def _add_model_errors(sub: Any) -> None:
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


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="smppi-gym",
        description="MPPI, smoothing baselines and SMPPI on gymnasium envs.",
        formatter_class=HelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True)
    _add_pendulum_study(sub)
    _add_kart_study(sub)
    _add_train_rl(sub)
    _add_compare(sub)
    _add_collect_data(sub)
    _add_train_model(sub)
    _add_dagger(sub)
    _add_model_errors(sub)
    for command in sub.choices.values():  # add_parser does not pass the formatter on
        command.formatter_class = HelpFormatter
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Exit status: 0 done; 1 episodes (or a training run) failed, the outputs describe what
    finished; 2 bad input, nothing ran (a bad argument or preset, ``--out`` in use by another
    run or holding another run's episodes); 130 interrupted."""
    from smppi_gym.runner.outputs import EpisodesFailed, locked

    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        _check_args(parser, args)
    except SystemExit as stop:  # a bad argument (2, one line) or --help (0)
        return stop.code if isinstance(stop.code, int) else 2
    out = getattr(args, "out", None)
    try:
        with locked(out) if out is not None else nullcontext():  # one run per --out
            return int(args.func(args))
    except (ValueError, TypeError) as err:  # bad input: the message names the file and the key
        print(f"smppi-gym: error: {err}", file=sys.stderr)
        return 2
    except EpisodesFailed as err:
        print(f"smppi-gym: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        # Runner episodes are on disk as each finishes (one file each): a rerun resumes.
        kept = f"; finished episodes are kept in {args.out}" if args.command in RESUMABLE else ""
        print(f"smppi-gym: interrupted{kept}", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
