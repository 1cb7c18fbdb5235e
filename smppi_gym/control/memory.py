"""How much memory one MPPI or SMPPI command needs, estimated before the controller is built.

:func:`act_memory_bytes` counts the controller's ``(K, T, m)`` buffers plus what the model
declares (:class:`RolloutMemory`); :func:`check_act_memory` refuses a configuration above
:func:`max_act_memory_bytes`, so an absurd K or T fails at construction instead of pushing a
shared machine into swap or the OOM killer in its first command.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import torch

from smppi_gym.control.config import MPPIConfig, SMPPIConfig, _float_array

MAX_ACT_MEMORY_ENV = "SMPPI_GYM_MAX_ACT_MEMORY_GB"
DEFAULT_MAX_ACT_MEMORY_GB = 4.0
"""The most one command may need (GiB) unless ``MAX_ACT_MEMORY_ENV`` says otherwise: some 100x
the largest shipped preset (the kart's K = 10000, T = 40: about 35 MiB), so that a typo in K or
T fails at construction rather than pushing a shared machine into swap or the OOM killer. An
environment variable, not a config field: the limit changes no result, so it must not change a
preset's fingerprint (and with it the episodes a rerun keeps)."""


@dataclass(frozen=True)
class RolloutMemory:
    """Floats per sample the rollout (model and costs) holds during one command, beyond the
    controller's own ``(K, T, m)`` buffers: ``per_step`` for each of the T plan steps (a fused
    rollout's state-action buffer), ``per_sample`` once (one step's states, activations and
    cost terms). The default fits a model stepped per plan step; it was measured at about 90
    floats for the pendulum's online MLP."""

    per_step: int = 0
    per_sample: int = 128


def act_memory_bytes(
    config: MPPIConfig | SMPPIConfig,
    action_dim: int,
    dtype: torch.dtype = torch.float32,
    rollout: RolloutMemory = RolloutMemory(),
) -> int:
    """The estimated peak bytes one ``command`` allocates: K samples times T steps of the
    controller's ``(K, T, m)`` buffers (the next command's noise, drawn ahead; MPPI: the samples
    and their clamped noise; SMPPI: the derivative samples, the integrated actions and the
    realised noise; one more for the difference in an action-difference cost,
    ``action_diff_weight`` or ``omega``) and of the
    rollout's ``per_step`` floats, plus its ``per_sample`` floats, at ``dtype``'s size."""
    if isinstance(config, MPPIConfig):
        buffers, field, smoothing = 3, "action_diff_weight", config.action_diff_weight
    else:
        buffers, field, smoothing = 4, "omega", config.omega
    buffers += bool(np.any(_float_array(field, smoothing)))  # the error names the config field
    k, t = config.num_samples, config.horizon
    floats = k * (t * (buffers * action_dim + rollout.per_step) + rollout.per_sample)
    return floats * torch.empty((), dtype=dtype).element_size()


def max_act_memory_bytes() -> float:
    """The limit of :func:`check_act_memory`: ``SMPPI_GYM_MAX_ACT_MEMORY_GB`` GiB, else
    :data:`DEFAULT_MAX_ACT_MEMORY_GB`; ``ValueError`` naming the variable for a bad value."""
    raw = os.environ.get(MAX_ACT_MEMORY_ENV)
    if raw is None:
        return DEFAULT_MAX_ACT_MEMORY_GB * 2**30
    try:
        value = float(raw)
    except ValueError:
        value = float("nan")
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"{MAX_ACT_MEMORY_ENV} must be a positive number of GiB, got {raw!r}")
    return value * 2**30


def check_act_memory(
    config: MPPIConfig | SMPPIConfig, action_dim: int, dtype: torch.dtype, rollout: RolloutMemory
) -> int:
    """The estimate of :func:`act_memory_bytes`; ``ValueError`` naming K, T and the estimate
    when one command would need more than :func:`max_act_memory_bytes`."""
    need, limit = act_memory_bytes(config, action_dim, dtype, rollout), max_act_memory_bytes()
    if need > limit:
        raise ValueError(
            f"num_samples (K) = {config.num_samples} and horizon (T) = {config.horizon} with "
            f"{action_dim} action(s) need about {need / 2**30:.3g} GiB per command, above the "
            f"limit of {limit / 2**30:g} GiB; lower K or T, or raise the limit with "
            f"{MAX_ACT_MEMORY_ENV}"
        )
    return need
