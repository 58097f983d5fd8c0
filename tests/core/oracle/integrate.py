"""One explicit Runge-Kutta 4 step: the integrator inside every block's sampling period."""

from __future__ import annotations


def rk4_step(rhs, t: float, state, h: float):
    """Advance `state` from t to t + h; `rhs(t, state)` returns d(state)/dt (inputs held by the caller)."""
    k1 = rhs(t, state)
    k2 = rhs(t + 0.5 * h, state + (0.5 * h) * k1)
    k3 = rhs(t + 0.5 * h, state + (0.5 * h) * k2)
    k4 = rhs(t + h, state + h * k3)
    return state + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
