"""The paper's learned vehicle model: an MLP on a history of states and actions (section V-B).

The network sees the last ``h`` pairs of state ``x = [v_x, v_y, r]`` and action
``a = [steering-wheel angle, desired speed]``, an input of ``(|x| + |a|) * h`` values, and predicts
the change of ``x`` over one 0.1 s step. Hidden layers are 2x, 4x and 6x the input size (ReLU),
then 2x the input size (linear), as in the paper's table. Inputs and outputs are normalised with
statistics stored beside the weights.

Beyond the paper, a *friction-aware* variant (``friction=True``, the shipped
``vehicle_mlp_mu``) also reads the road friction mu of the current step, one input after the
pairs: the plant uses the friction under the car at the step's start for the whole step, so the
step's mu is what the change depends on, and older steps' mu add nothing the history does not
already carry.

This module holds the network, its training pairs (:func:`make_windows`) and fit
(:func:`train_mlp`), and :func:`fold_layers`; its use as a controller's dynamics model is
:class:`~smppi_gym.models.learned_vehicle.LearnedVehicleModel`, its files
:mod:`smppi_gym.models.vehicle_mlp_files`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

STATE_DIM = 3
ACTION_DIM = 2


class VehicleMLP(nn.Module):
    """``(B, (|x| + |a|) h [+ 1])`` raw features -> ``(B, |x|)`` raw state change (normalised
    inside); ``friction``: the last feature is the step's road friction mu."""

    input_mean: torch.Tensor
    input_std: torch.Tensor
    output_mean: torch.Tensor
    output_std: torch.Tensor

    def __init__(
        self,
        history: int,
        state_dim: int = STATE_DIM,
        action_dim: int = ACTION_DIM,
        friction: bool = False,
    ):
        super().__init__()
        if history < 1:
            raise ValueError(f"history (h) must be >= 1, got {history}")
        self.history, self.state_dim, self.action_dim = history, state_dim, action_dim
        self.friction = bool(friction)
        n = self.input_size
        self.net = nn.Sequential(
            nn.Linear(n, 2 * n),
            nn.ReLU(),
            nn.Linear(2 * n, 4 * n),
            nn.ReLU(),
            nn.Linear(4 * n, 6 * n),
            nn.ReLU(),
            nn.Linear(6 * n, 2 * n),
            nn.Linear(2 * n, state_dim),
        )
        self.register_buffer("input_mean", torch.zeros(n))
        self.register_buffer("input_std", torch.ones(n))
        self.register_buffer("output_mean", torch.zeros(state_dim))
        self.register_buffer("output_std", torch.ones(state_dim))

    @property
    def input_size(self) -> int:
        return (self.state_dim + self.action_dim) * self.history + int(self.friction)

    def set_normalisation(self, inputs: torch.Tensor, targets: torch.Tensor) -> None:
        """Store mean and std of raw ``inputs`` ``(N, n)`` and ``targets`` ``(N, |x|)``."""
        eps = 1e-6
        self.input_mean.copy_(inputs.mean(0))
        self.input_std.copy_(inputs.std(0).clamp_min(eps))
        self.output_mean.copy_(targets.mean(0))
        self.output_std.copy_(targets.std(0).clamp_min(eps))

    def forward(self, raw_inputs: torch.Tensor) -> torch.Tensor:
        """Raw features ``(B, n)`` -> raw predicted state change ``(B, |x|)``."""
        z = (raw_inputs - self.input_mean) / self.input_std
        return self.net(z) * self.output_std + self.output_mean


def make_windows(
    states: np.ndarray, actions: np.ndarray, history: int, mu: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Training pairs from one trajectory.

    Args:
        states: ``(N + 1, 3)`` [v_x, v_y, r] at each step.
        actions: ``(N, 2)`` the action applied after each state.
        history: h.
        mu: ``(N + 1,)`` the road friction under the car at each state, for a friction-aware
            model (the window ending at ``t`` reads ``mu[t]``, the friction of its step).

    Returns:
        inputs ``(N - h + 1, 5 h [+ 1])`` (oldest pair first, then ``mu``) and targets
        ``(N - h + 1, 3)``, the change ``x_{t+1} - x_t`` for the window ending at ``t``.
    """
    states, actions = np.asarray(states, np.float64), np.asarray(actions, np.float64)
    if states.shape[0] != actions.shape[0] + 1:
        raise ValueError(
            f"states must have one row more than actions, got {states.shape} and {actions.shape}"
        )
    if mu is not None and np.shape(mu) != (states.shape[0],):
        raise ValueError(f"mu must have one value per state {states.shape[0]}, got {np.shape(mu)}")
    pairs = np.concatenate([states[:-1], actions], axis=1)
    n = pairs.shape[0] - history + 1
    width = pairs.shape[1] * history + (mu is not None)
    if n <= 0:
        return np.zeros((0, width)), np.zeros((0, states.shape[1]))
    idx = np.arange(n)[:, None] + np.arange(history)[None, :]
    inputs = pairs[idx].reshape(n, -1)
    if mu is not None:
        step_mu = np.asarray(mu, np.float64)[history - 1 : -1, None]
        inputs = np.concatenate([inputs, step_mu], axis=1)
    targets = states[history:] - states[history - 1 : -1]
    return inputs, targets


@dataclass(frozen=True)
class TrainingConfig:
    """Offline training settings.

    Attributes:
        epochs: upper bound on passes over the training part.
        batch_size: mini-batch size.
        learning_rate: Adam step size.
        holdout_fraction: share of the training set held out for early stopping.
        patience: epochs without hold-out improvement before stopping.
        seed: seeds the initial weights, the hold-out split and the batch order.
    """

    epochs: int = 200
    batch_size: int = 256
    learning_rate: float = 1e-3
    holdout_fraction: float = 0.15
    patience: int = 15
    seed: int = 0


def train_mlp(
    inputs: np.ndarray,
    targets: np.ndarray,
    history: int,
    config: TrainingConfig = TrainingConfig(),
    *,
    friction: bool = False,
) -> tuple[VehicleMLP, dict[str, Any]]:
    """Fit a :class:`VehicleMLP` (friction-aware with ``friction``) with MSE and Adam,
    early-stopped on a hold-out part.

    Returns the model with the best hold-out weights and a log (epochs run, losses).
    """
    gen = torch.Generator().manual_seed(config.seed)
    torch.manual_seed(config.seed)  # nn.Linear's initialisation draws from the global generator
    x = torch.as_tensor(inputs, dtype=torch.float32)
    y = torch.as_tensor(targets, dtype=torch.float32)
    if x.shape[0] != y.shape[0] or x.shape[0] < 2:
        raise ValueError(
            f"need matching inputs and targets with >= 2 rows, got {x.shape}, {y.shape}"
        )
    model = VehicleMLP(history, friction=friction)
    if x.shape[1] != model.input_size:
        raise ValueError(
            f"inputs must have {model.input_size} columns (h={history}, friction={friction}), "
            f"got {x.shape[1]}"
        )
    perm = torch.randperm(x.shape[0], generator=gen)
    n_hold = max(1, round(config.holdout_fraction * x.shape[0]))
    hold, fit = perm[:n_hold], perm[n_hold:]
    model.set_normalisation(x[fit], y[fit])
    optimizer = torch.optim.Adam(model.parameters(), lr=config.learning_rate)
    y_std = model.output_std

    def loss_of(idx: torch.Tensor) -> torch.Tensor:
        return torch.mean(((model(x[idx]) - y[idx]) / y_std) ** 2)

    best, best_state, since, history_log = math.inf, None, 0, []
    epochs_run = 0
    for _ in range(config.epochs):
        epochs_run += 1
        model.train()
        order = fit[torch.randperm(fit.shape[0], generator=gen)]
        for start in range(0, order.shape[0], config.batch_size):
            loss = loss_of(order[start : start + config.batch_size])
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
        with torch.no_grad():
            hold_loss = float(loss_of(hold))
        history_log.append(hold_loss)
        if hold_loss < best - 1e-6:
            best, since = hold_loss, 0
            best_state = {k: v.clone() for k, v in model.state_dict().items()}
        else:
            since += 1
            if since >= config.patience:
                break
    assert best_state is not None
    model.load_state_dict(best_state)
    model.eval()
    return model, {
        "epochs_run": epochs_run,
        "best_holdout_loss": best,
        "holdout_losses": history_log,
    }


@torch.no_grad()
def fold_layers(net: VehicleMLP) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """The network as ``(weight (in, out), bias (out,))`` pairs for ``addmm``, with the input and
    output normalisation folded into the first and last layers and the two final linear layers
    (no activation between them) merged into one: the same function in fewer, larger ops."""
    linears = [m for m in net.net if isinstance(m, nn.Linear)]
    weights = [m.weight.detach().clone() for m in linears]
    biases = [m.bias.detach().clone() for m in linears]
    # x_norm = (x - mean) / std, so W x_norm + b = (W / std) x + (b - (W / std) mean).
    weights[0] = weights[0] / net.input_std
    biases[0] = biases[0] - weights[0] @ net.input_mean
    merged_w = weights[-1] @ weights[-2]
    merged_b = weights[-1] @ biases[-2] + biases[-1]
    weights[-2:], biases[-2:] = [merged_w], [merged_b]
    weights[-1] = weights[-1] * net.output_std[:, None]
    biases[-1] = biases[-1] * net.output_std + net.output_mean
    return [(w.T.contiguous(), b.contiguous()) for w, b in zip(weights, biases, strict=True)]
