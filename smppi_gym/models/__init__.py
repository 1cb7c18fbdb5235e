"""Dynamics models: the pendulum's online MLP and the kart's learned history MLP."""

from smppi_gym.models.pendulum_mlp import OnlineTrainer, OnlineTrainingConfig, PendulumMLP

__all__ = ["OnlineTrainer", "OnlineTrainingConfig", "PendulumMLP"]
