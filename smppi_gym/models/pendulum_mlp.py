"""The authors' online-learned pendulum model: a small MLP trained from scratch during the episode.

Input features (sin theta, cos theta, theta_dot, u), two hidden layers of 32 tanh units, output the
state change (delta theta, delta theta_dot) over one env step. :class:`OnlineTrainer` collects
transitions from the first step and retrains every ``retrain_every`` steps on all data so far
(``epochs`` passes in mini-batches, a fresh Adam each time, weights carried over): the authors'
protocol, with no bootstrap data, so the first plans use a random network.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn


@dataclass(frozen=True)
class OnlineTrainingConfig:
    """Online learning settings (the authors' values).

    Attributes:
        hidden: units per hidden layer (two layers, tanh).
        retrain_every: env steps between retrains.
        epochs: passes over all data per retrain.
        batch_size: mini-batch size.
        learning_rate: Adam step size.
        seed: seeds the initial weights and the mini-batch order.
        fused_adam: torch's fused Adam kernel (one kernel for all parameters, about a third
            of a retrain's time on CPU) instead of its per-parameter loop. The two differ only
            in float rounding, but a closed loop can amplify that, so ``False`` reproduces the
            runs made before this option existed bit for bit.
        exploration_transitions: beyond the authors' protocol, for replays: the model starts
            each episode fitted (``epochs`` passes) on this many exploratory transitions (the
            suite draws them; uniform states and torques), not from a random network.
        learn_online: record and retrain on the episode's own transitions; ``False`` with
            ``exploration_transitions`` = the episode length replaces the online data by an
            equally long exploratory data set.
    """

    hidden: int = 32
    retrain_every: int = 50
    epochs: int = 100
    batch_size: int = 50
    learning_rate: float = 1e-3
    seed: int = 0
    fused_adam: bool = True
    exploration_transitions: int = 0
    learn_online: bool = True


class PendulumMLP(nn.Module):
    """``step(states (K, 2), actions (K, 1)) -> (K, 2)`` through the learned state change."""

    def __init__(self, hidden: int = 32, generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(4, hidden),
            nn.Tanh(),
            nn.Linear(hidden, hidden),
            nn.Tanh(),
            nn.Linear(hidden, 2),
        )
        if generator is not None:
            with torch.no_grad():
                for layer in self.net:
                    if isinstance(layer, nn.Linear):
                        bound = 1.0 / np.sqrt(layer.in_features)
                        layer.weight.uniform_(-bound, bound, generator=generator)
                        layer.bias.uniform_(-bound, bound, generator=generator)

    @staticmethod
    def features(states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        theta, theta_dot = states[..., 0:1], states[..., 1:2]
        return torch.cat((torch.sin(theta), torch.cos(theta), theta_dot, actions), dim=-1)

    def forward(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return self.net(self.features(states, actions))

    def step(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return states + self.forward(states, actions)


class OnlineTrainer:
    """Collects ``(state, action, next_state)``; retrains a :class:`PendulumMLP` on a schedule."""

    def __init__(
        self,
        config: OnlineTrainingConfig = OnlineTrainingConfig(),
        dtype: torch.dtype = torch.float32,
        prior: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> None:
        """``prior``: ``(states (P, 2), actions (P, 1), next_states (P, 2))`` that every episode
        starts from (fitted at each reset), e.g. an exploratory data set."""
        self.config = config
        self.dtype = dtype
        self.prior = prior
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Start from a fresh random network and no data (or the prior data, fitted)."""
        self.generator = torch.Generator().manual_seed(self.config.seed if seed is None else seed)
        self.model = PendulumMLP(self.config.hidden, self.generator).to(self.dtype)
        self.inputs: list[np.ndarray] = []
        self.targets: list[np.ndarray] = []
        self.steps_since_train = 0
        self.num_trainings = 0
        if self.prior is not None:
            for transition in zip(*self.prior, strict=True):
                self._record(*transition)
            self.train()

    def add(self, state: np.ndarray, action: np.ndarray, next_state: np.ndarray) -> bool:
        """Record a transition; retrain when due. Returns whether a retrain happened (never
        with ``learn_online=False``: the model keeps what it was fitted on at reset)."""
        if not self.config.learn_online:
            return False
        self._record(state, action, next_state)
        self.steps_since_train += 1
        if self.steps_since_train >= self.config.retrain_every:
            self.train()
            return True
        return False

    def _record(self, state: np.ndarray, action: np.ndarray, next_state: np.ndarray) -> None:
        self.inputs.append(np.concatenate([state, action]).astype(np.float64))
        delta = np.asarray(next_state, dtype=np.float64) - np.asarray(state, dtype=np.float64)
        # theta comes from atan2 of the observation, so a step across +-pi would read as 2 pi.
        delta[0] = (delta[0] + np.pi) % (2 * np.pi) - np.pi
        self.targets.append(delta)

    def train(self) -> float:
        """Run the configured epochs on all data so far; returns the last epoch's mean loss.

        The features are computed once for all data (a mini-batch indexes them: elementwise,
        so bit for bit what :meth:`PendulumMLP.forward` computes) and the loss is read back only
        in the last epoch; both save per-step dispatch, which dominates these tiny batches."""
        cfg = self.config
        data = torch.as_tensor(np.stack(self.inputs), dtype=self.dtype)
        targets = torch.as_tensor(np.stack(self.targets), dtype=self.dtype)
        features = PendulumMLP.features(data[:, :2], data[:, 2:])
        net = self.model.net
        optimizer = torch.optim.Adam(
            net.parameters(), lr=cfg.learning_rate, fused=cfg.fused_adam or None
        )
        n = data.shape[0]
        total = 0.0
        for epoch in range(cfg.epochs):
            order = torch.randperm(n, generator=self.generator)
            last = epoch == cfg.epochs - 1
            for start in range(0, n, cfg.batch_size):
                idx = order[start : start + cfg.batch_size]
                loss = torch.mean((net(features[idx]) - targets[idx]) ** 2)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
                if last:
                    total += loss.item() * len(idx)
        self.steps_since_train = 0
        self.num_trainings += 1
        return total / n

    def step(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return self.model.step(states, actions)
