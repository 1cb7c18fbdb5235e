"""Agents behind one protocol: MPC (MPPI, baselines, SMPPI) and stable-baselines3 policies."""

from smppi_gym.agents.base import Agent, EnvInterface, check_observation
from smppi_gym.agents.factory import (
    agent_env_kwargs,
    make_agent,
    make_agent_from_table,
    make_mpc_agent,
)
from smppi_gym.agents.mpc import MPCAgent
from smppi_gym.agents.sb3 import SB3Agent

__all__ = [
    "Agent",
    "EnvInterface",
    "MPCAgent",
    "SB3Agent",
    "agent_env_kwargs",
    "check_observation",
    "make_agent",
    "make_agent_from_table",
    "make_mpc_agent",
]
