"""Dynamic-surface backstepping: error variables (15), first-order filters (16)-(17), virtual controls
(21), (25) and the control law (30); after detection the FTC forms (49), (50) and (51).

The controller computes u_k from the estimate at t_k; its filter states alpha_i^c then take one RK4
step with their inputs alpha_{i-1} held at their t_k values. The compiled kernels work on one run;
`laws` is the tuple law_tuple() builds from law_constants().
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from ftc_core.scheme.integrate import RK4_NODES, rk4_combine, rk4_stage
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




def law_tuple(params: dict) -> tuple:
    """(alpha0 gains (2,), z gains (2, n), 1 / lambda (2, n), gamma_0): row 0 the fault-free law, row 1 FTC."""
    nominal, ftc = law_constants(params)
    return (np.array([nominal.alpha0_gain, ftc.alpha0_gain]), np.stack([nominal.z_gains, ftc.z_gains]),
            1.0 / np.stack([nominal.dsc_lambda, ftc.dsc_lambda]), float(params["gamma0"]))


@njit(cache=True, error_model="numpy")
def control_command(x0, xhat, dhat, nn, fault_nn, faulty, initialize, laws, filtered, inputs):
    """u_k of (30) (or (51) if faulty) from the estimate at t_k; inputs (n,) gets alpha_0..alpha_{n-1},
    the filter inputs of (16); with initialize the filter states are set to them first."""
    alpha0_gains, z_gains, inv_lambdas, gamma0 = laws
    law = 1 if faulty else 0
    n = filtered.size
    z0 = x0                                                                  # (15)
    alpha = -alpha0_gains[law] * z0 - gamma0 * dhat[0]                       # alpha_0 of (21)/(49)
    for i in range(1, n + 1):
        if initialize:
            filtered[i - 1] = alpha                  # alpha_i^c(0) = alpha_{i-1}(0) of (16)
        inputs[i - 1] = alpha
        filtered_rate = (alpha - filtered[i - 1]) * inv_lambdas[law, i - 1]  # alphadot_i^c from (16)
        z = xhat[i] - filtered[i - 1]                                         # (15)
        alpha = -z_gains[law, i - 1] * z - nn[i - 1] - dhat[i] + filtered_rate   # (25)/(50), (30)
    return alpha - (fault_nn if faulty else 0.0)                             # (51) adds -varpi^T psi


@njit(cache=True, error_model="numpy")
def filter_rate(filtered, inputs, inv_lambda, out):
    """alphadot_i^c = (alpha_{i-1} - alpha_i^c) / lambda_i  (16)."""
    for i in range(filtered.size):
        out[i] = (inputs[i] - filtered[i]) * inv_lambda[i]


@njit(cache=True, error_model="numpy")
def filters_advance(h, filtered, inputs, inv_lambda, rates, stage):
    """One RK4 step of the filters (16) over [t_k, t_{k+1}] with their inputs held; rates (4, n), stage (n,)."""
    for j in range(4):
        if j == 0:
            stage[:] = filtered
        else:
            rk4_stage(filtered, rates[j - 1], RK4_NODES[j], h, stage)
        filter_rate(stage, inputs, inv_lambda, rates[j])
    rk4_combine(filtered, rates, h, filtered)


@njit(cache=True, error_model="numpy")
def _command_batch(x0, xhat, dhat, nn, fault_nn, faulty, initialize, laws, filtered, inputs):
    u = np.empty(x0.size)
    for b in range(x0.size):
        u[b] = control_command(x0[b], xhat[b], dhat[b], nn[b], fault_nn[b], faulty[b], initialize, laws,
                               filtered[b], inputs[b])
    return u


@njit(cache=True, error_model="numpy")
def _advance_batch(h, filtered, inputs, inv_lambdas, laws_used):
    n = filtered.shape[1]
    rates, stage = np.empty((4, n)), np.empty(n)
    for b in range(filtered.shape[0]):
        filters_advance(h, filtered[b], inputs[b], inv_lambdas[laws_used[b]], rates, stage)


class BacksteppingController:
    """Switching DSC backstepping controller; `faulty` selects (49)-(51) per run."""

    def __init__(self, params: dict, batch: int = 1):
        self.n = params["order"]
        self.dt = params["dt"]
        self.laws = law_tuple(params)
        self.filter_state = np.zeros((batch, self.n))   # alpha_1^c .. alpha_n^c
        self.initialized = False
        self._inputs = None
        self._laws_used = None

    def command(self, est: Estimate, faulty: np.ndarray) -> np.ndarray:
        """u_k of (30) (or (51) where faulty) from the estimate at t_k; remembers the filter inputs."""
        B = self.filter_state.shape[0]
        faulty = np.broadcast_to(np.asarray(faulty, bool), (B,)).copy()
        inputs = np.empty_like(self.filter_state)
        x0, xhat, dhat, nn, fault_nn = (np.ascontiguousarray(a, float)
                                        for a in (est.x0, est.xhat, est.dhat, est.nn, est.fault_nn))
        u = _command_batch(x0, xhat, dhat, nn, fault_nn, faulty, not self.initialized, self.laws,
                           self.filter_state, inputs)
        self.initialized = True
        self._inputs, self._laws_used = inputs, faulty.astype(np.int64)
        return u

    def restart_filters(self) -> None:
        """The next `command` sets the filter states to its virtual controls, as at t = 0 in (16): after
        a gap in the estimates the held states are stale, and (alpha - alpha^c) / lambda would kick."""
        self.initialized = False

    def advance(self) -> None:
        """One RK4 step of the filters (16) over [t_k, t_{k+1}] with the inputs of `command` held."""
        if self._inputs is None:
            raise RuntimeError("advance() before command()")
        _advance_batch(self.dt, self.filter_state, self._inputs, self.laws[2], self._laws_used)
