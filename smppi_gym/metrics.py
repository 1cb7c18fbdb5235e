"""Smoothness metrics of action sequences, defined once for every study and runner.

Every metric is computed per action dimension on the sequence divided by that dimension's range
(``high - low``), so values are comparable across envs and dimensions:

- ``mean_abs_diff``: mean |a_t - a_{t-1}|.
- ``mean_abs_diff2``: mean |a_t - 2 a_{t-1} + a_{t-2}|.
- ``total_variation``: sum |a_t - a_{t-1}|.
- ``smoothness_sm``: the CAPS spectral metric (Mysore et al., 2021)
  ``Sm = 2 / (n f_s) * sum_i M_i f_i`` over the ``n`` bins of the one-sided amplitude spectrum
  of the mean-removed sequence (``M_i = 2 |rfft(a)_i| / N``, ``f_i = i f_s / N``). A sine of
  amplitude A at frequency f has Sm ~ 2 A f / (n f_s): higher means more high-frequency content.
"""

from __future__ import annotations

import numpy as np


def _normalised(actions: np.ndarray, action_range: np.ndarray | float | None) -> np.ndarray:
    a = np.asarray(actions, dtype=np.float64)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2:
        raise ValueError(f"actions must have shape (N,) or (N, m), got {a.shape}")
    if action_range is None:
        return a
    rng = np.broadcast_to(np.asarray(action_range, dtype=np.float64), (a.shape[1],))
    if np.any(~np.isfinite(rng)) or np.any(rng <= 0):
        raise ValueError(
            f"action_range must be positive and finite per dimension, got {rng.tolist()}"
        )
    return a / rng


def mean_abs_diff(
    actions: np.ndarray, action_range: np.ndarray | float | None = None
) -> np.ndarray:
    """``(m,)`` mean |delta a| per dimension."""
    a = _normalised(actions, action_range)
    return np.abs(np.diff(a, axis=0)).mean(axis=0) if len(a) > 1 else np.zeros(a.shape[1])


def mean_abs_diff2(
    actions: np.ndarray, action_range: np.ndarray | float | None = None
) -> np.ndarray:
    """``(m,)`` mean |delta^2 a| per dimension."""
    a = _normalised(actions, action_range)
    return np.abs(np.diff(a, n=2, axis=0)).mean(axis=0) if len(a) > 2 else np.zeros(a.shape[1])


def total_variation(
    actions: np.ndarray, action_range: np.ndarray | float | None = None
) -> np.ndarray:
    """``(m,)`` sum |delta a| per dimension."""
    a = _normalised(actions, action_range)
    return np.abs(np.diff(a, axis=0)).sum(axis=0)


def amplitude_spectrum(
    actions: np.ndarray, sample_rate: float, action_range: np.ndarray | float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Frequencies ``(n,)`` (Hz, DC excluded) and one-sided amplitudes ``(n, m)``."""
    a = _normalised(actions, action_range)
    n_samples = a.shape[0]
    spectrum = np.fft.rfft(a - a.mean(axis=0), axis=0)
    freqs = np.fft.rfftfreq(n_samples, d=1.0 / sample_rate)
    amplitudes = 2.0 * np.abs(spectrum) / n_samples
    return freqs[1:], amplitudes[1:]


def smoothness_sm(
    actions: np.ndarray, sample_rate: float, action_range: np.ndarray | float | None = None
) -> np.ndarray:
    """``(m,)`` the CAPS metric Sm per dimension (see the module docstring)."""
    freqs, amplitudes = amplitude_spectrum(actions, sample_rate, action_range)
    if len(freqs) == 0:
        return np.zeros(amplitudes.shape[1])
    return 2.0 / (len(freqs) * sample_rate) * (amplitudes * freqs[:, None]).sum(axis=0)


def smoothness_summary(
    actions: np.ndarray, sample_rate: float, action_range: np.ndarray | float | None = None
) -> dict[str, np.ndarray]:
    """All metrics at once, keyed by name, each ``(m,)``."""
    return {
        "mean_abs_diff": mean_abs_diff(actions, action_range),
        "mean_abs_diff2": mean_abs_diff2(actions, action_range),
        "total_variation": total_variation(actions, action_range),
        "smoothness_sm": smoothness_sm(actions, sample_rate, action_range),
    }


def plan_change(plans: np.ndarray, action_range: np.ndarray | float | None = None) -> np.ndarray:
    """``(m,)`` the mean i-axis change between consecutive plans (see the module docstring).

    ``plans`` is ``(N, T, m)`` (or ``(N, T)`` for one action dimension), one plan per control
    step, before the shift. Fewer than two plans, or T = 1, give zeros.
    """
    p = np.asarray(plans, dtype=np.float64)
    if p.ndim == 2:
        p = p[:, :, None]
    if p.ndim != 3:
        raise ValueError(f"plans must have shape (N, T) or (N, T, m), got {p.shape}")
    n, horizon, m = p.shape
    if action_range is not None:
        rng = np.broadcast_to(np.asarray(action_range, dtype=np.float64), (m,))
        if np.any(~np.isfinite(rng)) or np.any(rng <= 0):
            raise ValueError(
                f"action_range must be positive and finite per dimension, got {rng.tolist()}"
            )
        p = p / rng
    if n < 2 or horizon < 2:
        return np.zeros(m)
    return np.abs(p[1:, :-1] - p[:-1, 1:]).mean(axis=(0, 1))
