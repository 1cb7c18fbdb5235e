"""Savitzky-Golay smoothing as a fixed linear map, so it runs as one matmul on any device.

scipy's ``savgol_filter(x, window, order, mode="interp")`` is linear in ``x``: interior points are
the dot product of a window with ``savgol_coeffs(window, order, use="dot")``; the first and last
``window // 2`` points are values of one polynomial of degree ``order`` fitted by least squares to
the first (last) ``window`` samples. :func:`savgol_matrix` builds that map for a sequence length,
which the controllers apply along the horizon axis.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.signal import savgol_coeffs


def savgol_matrix(length: int, window: int = 5, order: int = 3) -> np.ndarray:
    """The ``(length, length)`` matrix ``M`` with ``M @ x == savgol_filter(x, window, order)``.

    Uses scipy's default edge rule ``mode="interp"``. Requires ``length >= window`` (as scipy's
    ``interp`` mode does), an odd ``window`` and ``order < window``.
    """
    if window % 2 != 1 or window < 3:
        raise ValueError(f"window must be an odd integer >= 3, got {window}")
    if not 0 <= order < window:
        raise ValueError(f"order must be in [0, window), got order={order}, window={window}")
    if length < window:
        raise ValueError(f"sequence length must be >= window={window}, got {length}")
    half = window // 2
    matrix = np.zeros((length, length))
    interior = savgol_coeffs(window, order, use="dot")
    for i in range(half, length - half):
        matrix[i, i - half : i + half + 1] = interior
    # Edge rows: evaluate the least-squares polynomial of the edge window (the hat matrix).
    positions = np.arange(window, dtype=np.float64)
    vander = np.vander(positions, order + 1)
    hat = vander @ np.linalg.pinv(vander)
    matrix[:half, :window] = hat[:half]
    matrix[length - half :, length - window :] = hat[window - half :]
    return matrix


class SavitzkyGolay:
    """Smooth ``(T, m)`` sequences along time, optionally prefixed by a history of past values.

    With ``history = h``, the filter sees ``[past_h, ..., past_1, x_0, ..., x_{T-1}]`` and returns
    the last ``T`` smoothed values; this is how MPPI + SGF(U) uses the recently applied actions.
    """

    def __init__(
        self,
        horizon: int,
        *,
        window: int = 5,
        order: int = 3,
        history: int = 0,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float32,
    ) -> None:
        full = savgol_matrix(horizon + history, window, order)
        self.history = history
        self.matrix = torch.as_tensor(full[history:], device=device, dtype=dtype)

    def __call__(self, sequence: torch.Tensor, past: torch.Tensor | None = None) -> torch.Tensor:
        """Smooth ``sequence`` ``(T, m)``; ``past`` is ``(history, m)``, oldest first."""
        if self.history:
            if past is None or past.shape[0] != self.history:
                raise ValueError(f"past must have shape ({self.history}, m)")
            sequence = torch.cat((past, sequence), dim=0)
        return self.matrix @ sequence
