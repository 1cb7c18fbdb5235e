"""Agents behind one protocol: MPC (MPPI, baselines, SMPPI); more arrive with later envs."""

from smppi_gym.agents.base import Agent, check_observation
from smppi_gym.agents.mpc import MPCAgent

__all__ = ["Agent", "MPCAgent", "check_observation"]
