"""Closed-loop data aggregation for the learned vehicle model (system-identification DAgger,
Ross & Bagnell 2012).

The paper's manoeuvres rarely reach the grip limit, which is where the MPC drives. So: train on
the manoeuvre data, run the MPC (SMPPI and MPPI, the shipped presets, K reduced to save time)
on the *current* model round KartTrack at *training* frictions, add its transitions (the plant's,
not the model's), retrain from scratch on the union; repeat. The training frictions are drawn
per run: each corner's mu uniform in ``[mu_low, mu_high]``, the rest of the track uniform in
``[base_low, base_high]``, from a generator seeded by ``(seed, round)``. The validation profile
is never driven.

Stopping rule: after each round the model drives the *tuning* scenario (a friction profile that
is neither a training draw nor the validation one; by default the paper's appendix profile)
with SMPPI for one lap; the loop stops at the first round that laps it without a reset, or after
``rounds`` rounds. The round with the best tuning score (fewest resets, then most corners done,
then the shortest lap) is kept. The tuning runs are never trained on.

The model sees no friction: what it predicts at the limit is an average over the training
frictions, with its h-step history as the only hint of the road. A friction-blind MPC cannot
take a corner much slipperier than it believes (measured: the plant's own twin believing
mu = 0.8 leaves a mu = 0.45 corner), which is why the default corner range starts at 0.55.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from smppi_gym.agents.mpc import MPCAgent
from smppi_gym.control.config import MPPIConfig, SMPPIConfig, config_from_dict
from smppi_gym.control.controllers import MPPI, SMPPI
from smppi_gym.envs.kart.env import KartTrackEnv
from smppi_gym.envs.kart.scenario import scenario_from_env_kwargs
from smppi_gym.envs.kart.task import KartCost, KartCostWeights, KartHistoryTask
from smppi_gym.models.learned_vehicle import LearnedVehicleModel
from smppi_gym.models.vehicle_data import Segment, load_segments, save_segments
from smppi_gym.models.vehicle_mlp import TrainingConfig, VehicleMLP
from smppi_gym.models.vehicle_mlp_files import ModelMetadata, save_model
from smppi_gym.models.vehicle_training import data_hash, train_and_evaluate
from smppi_gym.presets import load_agent_preset
from smppi_gym.studies.vehicle_data import TRAINING_MU, drive

KART_ID = "smppi_gym/KartTrack-v0"
TUNING_FRICTION: dict[str, Any] = {"scenario": "appendix"}
"""The tuning scenario: the paper's appendix friction (corners 1.0 ... 0.75, 0.9 elsewhere),
held out from training and distinct from the validation profile."""


@dataclass(frozen=True)
class DaggerConfig:
    """Settings of :func:`run_dagger` (see the module docstring).

    Attributes:
        history: h of the model.
        rounds: at most this many aggregation rounds after round 0 (manoeuvre data only).
        runs_per_round: closed-loop runs per round; the agents alternate along ``agents`` and
            the direction alternates ccw / cw.
        agents: agent presets driving the runs.
        num_samples: K of the MPC in every run (the presets' K = 10000 costs 5x the time).
        steps: control steps per run (one lap; after a reset the run goes on from the start).
        mu_low, mu_high: range of each corner's friction in the training draws.
        base_low, base_high: range of the friction elsewhere.
        tuning: env kwargs of the tuning scenario.
        seed: seeds the friction draws, the MPC samples and the training.
        training: the network's training settings (its seed is replaced by ``seed``).
    """

    history: int = 2
    rounds: int = 4
    runs_per_round: int = 4
    agents: tuple[str, ...] = ("smppi", "mppi")
    num_samples: int = 2000
    steps: int = 1100
    mu_low: float = 0.55
    mu_high: float = 1.0
    base_low: float = 0.7
    base_high: float = 0.95
    tuning: dict[str, Any] = field(default_factory=lambda: dict(TUNING_FRICTION))
    seed: int = 0
    training: TrainingConfig = TrainingConfig()

    def __post_init__(self) -> None:
        for key in ("history", "runs_per_round", "num_samples", "steps"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{key} must be an integer >= 1, got {value!r}")
        if isinstance(self.rounds, bool) or not isinstance(self.rounds, int) or self.rounds < 0:
            raise ValueError(f"rounds must be an integer >= 0, got {self.rounds!r}")
        if not self.agents:
            raise ValueError("agents must name at least one agent preset")
        for lo, hi in (("mu_low", "mu_high"), ("base_low", "base_high")):
            a, b = getattr(self, lo), getattr(self, hi)
            if not 0.05 <= a <= b <= 2.0:
                raise ValueError(f"need 0.05 <= {lo} <= {hi} <= 2.0, got {lo}={a}, {hi}={b}")
        if self.tuning.get("scenario") == "validation":
            raise ValueError("tuning must not be the validation scenario (it stays held out)")


def learned_mpc_agent(
    net: VehicleMLP,
    preset: str,
    env_kwargs: dict[str, Any],
    *,
    num_samples: int | None = None,
) -> MPCAgent:
    """The agent preset's MPC (its KartTrack table) planning through ``net`` instead of the
    shipped weights, on the paper's cost over the course of ``env_kwargs``; ``num_samples``
    overrides its K. A friction-aware ``net`` plans from the ``paper_mu`` observation."""
    name, table = load_agent_preset(preset, KART_ID)
    if table.get("model", "learned") != "learned":
        raise ValueError(f"{name}: needs an MPC preset with model = 'learned'")
    values = dict(table.get("config", {}))
    if num_samples is not None:
        values["num_samples"] = num_samples
    scenario = scenario_from_env_kwargs(env_kwargs)
    weights = config_from_dict(KartCostWeights, table.get("cost", {}), source=f"{name}.cost")
    model = LearnedVehicleModel(net, dt=scenario.params.control_dt)
    cost = KartCost(scenario.course, weights)
    source = f"{name}.config"
    controller: MPPI | SMPPI
    if table["controller"] == "mppi":
        mppi_config = config_from_dict(MPPIConfig, values, source=source)
        controller = MPPI(model.step, cost, mppi_config, action_dim=2)
    elif table["controller"] == "smppi":
        smppi_config = config_from_dict(SMPPIConfig, values, source=source)
        controller = SMPPI(model.step, cost, smppi_config, action_dim=2)
    else:
        raise ValueError(f"{name}: controller must be 'mppi' or 'smppi'")
    task = KartHistoryTask(model.history, dt=scenario.params.control_dt, friction=net.friction)
    return MPCAgent(controller, task, name=name)


def closed_loop(
    net: VehicleMLP,
    preset: str,
    friction: dict[str, Any],
    *,
    steps: int,
    seed: int,
    num_samples: int | None = None,
    direction: str = "ccw",
) -> tuple[list[Segment], dict[str, Any]]:
    """One lap of ``preset`` on ``net`` under ``friction`` (env kwargs: scenario and mu's), the
    paper's off-track rule, from the ``paper`` observation (``paper_mu`` for a friction-aware
    ``net``); returns the plant's trajectory as segments (cut at each reset, marked
    ``train_all``) and the env's episode summary."""
    kwargs: dict[str, Any] = dict(friction, direction=direction)
    observation: Literal["paper", "paper_mu"] = "paper_mu" if net.friction else "paper"
    env = KartTrackEnv(**kwargs, n_laps=1, off_track="reset", observation=observation)
    agent = learned_mpc_agent(net, preset, kwargs, num_samples=num_samples)
    agent.reset(seed)
    meta = {
        "mu": json.dumps(friction),
        "manoeuvre": f"mpc_{preset}",
        "direction": direction,
        "seed": seed,
        "train_all": True,
    }
    segments = list(
        drive(env, lambda obs, info, _: agent.act(obs, info), steps, meta, seed, until_done=True)
    )
    return segments, env.episode_summary()


def training_friction(rng: np.random.Generator, config: DaggerConfig) -> dict[str, Any]:
    """A random per-corner friction profile (env kwargs) in the config's ranges."""
    corner = rng.uniform(config.mu_low, config.mu_high, size=6)
    base = rng.uniform(config.base_low, config.base_high)
    return {
        "scenario": "custom",
        "corner_mu": [round(float(m), 3) for m in corner],
        "base_mu": round(float(base), 3),
    }


def tuning_score(summary: dict[str, Any]) -> tuple[float, float, float]:
    """Lower is better: resets, minus the corners completed, the lap time (inf: none)."""
    done = sum(1 for v in summary["corner_times"].values() if v is not None)
    lap = summary["mean_lap_time"]
    return float(summary["resets"]), -float(done), float("inf") if lap is None else float(lap)


def describe(summary: dict[str, Any]) -> dict[str, Any]:
    """The parts of an episode summary a round log keeps."""
    return {
        "laps": summary["laps"],
        "resets": summary["resets"],
        "lap_time": summary["mean_lap_time"],
        "corner_times": summary["corner_times"],
        "off_track": [
            {k: e[k] for k in ("time", "corner") if k in e} for e in summary["off_track_events"]
        ],
    }


def _train(
    segments: Sequence[Segment], validation: Sequence[Segment], config: DaggerConfig
) -> tuple[VehicleMLP, dict[str, Any]]:
    training = TrainingConfig(**{**asdict(config.training), "seed": config.seed})
    return train_and_evaluate(segments, validation, config.history, training)


def _collect_round(
    net: VehicleMLP, config: DaggerConfig, round_index: int
) -> tuple[list[Segment], list[dict[str, Any]]]:
    """The round's closed-loop runs at training frictions: segments and one log row each."""
    rng = np.random.default_rng([config.seed, round_index])
    segments: list[Segment] = []
    rows = []
    for run in range(config.runs_per_round):
        friction = training_friction(rng, config)
        preset = config.agents[run % len(config.agents)]
        direction = ("ccw", "cw")[run % 2]
        run_seed = config.seed * 10_000 + round_index * 100 + run
        segs, summary = closed_loop(
            net,
            preset,
            friction,
            steps=config.steps,
            seed=run_seed,
            num_samples=config.num_samples,
            direction=direction,
        )
        segments += segs
        rows.append({"agent": preset, "direction": direction, **friction, **describe(summary)})
    return segments, rows


def run_dagger(
    train_path: str | Path,
    validation_path: str | Path,
    out_dir: str | Path,
    config: DaggerConfig = DaggerConfig(),
    *,
    log: Any = print,
) -> dict[str, Any]:
    """The ``dagger`` job: rounds of closed-loop aggregation (module docstring). Writes
    ``OUT/round_<i>/vehicle_mlp.{pt,json}``, ``OUT/aggregate.npz`` (the closed-loop training
    data), ``OUT/tuning_runs.npz`` (the held-out tuning trajectories), ``OUT/dagger.json`` (the
    log) and the chosen round's weights as ``OUT/vehicle_mlp.{pt,json}``; returns the log."""
    torch.set_num_threads(1)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    base, base_meta = load_segments(train_path)
    validation, _ = load_segments(validation_path)
    aggregate: list[Segment] = []
    tuning_runs: list[Segment] = []
    rounds: list[dict[str, Any]] = []
    best: tuple[tuple[float, float, float], int] | None = None
    start = time.perf_counter()
    for r in range(config.rounds + 1):
        net, report = _train(base + aggregate, validation, config)
        report["data_hash"] = data_hash(base + aggregate)
        _save(net, report, out / f"round_{r}" / "vehicle_mlp", base_meta, config, r)
        segs, summary = closed_loop(
            net,
            config.agents[0],
            config.tuning,
            steps=config.steps,
            seed=config.seed * 10_000 + 99,
            num_samples=config.num_samples,
        )
        for seg in segs:
            seg.meta["round"] = r
        tuning_runs += segs
        row: dict[str, Any] = {
            "round": r,
            "aggregate_steps": sum(len(s.actions) for s in aggregate),
            "tuning": describe(summary),
            "report": {k: report[k] for k in ("one_step", "rollout", "train_windows")},
        }
        score = tuning_score(summary)
        if best is None or score < best[0]:
            best = (score, r)
        log(f"round {r}: tuning {row['tuning']} ({time.perf_counter() - start:.0f} s)")
        if (summary["resets"] == 0 and summary["laps"] >= 1) or r == config.rounds:
            rounds.append(row)
            break
        new, runs = _collect_round(net, config, r)
        aggregate += new
        rounds.append({**row, "runs": runs})
        save_segments(out / "aggregate.npz", aggregate, kind="dagger", config=_json(config))
        log(f"round {r}: runs {[(x['agent'], x['resets'], x['laps']) for x in runs]}")
    assert best is not None
    chosen = best[1]
    for suffix in (".pt", ".json"):
        data = (out / f"round_{chosen}" / f"vehicle_mlp{suffix}").read_bytes()
        (out / f"vehicle_mlp{suffix}").write_bytes(data)
    save_segments(out / "tuning_runs.npz", tuning_runs, kind="tuning", config=_json(config))
    result = {
        "config": _json(config),
        "chosen_round": chosen,
        "rounds": rounds,
        "seconds": time.perf_counter() - start,
    }
    (out / "dagger.json").write_text(json.dumps(result, indent=2))
    return result


def _json(config: DaggerConfig) -> dict[str, Any]:
    return json.loads(json.dumps(asdict(config)))


def _save(
    net: VehicleMLP,
    report: dict[str, Any],
    path: Path,
    base_meta: dict[str, Any],
    config: DaggerConfig,
    round_index: int,
) -> None:
    meta = ModelMetadata(
        history=config.history,
        state_dim=net.state_dim,
        action_dim=net.action_dim,
        dt=0.1,
        plant_hash=str(base_meta.get("plant_hash", "")),
        data_hash=str(report["data_hash"]),
        errors={k: report[k] for k in ("one_step", "rollout", "constant_velocity")},
        training={
            **asdict(config.training),
            "seed": config.seed,
            "epochs_run": report["epochs_run"],
            "seconds": report["train_seconds"],
            "dagger": {**_json(config), "round": round_index},
        },
    )
    save_model(net, path, meta)


def _error_rows(
    nets: dict[str, VehicleMLP],
    tests: list[Segment],
    validation: list[Segment],
    runs: list[Segment],
    min_grip: float,
    low_mu: float,
) -> list[tuple[str, str, dict[str, Any]]]:
    """The rows of :func:`model_error_report`: for each state set, one row per model."""
    from smppi_gym.models.vehicle_training import trajectory_errors

    low = [s for s in tests if not isinstance(s.meta["mu"], str) and s.meta["mu"] < low_mu]
    near = f"grip >= {min_grip}"
    sets: list[tuple[str, list[Segment], float | None]] = [
        ("test split", tests, None),
        ("validation (smooth)", validation, None),
        ("MPC runs, all", runs, None),
        (f"test split, {near}", tests, min_grip),
        (f"MPC runs, {near}", runs, min_grip),
    ]
    if low:
        sets += [
            (f"test split, mu < {low_mu:g}", low, None),
            (f"test split, mu < {low_mu:g}, {near}", low, min_grip),
        ]
    rows = []
    for label, segs, grip in sets:
        for name, net in nets.items():
            try:
                rows.append((name, label, trajectory_errors(net, segs, min_grip=grip)))
            except ValueError:
                if grip is None:
                    raise
                # No window of the set reaches the grip threshold: the row is left out.
    return rows


HELD_OUT_MPC_FRICTION: dict[str, Any] = {"scenario": "uniform", "mu": 0.75}
"""Where the report's "MPC near the limit" trajectories are driven: uniform mu = 0.75, used
neither for training (the closed-loop runs draw per-corner profiles) nor for the stopping rule
(the appendix profile) nor for the final report (the validation profile)."""


def model_error_report(
    variants: dict[str, str | Path],
    data_dir: str | Path,
    out_dir: str | Path,
    *,
    agents: Sequence[str] = ("smppi", "mppi"),
    friction: dict[str, Any] | None = None,
    steps: int = 1100,
    num_samples: int = 2000,
    seed: int = 0,
    min_grip: float = 0.8,
    low_mu: float = min(TRAINING_MU),
) -> str:
    """The "model error along MPC trajectories" table: every variant (name -> weights file) on
    (i) the test split, (ii) smooth validation driving and (iii) the plant's trajectories of
    ``agents`` planning through *each* variant for one lap under ``friction`` (default
    :data:`HELD_OUT_MPC_FRICTION`), pooled: all states, and those at ``min_grip`` grip usage
    or above. Near the limit of the test split too: its windows from ``min_grip`` grip usage
    and, where the data holds frictions below ``low_mu`` (default: below the paper set's
    0.4, as ``collect-data --mu ... 0.3 0.35`` adds), those segments alone, all and near the
    limit (a near-limit row is left out where no window reaches ``min_grip``). Friction-aware
    variants read the recorded road friction (and plan from the ``paper_mu`` observation in the
    MPC runs).
    Writes ``OUT/mpc_runs.npz``, ``OUT/model_errors.{md,json}``; returns the table."""
    from smppi_gym.models.vehicle_mlp_files import load_model
    from smppi_gym.models.vehicle_training import held_out_segments, trajectory_error_table

    torch.set_num_threads(1)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    nets = {name: load_model(path)[0] for name, path in variants.items()}
    train, _ = load_segments(Path(data_dir) / "vehicle_train.npz")
    validation, _ = load_segments(Path(data_dir) / "vehicle_validation.npz")
    runs: list[Segment] = []
    closed: dict[str, Any] = {}
    for name, net in nets.items():
        for preset in agents:
            segs, summary = closed_loop(
                net,
                preset,
                friction or HELD_OUT_MPC_FRICTION,
                steps=steps,
                seed=seed,
                num_samples=num_samples,
            )
            for seg in segs:
                seg.meta["model"] = name
            runs += segs
            closed[f"{name}/{preset}"] = describe(summary)
    save_segments(out / "mpc_runs.npz", runs, kind="mpc_runs", closed_loop=closed)
    rows = _error_rows(nets, held_out_segments(train), validation, runs, min_grip, low_mu)
    table = trajectory_error_table(rows)
    (out / "model_errors.md").write_text(table + "\n")
    payload = {"closed_loop": closed, "rows": [list(r) for r in rows]}
    (out / "model_errors.json").write_text(json.dumps(payload, indent=2))
    return table
