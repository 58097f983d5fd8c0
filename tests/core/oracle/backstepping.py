"""Dynamic-surface backstepping: error variables (15), first-order filters (16)-(17), virtual controls
(21), (25) and the control law (30); after detection the FTC forms (49), (50) and (51).

The controller computes u_k from the estimate at t_k; its filter states alpha_i^c then take one RK4
step with their inputs alpha_{i-1} held at their t_k values.
"""

from __future__ import annotations

import numpy as np

from ftc_core.scheme.backstepping import law_constants
from oracle.integrate import rk4_step
from oracle.observer import Estimate


class BacksteppingController:
    """Switching DSC backstepping controller; `faulty` selects (49)-(51) per run."""

    def __init__(self, params: dict, batch: int = 1):
        self.n = params["order"]
        self.dt = params["dt"]
        self.gamma0 = params["gamma0"]
        self.nominal, self.ftc = law_constants(params)
        self.filter_state = np.zeros((batch, self.n))   # alpha_1^c .. alpha_n^c
        self.initialized = False
        self._inputs = None
        self._inv_lambda = None

    def command(self, est: Estimate, faulty: np.ndarray) -> np.ndarray:
        """u_k of (30) (or (51) where faulty) from the estimate at t_k; remembers the filter inputs."""
        n = self.n
        faulty = np.asarray(faulty, bool)
        alpha0_gain = np.where(faulty, self.ftc.alpha0_gain, self.nominal.alpha0_gain)
        z_gains = np.where(faulty[:, None], self.ftc.z_gains, self.nominal.z_gains)
        inv_lambda = 1.0 / np.where(faulty[:, None], self.ftc.dsc_lambda, self.nominal.dsc_lambda)
        z0 = est.x0                                                     # (15)
        alpha = -alpha0_gain * z0 - self.gamma0 * est.dhat[:, 0]        # alpha_0 of (21)/(49)
        inputs = np.empty_like(self.filter_state)
        for i in range(1, n + 1):
            if not self.initialized:
                self.filter_state[:, i - 1] = alpha                    # alpha_i^c(0) = alpha_{i-1}(0) of (16)
            inputs[:, i - 1] = alpha
            filtered = self.filter_state[:, i - 1]
            filtered_rate = (alpha - filtered) * inv_lambda[:, i - 1]  # alphadot_i^c from (16)
            z = est.xhat[:, i] - filtered                               # (15)
            alpha = -z_gains[:, i - 1] * z - est.nn[:, i - 1] - est.dhat[:, i] + filtered_rate   # (25)/(50), (30)
        self.initialized = True
        self._inputs, self._inv_lambda = inputs, inv_lambda
        return alpha - np.where(faulty, est.fault_nn, 0.0)               # (51) adds -varpi^T psi

    def _filter_rhs(self, t: float, filtered: np.ndarray) -> np.ndarray:
        return (self._inputs - filtered) * self._inv_lambda            # (16)

    def advance(self) -> None:
        """One RK4 step of the filters (16) over [t_k, t_{k+1}] with the inputs of `command` held."""
        if self._inputs is None:
            raise RuntimeError("advance() before command()")
        self.filter_state = rk4_step(self._filter_rhs, 0.0, self.filter_state, self.dt)
