"""The first-order output filter (6) that moves the measurement noise into the extended system (7)."""

from __future__ import annotations


def output_filter_rate(x0, y, gamma0: float):
    """xdot_0 = -x_0 / gamma_0 + y / gamma_0  (6)."""
    return (y - x0) / gamma0
