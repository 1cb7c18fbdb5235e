"""The sampling core: MPPI, its update laws and SMPPI, in pure torch (no gymnasium)."""

from smppi_gym.control.config import MPPIConfig, SMPPIConfig, config_from_dict
from smppi_gym.control.controllers import MPPI, SMPPI, Controller, Diagnostics
from smppi_gym.control.sgf import SavitzkyGolay, savgol_matrix

__all__ = [
    "MPPI",
    "SMPPI",
    "Controller",
    "Diagnostics",
    "MPPIConfig",
    "SMPPIConfig",
    "SavitzkyGolay",
    "config_from_dict",
    "savgol_matrix",
]
