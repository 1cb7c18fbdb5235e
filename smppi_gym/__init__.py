"""smppi-gym: MPPI, its smoothing baselines and SMPPI (Kim et al., RA-L 2022) on gymnasium envs.

Importing the package registers its environments (idempotently):

- ``smppi_gym/PendulumSwingUp-v0``
- ``smppi_gym/KartTrack-v0`` (with a ``vector_entry_point`` for ``gymnasium.make_vec``)
"""

from __future__ import annotations

from importlib.metadata import version

import gymnasium as gym

__version__ = version("smppi-gym")
"""The installed distribution's version (pyproject.toml's, read from the package metadata)."""


def register_envs() -> None:
    """Register the package's env ids with gymnasium; a second call does nothing."""
    if "smppi_gym/PendulumSwingUp-v0" not in gym.registry:
        gym.register(
            id="smppi_gym/PendulumSwingUp-v0",
            entry_point="smppi_gym.envs.pendulum:PendulumSwingUpEnv",
            max_episode_steps=1000,
        )
    if "smppi_gym/KartTrack-v0" not in gym.registry:
        gym.register(
            id="smppi_gym/KartTrack-v0",
            entry_point="smppi_gym.envs.kart.env:KartTrackEnv",
            vector_entry_point="smppi_gym.envs.kart.vector:KartTrackVectorEnv",
            max_episode_steps=5000,
        )


register_envs()

__all__ = ["__version__", "register_envs"]
