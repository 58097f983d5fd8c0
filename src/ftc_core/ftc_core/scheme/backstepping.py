"""Dynamic-surface backstepping: error variables (15), first-order filters (16)-(17), virtual controls
(21), (25) and the control law (30); after detection the FTC forms (49), (50) and (51).

The controller computes u_k from the estimate at t_k; its filter states alpha_i^c then take one RK4
step with their inputs alpha_{i-1} held at their t_k values. The compiled kernels work on one run;
`laws` is the ControlLaws control_laws() builds from law_constants(). Each equation is a function on numbers
that these kernels and the SIMD lanes (lanes.py) both call.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from ftc_core.scheme.compiled import entry_point, equation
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



class ControlLaws(NamedTuple):
    """What the controller's kernels read: row 0 of each array the fault-free law, row 1 the FTC law."""
    alpha0_gains: np.ndarray     # (2,) of (21), (49)
    z_gains: np.ndarray          # (2, n) of (25)/(30), (50)/(51)
    inv_lambdas: np.ndarray      # (2, n) 1 / lambda_i of the filters (16)
    gamma0: float


def control_laws(params: dict) -> ControlLaws:
    """The kernels' ControlLaws from a controller parameter set."""
    nominal, ftc = law_constants(params)
    return ControlLaws(np.array([nominal.alpha0_gain, ftc.alpha0_gain]), np.stack([nominal.z_gains, ftc.z_gains]),
                       1.0 / np.stack([nominal.dsc_lambda, ftc.dsc_lambda]), float(params["gamma0"]))


@equation
def first_virtual_control(alpha0_gain, x0, gamma0, dhat0):
    """alpha_0 = -alpha0_gain z_0 - gamma_0 dhat_0 with z_0 = x_0 (15): (21), (49)."""
    return -alpha0_gain * x0 - gamma0 * dhat0


@equation
def dsc_filter_rate(alpha, filtered, inv_lambda):
    """alphadot_i^c = (alpha_{i-1} - alpha_i^c) / lambda_i  (16)."""
    return (alpha - filtered) * inv_lambda


@equation
def virtual_control(z_gain, xhat, filtered, network, dhat, filtered_rate):
    """alpha_i = -z_gain z_i - omega_i^T phi_i - dhat_i + alphadot_i^c with z_i = xhat_i - alpha_i^c (15):
    (25), (50); the last one is the command of (30)."""
    return -z_gain * (xhat - filtered) - network - dhat + filtered_rate


@equation
def fault_tolerant_command(alpha_n, fault_network, faulty):
    """u = alpha_n, and after detection minus varpi^T psi  (51)."""
    return alpha_n - (fault_network if faulty else 0.0)


@njit(cache=True, error_model="numpy")
def control_command(x0, xhat, dhat, nn, fault_nn, faulty, initialize, laws, filtered, inputs):
    """u_k of (30) (or (51) if faulty) from the estimate at t_k; inputs (n,) gets alpha_0..alpha_{n-1},
    the filter inputs of (16); with initialize the filter states are set to them first."""
    law = 1 if faulty else 0
    n = filtered.size
    alpha = first_virtual_control(laws.alpha0_gains[law], x0, laws.gamma0, dhat[0])
    for i in range(1, n + 1):
        if initialize:
            filtered[i - 1] = alpha                  # alpha_i^c(0) = alpha_{i-1}(0) of (16)
        inputs[i - 1] = alpha
        filtered_rate = dsc_filter_rate(alpha, filtered[i - 1], laws.inv_lambdas[law, i - 1])
        alpha = virtual_control(laws.z_gains[law, i - 1], xhat[i], filtered[i - 1], nn[i - 1], dhat[i], filtered_rate)
    return fault_tolerant_command(alpha, fault_nn, faulty)


@njit(cache=True, error_model="numpy")
def filter_rate(filtered, inputs, inv_lambda, out):
    """The rates of the filters (16)."""
    for i in range(filtered.size):
        out[i] = dsc_filter_rate(inputs[i], filtered[i], inv_lambda[i])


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
def _command_batch(x0, xhat, dhat, nn, fault_nn, faulty, initialize, laws, filtered, inputs, u):
    for b in range(x0.size):
        u[b] = control_command(x0[b], xhat[b], dhat[b], nn[b], fault_nn[b], faulty[b], initialize, laws,
                               filtered[b], inputs[b])


@njit(cache=True, error_model="numpy")
def _advance_batch(h, filtered, inputs, inv_lambdas, faulty, rates, stage):
    for b in range(filtered.shape[0]):
        filters_advance(h, filtered[b], inputs[b], inv_lambdas[1 if faulty[b] else 0], rates, stage)


class BacksteppingController:
    """Switching DSC backstepping controller; `faulty` selects (49)-(51) per run."""

    def __init__(self, params: dict, batch: int = 1):
        self.n = params["order"]
        self.dt = params["dt"]
        self.laws = control_laws(params)
        self.filter_state = np.zeros((batch, self.n))   # alpha_1^c .. alpha_n^c
        self.initialized = False
        self._commanded = False
        # the filter inputs and law of the last command (held over the filters' step), and work space
        self._inputs, self._faulty = np.empty((batch, self.n)), np.empty(batch, bool)
        self._rates, self._stage = np.empty((4, self.n)), np.empty(self.n)
        self._command, self._advance = entry_point(_command_batch), entry_point(_advance_batch)

    def command(self, est: Estimate, faulty: np.ndarray) -> np.ndarray:
        """u_k of (30) (or (51) where faulty) from the estimate at t_k; remembers the filter inputs."""
        self._faulty[:] = faulty
        x0, xhat, dhat, nn, fault_nn = (np.ascontiguousarray(a, float)
                                        for a in (est.x0, est.xhat, est.dhat, est.nn, est.fault_nn))
        u = np.empty(self.filter_state.shape[0])
        self._command(x0, xhat, dhat, nn, fault_nn, self._faulty, not self.initialized, self.laws, self.filter_state,
                      self._inputs, u)
        self.initialized = self._commanded = True
        return u

    def restart_filters(self) -> None:
        """The next `command` sets the filter states to its virtual controls, as at t = 0 in (16): after
        a gap in the estimates the held states are stale, and (alpha - alpha^c) / lambda would kick."""
        self.initialized = False

    def advance(self) -> None:
        """One RK4 step of the filters (16) over [t_k, t_{k+1}] with the inputs of `command` held."""
        if not self._commanded:
            raise RuntimeError("advance() before command()")
        self._advance(float(self.dt), self.filter_state, self._inputs, self.laws.inv_lambdas, self._faulty,
                      self._rates, self._stage)
