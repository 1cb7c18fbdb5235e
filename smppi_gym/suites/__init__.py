"""One suite per env: what the generic factory, runner and CLI need to know about it (see
:mod:`smppi_gym.suites.base`). Importing this package registers the shipped suites."""

from smppi_gym.suites import kart, pendulum  # noqa: F401  (registers them)
from smppi_gym.suites.base import (
    AgentRequest,
    MPCParts,
    MPCRequest,
    Suite,
    find_suite,
    get_suite,
    register_suite,
    registered_suites,
)

__all__ = [
    "AgentRequest",
    "MPCParts",
    "MPCRequest",
    "Suite",
    "find_suite",
    "get_suite",
    "register_suite",
    "registered_suites",
]
