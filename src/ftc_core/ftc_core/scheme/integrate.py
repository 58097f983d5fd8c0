"""One explicit Runge-Kutta 4 step, the integrator inside every block's sampling period, in two compiled
pieces: the stage states each block's rate function is evaluated at, and the weighted sum of the rates.

With rates k1..k4 at (t, y), (t + h/2, y + h/2 k1), (t + h/2, y + h/2 k2), (t + h, y + h k3):
    y(t + h) = y + h/6 (k1 + 2 k2 + 2 k3 + k4).
"""

from __future__ import annotations

from numba import njit

# stage j is evaluated at t + RK4_NODES[j] h, from y + RK4_NODES[j] h k_{j-1}
RK4_NODES = (0.0, 0.5, 0.5, 1.0)


@njit(cache=True, error_model="numpy")
def rk4_stage(state, rate, a, h, out):
    """out = state + (a h) rate."""
    ah = a * h
    for i in range(state.size):
        out[i] = state[i] + ah * rate[i]


@njit(cache=True, error_model="numpy")
def rk4_combine(state, rates, h, out):
    """out = state + h/6 (k1 + 2 k2 + 2 k3 + k4), rates of shape (4, size); out may be state."""
    w = h / 6.0
    for i in range(state.size):
        out[i] = state[i] + w * (rates[0, i] + 2.0 * rates[1, i] + 2.0 * rates[2, i] + rates[3, i])
