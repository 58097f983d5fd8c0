"""Dynamic-surface backstepping: error variables (15), first-order filters (16)-(17), virtual controls
(21), (25) and the control law (30); after detection the FTC forms (49), (50) and (51).

The controller computes u_k from the estimate at t_k; its filter states alpha_i^c then take one RK4
step with their inputs alpha_{i-1} held at their t_k values.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ftc_core.scheme.integrate import rk4_step
from ftc_core.scheme.observer import Estimate, faulty_constants


@dataclass(frozen=True)
class LawConstants:
    """The numbers one law set needs: alpha_0 gain of (21), z_i gains of (25)/(30), filter constants (16)."""
    alpha0_gain: float        # (4 l^2 + 5) / (4 gamma_0) + rho_0 gamma_0
    z_gains: np.ndarray       # (n,) rho_i + l^{2i+2} kappa_i^2 theta_max^2 + c_i
    dsc_lambda: np.ndarray    # (n,)

    @classmethod
    def build(cls, l, kappa, rho, dsc_lambda, gamma0, theta_max, young_terms) -> "LawConstants":
        n = len(dsc_lambda)
        i = np.arange(1, n + 1)
        kappa = np.asarray(kappa, float)
        z_gains = np.asarray(rho[1:], float) + l ** (2 * i + 2) * kappa[1:] ** 2 * theta_max ** 2 + young_terms
        return cls((4 * l ** 2 + 5) / (4 * gamma0) + rho[0] * gamma0, z_gains, np.asarray(dsc_lambda, float))


def law_constants(params: dict) -> tuple[LawConstants, LawConstants]:
    """(fault-free law (21), (25), (30); FTC law (49), (50), (51)) from a controller parameter set."""
    p = params
    n = p["order"]
    # The Young's-inequality constants: -2 z_i in (25) and -1 z_n in (30); -3 z_ci in (50) and -1 in (51).
    nominal_terms = np.append(np.full(n - 1, 2.0), 1.0)
    ftc_terms = np.append(np.full(n - 1, 3.0), 1.0)
    nominal = LawConstants.build(p["l"], p["kappa"], p["rho"], p["dsc_lambda"], p["gamma0"], p["theta_max"],
                                 nominal_terms)
    l_c, kappa_c = faulty_constants(p)
    ftc = LawConstants.build(l_c, kappa_c, p["faulty_rho"] or p["rho"], p["faulty_dsc_lambda"] or p["dsc_lambda"],
                             p["gamma0"], p["theta_max"], ftc_terms)
    return nominal, ftc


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

    def restart_filters(self) -> None:
        """The next `command` sets the filter states to its virtual controls, as at t = 0 in (16): after
        a gap in the estimates the held states are stale, and (alpha - alpha^c) / lambda would kick."""
        self.initialized = False

    def _filter_rhs(self, t: float, filtered: np.ndarray) -> np.ndarray:
        return (self._inputs - filtered) * self._inv_lambda            # (16)

    def advance(self) -> None:
        """One RK4 step of the filters (16) over [t_k, t_{k+1}] with the inputs of `command` held."""
        if self._inputs is None:
            raise RuntimeError("advance() before command()")
        self.filter_state = rk4_step(self._filter_rhs, 0.0, self.filter_state, self.dt)
