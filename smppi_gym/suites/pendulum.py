"""The pendulum suites (``smppi_gym/PendulumSwingUp-v0`` and gymnasium's ``Pendulum-v1``): MPC
through the online MLP or the analytic twin, and the authors' success criterion."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from smppi_gym.suites.base import MPCParts, MPCRequest, Suite, register_suite

if TYPE_CHECKING:
    from smppi_gym.envs.pendulum_task import PendulumTask

SWINGUP_ID = "smppi_gym/PendulumSwingUp-v0"
MODELS = ("online_mlp", "analytic")
SUCCESS_COST = 0.1
SUCCESS_WINDOW = 300


def success_step(
    costs: np.ndarray, threshold: float = SUCCESS_COST, window: int = SUCCESS_WINDOW
) -> int:
    """The authors' success test: the first step of the first run of ``window`` consecutive
    costs (N,) below ``threshold``, or -1 if the state cost never stays that low that long."""
    below = np.asarray(costs) < threshold
    if len(below) < window:
        return -1
    runs = np.convolve(below.astype(np.int64), np.ones(window, dtype=np.int64), mode="valid")
    hits = np.flatnonzero(runs == window)
    return int(hits[0]) if len(hits) else -1


def score(episode: object) -> dict[str, float]:
    """``success`` (1/0) and ``steps_to_success`` (-1: none) from the episode's costs."""
    step = success_step(np.asarray(episode.costs))  # type: ignore[attr-defined]
    return {"success": float(step >= 0), "steps_to_success": float(step)}


def mpc_parts(request: MPCRequest) -> MPCParts:
    """The pendulum task's cost, planning through the table's ``model``: ``"online_mlp"``
    (default; an :class:`~smppi_gym.models.pendulum_mlp.OnlineTrainer` configured by the table's
    ``training``, learning as the agent drives) or ``"analytic"`` (the env's torch twin)."""
    from smppi_gym.control.config import config_from_dict
    from smppi_gym.envs.pendulum_task import PendulumTask
    from smppi_gym.models.pendulum_mlp import OnlineTrainer, OnlineTrainingConfig

    name, table = request.name, request.table
    if "cost" in table:
        raise ValueError(
            f"{name}: a 'cost' table configures the KartTrack cost, not {request.env_id}"
        )
    task = PendulumTask.for_env(request.env_id)
    model_kind = table.get("model", "online_mlp")
    if model_kind not in MODELS:
        raise ValueError(f"{name}: model must be one of {list(MODELS)}, got {model_kind!r}")
    if model_kind == "analytic":
        return MPCParts(task, task.dynamics, task.running_cost)
    training = config_from_dict(
        OnlineTrainingConfig, table.get("training", {}), source=f"{name}.training"
    )
    prior = exploratory_transitions(task, training.exploration_transitions, training.seed)
    learner = OnlineTrainer(training, dtype=request.dtype, prior=prior)
    return MPCParts(task, learner.step, task.running_cost, learner)


def exploratory_transitions(
    task: PendulumTask, count: int, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """``count`` transitions ``(states (P, 2), torques (P, 1), next states (P, 2))`` of the
    task's true dynamics from states uniform over theta in [-pi, pi], theta_dot within the speed
    limit and torques uniform over the motor's range: data that cover the whole state space,
    as no controller's episode does (None for ``count = 0``)."""
    import torch

    if count == 0:
        return None
    rng = np.random.default_rng(seed)
    p = task.params
    states = rng.uniform([-np.pi, -p.max_speed], [np.pi, p.max_speed], size=(count, 2))
    torques = rng.uniform(-p.max_torque, p.max_torque, size=(count, 1))
    nxt = task.dynamics(torch.as_tensor(states), torch.as_tensor(torques)).numpy()
    return states, torques, nxt


SUITE = register_suite(
    Suite(
        env_ids=(SWINGUP_ID,),
        mpc_parts=mpc_parts,
        score=score,
        success=success_step,
        default_agents=("mppi", "smppi", "sac"),
        action_labels=("torque (N m)",),
    )
)
# gymnasium's own pendulum: the same MPC parts (its torque-weighted cost), no success test (its
# reward is not the swing-up state cost the criterion is defined on).
CLASSIC_SUITE = register_suite(
    Suite(env_ids=("Pendulum-v1",), mpc_parts=mpc_parts, action_labels=("torque (N m)",))
)
