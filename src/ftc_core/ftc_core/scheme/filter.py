"""The first-order output filter (6) that moves the measurement noise into the extended system (7)."""

from __future__ import annotations

from numba import njit


@njit(cache=True, error_model="numpy")
def output_filter_rate(x0, y, gamma0):
    """xdot_0 = -x_0 / gamma_0 + y / gamma_0  (6)."""
    return (y - x0) / gamma0
