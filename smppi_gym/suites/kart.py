"""The KartTrack suite: MPC through the learned or the oracle model on the paper's cost, the
reference-driver agent kind, the lap and corner scores, their table columns and the trajectory
and corner figures. Everything is built from the env kwargs' :class:`KartScenario`
(:func:`~smppi_gym.envs.kart.scenario.scenario_from_env_kwargs`), never from a probe env."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from smppi_gym.suites.base import AgentRequest, MPCParts, MPCRequest, Suite, register_suite
from smppi_gym.suites.kart_figures import CORNERS, figures

KART_ID = "smppi_gym/KartTrack-v0"


@dataclass(frozen=True)
class KartModelOptions:
    """The ``model_options`` table of a kart MPC preset.

    Attributes:
        weights: learned model only: the weights to plan with, a path to ``<stem>.pt`` (its
            ``<stem>.json`` beside it) or the stem of a model shipped in
            ``smppi_gym/models/weights/``; ``None``: the shipped default. A friction-aware model
            (its JSON's ``friction_input``, e.g. the shipped ``vehicle_mlp_mu``) plans from the
            ``paper_mu`` observation (``env_kwargs = {observation = "paper_mu"}``).
        compile: oracle only: ``torch.compile`` the twin's substep (minutes to compile on a
            small CPU, then faster acts; see ``benchmarks/bench_kart_mpc.py``).
    """

    weights: str | None = None
    compile: bool = False


MODEL_OBSERVATION = {"learned": "paper", "oracle": "full"}
"""The KartTrack observation each kart model plans from (a friction-aware learned model:
``"paper_mu"``)."""


def _check_interface(
    model_kind: str, kwargs: dict[str, Any], name: str, want: str | None = None
) -> None:
    """The env must give the model's observation (``want``, default
    :data:`MODEL_OBSERVATION`'s) and physical actions."""
    if model_kind not in MODEL_OBSERVATION:
        raise ValueError(
            f"{name}: on {KART_ID} model must be one of {list(MODEL_OBSERVATION)}, "
            f"got {model_kind!r}"
        )
    want = want or MODEL_OBSERVATION[model_kind]
    observation = kwargs.get("observation", "paper")
    if observation != want:
        hint = (
            f' (add env_kwargs = {{observation = "{want}"}} to the preset\'s kart table)'
            if want != "paper"
            else ""
        )
        raise ValueError(
            f"{name}: model {model_kind!r} plans from the {want!r} observation, but the env "
            f"kwargs ask for observation={observation!r}{hint}"
        )
    if kwargs.get("normalize_actions", False):
        raise ValueError(
            f"{name}: MPC on {KART_ID} needs physical actions (normalize_actions=False)"
        )


def _check_config(kind: str, values: dict[str, Any], params: Any, name: str) -> None:
    """Action bounds inside the env's box (``VehicleParams.action_low/high``); SMPPI's dt equal
    to the control step."""
    low = np.broadcast_to(np.asarray(values.get("action_low", -np.inf), np.float64), (2,))
    high = np.broadcast_to(np.asarray(values.get("action_high", np.inf), np.float64), (2,))
    env_low, env_high = np.asarray(params.action_low), np.asarray(params.action_high)
    if np.any(low < env_low - 1e-9) or np.any(high > env_high + 1e-9):
        raise ValueError(
            f"{name}: action bounds {low.tolist()}..{high.tolist()} must lie inside the env's "
            f"action box {env_low.tolist()}..{env_high.tolist()} (VehicleParams.action_low/high)"
        )
    if kind == "smppi":
        dt = float(values.get("dt", 1.0))
        if abs(dt - params.control_dt) > 1e-9:
            raise ValueError(
                f"{name}: SMPPI's dt ({dt} s) must be the env's control step "
                f"({params.control_dt} s); rescale per-step values instead (see SMPPIConfig.dt)"
            )


def mpc_parts(request: MPCRequest) -> MPCParts:
    """The paper's cost on the scenario's course, planning through the table's ``model``:

    - ``"learned"`` (default): the shipped history MLP
      (:class:`~smppi_gym.models.learned_vehicle.LearnedVehicleModel`) with
      :class:`~smppi_gym.envs.kart.task.KartHistoryTask`, from the ``paper`` observation;
    - ``"oracle"``: :class:`~smppi_gym.envs.kart.oracle.OracleKartModel` (the plant's twin under
      the scenario's friction) with :class:`~smppi_gym.envs.kart.task.KartFullStateTask`, from
      the ``full`` observation (the preset adds ``env_kwargs = {observation = "full"}``).

    The env kwargs must ask for the model's observation and physical actions; the table's
    ``cost`` sub-table sets :class:`~smppi_gym.envs.kart.task.KartCostWeights` fields; the
    config's action bounds must lie inside the env's action box and SMPPI's ``dt`` must be the
    control step (a plan step is a control step). Bad input raises ``ValueError``.
    """
    from smppi_gym.control.config import config_from_dict
    from smppi_gym.envs.kart.oracle import OracleKartModel
    from smppi_gym.envs.kart.scenario import scenario_from_env_kwargs
    from smppi_gym.envs.kart.task import KartCost, KartCostWeights, KartFullStateTask

    name, table = request.name, request.table
    model_kind = table.get("model", "learned")
    options = config_from_dict(
        KartModelOptions, table.get("model_options", {}), source=f"{name}.model_options"
    )
    scenario = scenario_from_env_kwargs(request.env_kwargs)
    learned = (
        _load_learned(name, scenario.params, options.weights) if model_kind == "learned" else None
    )
    estimated = "friction_estimator" in table or "assumed_friction" in table
    if "friction_estimator" in table and "assumed_friction" in table:
        raise ValueError(
            f"{name}: friction_estimator (estimate the friction online) and assumed_friction "
            "(one value everywhere) exclude each other; give one"
        )
    want = None if learned is None else ("paper_mu" if learned.friction else "paper")
    if estimated:
        want = _check_estimated(name, model_kind, learned, request.env_kwargs)
    _check_interface(model_kind, request.env_kwargs, name, want)
    weights = config_from_dict(KartCostWeights, table.get("cost", {}), source=f"{name}.cost")
    _check_config(request.controller, request.values, scenario.params, name)
    cost = KartCost(scenario.course, weights, device=request.device, dtype=request.dtype)
    if learned is not None:
        if options.compile:
            raise ValueError(f"{name}.model_options: compile applies to the oracle model only")
        if estimated:
            return _estimated_parts(request, scenario.course, scenario.params, cost, learned)
        return _learned_parts(request, scenario.params, cost, learned)
    if options.weights is not None:
        raise ValueError(f"{name}.model_options: weights apply to the learned model only")
    if scenario.friction_change is not None:  # its twin plans on one static friction map
        raise ValueError(
            f"{name}: the oracle model plans on one friction map and cannot follow the env's "
            "friction_change; plan with a learned model (a friction-aware one reads the change)"
        )
    oracle = OracleKartModel(
        scenario.course,
        scenario.friction,
        scenario.params,
        device=request.device,
        dtype=request.dtype,
        compile=options.compile,
    )
    return MPCParts(KartFullStateTask(), oracle.step, cost)


def _load_learned(name: str, params: Any, weights: str | None) -> Any:
    """The :class:`~smppi_gym.models.vehicle_mlp.VehicleMLP` of ``weights`` (trained on this
    plant, at this control step)."""
    from pathlib import Path

    from smppi_gym.models.vehicle_mlp_files import load_model
    from smppi_gym.models.vehicle_training import DEFAULT_WEIGHTS, WEIGHTS_DIR

    path = DEFAULT_WEIGHTS if weights is None else Path(weights)
    if weights is not None and path.parent == Path(".") and not path.suffix:
        path = WEIGHTS_DIR / f"{weights}.pt"  # a shipped model's stem
    net, meta = load_model(path, plant_hash=params.plant_hash())
    if abs(meta.dt - params.control_dt) > 1e-9:
        raise ValueError(
            f"{name}: the vehicle model {path} steps {meta.dt} s, the env {params.control_dt} s"
        )
    return net


def _learned_parts(request: MPCRequest, params: Any, cost: Any, net: Any) -> MPCParts:
    """A learned history MLP and its task, planning through the model's fused rollout."""
    from smppi_gym.control.memory import RolloutMemory
    from smppi_gym.envs.kart.task import KartHistoryTask
    from smppi_gym.models.learned_vehicle import LearnedVehicleModel

    learned = LearnedVehicleModel(
        net, dt=params.control_dt, device=request.device, dtype=request.dtype
    )

    def rollout(state: Any, actions: Any) -> Any:
        return learned.rollout(state, actions, cost)

    task = KartHistoryTask(learned.history, dt=params.control_dt, friction=learned.friction)
    # The fused rollout keeps a (K, T + h - 1, pair + friction + 1) buffer and, per sample, one
    # entry per hidden unit of the net and its 1 (plus the default's allowance for the cost's
    # terms).
    hidden = sum(w.shape[0] for w in learned.hidden_layers)
    memory = RolloutMemory(
        per_step=learned.pair + learned.friction + 1,
        per_sample=RolloutMemory.per_sample + hidden,
    )
    return MPCParts(
        task, learned.step, cost, rollout=rollout, blocked_rollout=True, rollout_memory=memory
    )


def _check_estimated(name: str, model_kind: str, learned: Any, env_kwargs: dict[str, Any]) -> str:
    """An estimated-friction agent plans through a friction-aware learned model and must not be
    handed the friction: its env gives the ``paper`` observation (returned as the one wanted)."""
    if learned is None or not learned.friction:
        raise ValueError(
            f"{name}: friction_estimator and assumed_friction need the learned model with a "
            f"friction-aware net (model_options.weights, e.g. 'vehicle_mlp_mu'), got model "
            f"{model_kind!r}" + ("" if learned is None else " with a friction-blind net")
        )
    observation = env_kwargs.get("observation", "paper")
    if observation != "paper":
        raise ValueError(
            f"{name}: an estimated-friction agent estimates the road friction from the car's "
            f"motion (an assumed-friction one assumes it) and must not be handed it: the env "
            f"must give observation='paper', but its kwargs ask for observation="
            f"{observation!r}, which carries the friction or the plant's full state"
        )
    return "paper"


def _estimated_parts(
    request: MPCRequest, course: Any, params: Any, cost: Any, net: Any
) -> MPCParts:
    """:func:`_learned_parts` with the friction ahead from an online
    :class:`~smppi_gym.models.friction_estimator.FrictionEstimator` (the table's
    ``friction_estimator`` settings) or, with ``assumed_friction = MU``, from
    :class:`~smppi_gym.models.friction_estimator.AssumedFriction` (MU everywhere), instead of
    the observation. Only the course reaches the task, never the scenario's friction."""
    import copy

    from smppi_gym.control.config import config_from_dict
    from smppi_gym.envs.kart.task import KartEstimatedFrictionTask
    from smppi_gym.models.friction_estimator import (
        AssumedFriction,
        FrictionEstimator,
        FrictionEstimatorConfig,
        FrictionSource,
    )

    estimator: FrictionSource
    if "assumed_friction" in request.table:
        mu = request.table["assumed_friction"]
        if isinstance(mu, bool) or not isinstance(mu, (int, float)):
            raise ValueError(f"{request.name}.assumed_friction must be a number > 0, got {mu!r}")
        estimator = AssumedFriction(float(mu), course.length)
    else:
        settings = dict(request.table["friction_estimator"])
        settings.setdefault("dt", params.control_dt)
        settings.setdefault("gravity", params.gravity)
        config = config_from_dict(
            FrictionEstimatorConfig, settings, source=f"{request.name}.friction_estimator"
        )
        # Its own float64 copy: the planner's copy is cast to the rollout's dtype.
        estimator = FrictionEstimator(copy.deepcopy(net).double(), course.length, config)
    parts = _learned_parts(request, params, cost, net)
    task = KartEstimatedFrictionTask(net.history, estimator, course, dt=params.control_dt)
    return MPCParts(task, parts.dynamics, cost, rollout=parts.rollout, blocked_rollout=True)


def build_reference_driver(request: AgentRequest) -> Any:
    """The :class:`~smppi_gym.agents.reference_driver.ReferenceDriver` from a table with
    ``kind = "reference_driver"``, ``friction_aware`` (default true), ``v_max`` (m/s, default
    40 km/h) and optional ``kwargs`` (its other constructor arguments). It drives the course and
    friction of the scenario of ``env_kwargs``, which must keep the ``paper`` observation and
    physical actions."""
    from smppi_gym.agents.reference_driver import ReferenceDriver
    from smppi_gym.envs.kart.scenario import scenario_from_env_kwargs

    name, table, kwargs = request.name, request.table, request.env_kwargs
    if request.env_id != KART_ID:
        raise ValueError(
            f"{name}: the reference driver drives KartTrack envs, not {request.env_id}"
        )
    if kwargs.get("observation", "paper") != "paper" or kwargs.get("normalize_actions", False):
        raise ValueError(
            f"{name}: the reference driver needs observation='paper' and physical actions "
            f"(normalize_actions=False); the env kwargs are {kwargs}"
        )
    scenario = scenario_from_env_kwargs(kwargs)
    driver = ReferenceDriver(
        scenario.course,
        scenario.friction,
        friction_aware=bool(table.get("friction_aware", True)),
        v_max=float(table.get("v_max", 40.0 / 3.6)),
        params=scenario.params,
        friction_change=scenario.friction_change,
        **dict(table.get("kwargs", {})),
    )
    driver.name = name
    driver.interface = request.interface
    return driver


def _nan_if_none(value: Any) -> float:
    return float("nan") if value is None else float(value)


def score(episode: Any) -> dict[str, float]:
    """Laps, mean lap time, resets, mean traversal time of C1..C6 (NaN: none completed), the
    slowest completed corner's minimum speed and the max |slip angle|, from the env's
    :meth:`~smppi_gym.envs.kart.env.KartTrackEnv.episode_summary` (``episode.env_summary``, its
    corner keys as strings after the JSON round trip)."""
    summary = episode.env_summary
    if not summary:
        raise ValueError("a KartTrack episode needs the env's episode summary ('env_summary')")
    corners = {str(k): v for k, v in summary["corner_times"].items()}
    scores = {
        "laps": float(summary["laps"]),
        "lap_time_mean_s": _nan_if_none(summary["mean_lap_time"]),
        "resets": float(summary["resets"]),
    }
    for c in CORNERS:
        scores[f"C{c}_s"] = _nan_if_none(corners.get(str(c)))
    scores["min_speed_mps"] = _nan_if_none(summary["min_speed"])
    scores["max_slip_deg"] = float(np.degrees(summary["max_slip"]))
    return scores


def corner_extremes(summary: dict[str, Any]) -> dict[str, float]:
    """Per corner ``C{c}_min_speed_mps`` and ``C{c}_max_slip_deg``: the minimum speed and the
    max |slip angle| over its completed traversals (NaN: none), from an episode summary (the
    paper's per-corner rows)."""
    min_speed = {str(k): v for k, v in summary["corner_min_speed"].items()}
    max_slip = {str(k): v for k, v in summary["corner_max_slip"].items()}
    out: dict[str, float] = {}
    for c in CORNERS:
        out[f"C{c}_min_speed_mps"] = _nan_if_none(min_speed.get(str(c)))
        out[f"C{c}_max_slip_deg"] = float(np.degrees(_nan_if_none(max_slip.get(str(c)))))
    return out


TABLE_COLUMNS = (
    ("laps", "laps", 1),
    ("lap time s", "lap_time_mean_s", 2),
    ("resets", "resets", 1),
    *[(f"C{c} s", f"C{c}_s", 2) for c in CORNERS],
    ("min corner speed m/s", "min_speed_mps", 2),
    ("max slip deg", "max_slip_deg", 1),
)


def provenance(table: Mapping[str, Any]) -> dict[str, Any]:
    """An MPC agent's provenance columns (:func:`smppi_gym.runner.provenance.provenance`): the
    cost's ``track_margin`` (0, the paper's binary edge, unless set) and, for the learned model
    without named weights, the default vehicle model's."""
    if table.get("model") not in ("learned", "oracle"):
        return {}
    columns: dict[str, Any] = {
        "track_margin_m": float(dict(table.get("cost", {})).get("track_margin", 0.0))
    }
    if table["model"] == "learned" and not dict(table.get("model_options", {})).get("weights"):
        from smppi_gym.models.vehicle_training import DEFAULT_WEIGHTS

        columns["weights"] = DEFAULT_WEIGHTS.stem
    return columns


SUITE = register_suite(
    Suite(
        env_ids=(KART_ID,),
        mpc_parts=mpc_parts,
        score=score,
        table_columns=TABLE_COLUMNS,
        figures=figures,
        default_agents=("mppi", "smppi", "sac"),
        action_labels=("steering-wheel angle (rad)", "desired speed (m/s)"),
        provenance=provenance,
        trace_info=("s", "mu", "corner", "lap"),
    )
)
