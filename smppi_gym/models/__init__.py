"""Dynamics models: analytic twins and learned MLPs."""

from smppi_gym.models.base import AnalyticModel, DynamicsModel
from smppi_gym.models.pendulum_mlp import OnlineTrainer, OnlineTrainingConfig, PendulumMLP

__all__ = ["AnalyticModel", "DynamicsModel", "OnlineTrainer", "OnlineTrainingConfig", "PendulumMLP"]
