"""The strict-feedback plant (1) with disturbances, measurement noise and the sudden fault (3).

The example is the one-link robot (52): x1 = p, x2 = pdot, x3 = tau. Every array carries a leading
batch axis B, so one call simulates B independent runs (Monte Carlo calibration).
"""

from __future__ import annotations

import numpy as np

from ftc_core.scheme.plant import Scenario
from oracle.integrate import rk4_step


class SineSumFault:
    """The example's fault function eta(x) = bias + amplitude sin(x_1 + ... + x_n) of Section 4."""

    def __init__(self, p: dict):
        self.fault_bias = p["fault_bias"]
        self.fault_amplitude = p["fault_amplitude"]

    def fault(self, x: np.ndarray) -> np.ndarray:
        """eta(x), shape (B,)."""
        return self.fault_bias + self.fault_amplitude * np.sin(x.sum(axis=1))


class OneLinkRobot(SineSumFault):
    """f_i of the one-link robot (52) written in the form (1)."""

    order = 3
    state_names = ("position", "velocity", "torque")

    def __init__(self, p: dict):
        super().__init__(p)
        self.R_T = p["friction"] / p["inertia"]
        self.E_T = p["gravity"] / p["inertia"]
        self.Km_W = p["back_emf"] / p["inductance"]
        self.Q_W = p["resistance"] / p["inductance"]

    def drift(self, x: np.ndarray) -> np.ndarray:
        """(f_1(x1), f_2(x1, x2), f_3(x1, x2, x3)) for x of shape (B, 3)."""
        x1, x2, x3 = x[:, 0], x[:, 1], x[:, 2]
        f = np.empty_like(x)
        f[:, 0] = 0.1 * np.sin(x1)
        f[:, 1] = -self.R_T * x2 - self.E_T * np.sin(x1)
        f[:, 2] = -self.Km_W * x2 - self.Q_W * x3 + np.sin(x1 * x2 * x3)
        return f


class IntegratorChain(SineSumFault):
    """f_i = 0 for any order n: a chain of integrators (general-order tests and demos)."""

    def __init__(self, p: dict):
        super().__init__(p)
        self.order = p["order"]
        self.state_names = tuple(f"x{i}" for i in range(1, self.order + 1))

    def drift(self, x: np.ndarray) -> np.ndarray:
        return np.zeros_like(x)


MODELS = {"one_link_robot": OneLinkRobot, "integrator_chain": IntegratorChain}


class Plant:
    """Plant (1): xdot_i = x_{i+1} + f_i + d_sigma_i(t), xdot_n = u + f_n + beta(t - t_x) eta + d_sigma_n(t),
    y = x_1 + d_sigma0(t)."""

    def __init__(self, plant_params: dict, dt: float, scenario: Scenario):
        p = plant_params
        self.model = MODELS[p["model"]](p)
        self.dt = dt
        self.scenario = scenario
        self.x = scenario.initial_state.astype(float).copy()
        self.n = self.x.shape[1]
        self._u = np.zeros(scenario.batch)

    def sinusoids(self, t: float) -> np.ndarray:
        """(d_sigma0(t), d_sigma1(t), ..., d_sigma_n(t)), shape (B, n+1)."""
        s = self.scenario
        return s.amplitude * np.sin(s.frequency * t + s.phase)

    def fault_active(self, t: float) -> np.ndarray:
        """beta(t - t_x) of (3), shape (B,)."""
        return t >= self.scenario.fault_time

    def measure(self, t: float) -> np.ndarray:
        """y = x_1 + d_sigma0(t) at the current state (which is the state at t)."""
        s = self.scenario
        return self.x[:, 0] + s.amplitude[:, 0] * np.sin(s.frequency[0] * t + s.phase[:, 0])

    def _rhs(self, t: float, x: np.ndarray) -> np.ndarray:
        d = self.sinusoids(t)
        dx = self.model.drift(x) + d[:, 1:]
        dx[:, :-1] += x[:, 1:]
        dx[:, -1] += self._u
        active = self.fault_active(t)
        if active.any():
            dx[:, -1] += np.where(active, self.model.fault(x), 0.0)
        return dx

    def step(self, t: float, u: np.ndarray) -> None:
        """One RK4 step over [t, t + dt] with u held (zero-order hold)."""
        self._u = u
        self.x = rk4_step(self._rhs, t, self.x, self.dt)
