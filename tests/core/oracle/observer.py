"""The non-fragile high-gain NN observer (10), its faulty form (44), and the adaptive laws
(12) (d-hat), (18)/(47) (function-network weights) and (48) (fault-network weights).

The observer block also integrates the output filter (6), since x_0 exists only inside it.
One state array of shape (B, S) holds, per run:
    x_0 | xhat_0..xhat_n | dhat_0..dhat_n | weights (n+1, r): rows omega_1..omega_n, varpi
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from oracle.filter import output_filter_rate
from oracle.integrate import rk4_step
from oracle.rbf import GaussianNetworks


def observer_gains(l: float, kappa) -> np.ndarray:
    """(l kappa_0, l^2 kappa_1, ..., l^{n+1} kappa_n): the injection gains of (10) before theta_i(t)."""
    kappa = np.asarray(kappa, float)
    return l ** np.arange(1, kappa.size + 1) * kappa


def faulty_constants(params: dict) -> tuple[float, list]:
    """l_c and kappa_c of (44): the fault-free values unless the file sets them (docs/scheme.md)."""
    l_c = params["l"] if params["faulty_l"] < 0 else params["faulty_l"]
    kappa_c = params["faulty_kappa"] or params["kappa"]
    return l_c, kappa_c


@dataclass
class Estimate:
    """What the observer publishes at t_k: everything the diagnoser and the controller need."""
    x0: np.ndarray            # (B,) output filter state
    xhat: np.ndarray          # (B, n+1) xhat_0..xhat_n
    dhat: np.ndarray          # (B, n+1)
    nn: np.ndarray            # (B, n) omega_i^T phi_i(xhat)
    fault_nn: np.ndarray      # (B,) varpi^T psi(xhat)
    weight_norms: np.ndarray  # (B, n+1) ||omega_1..n||, ||varpi||

    @property
    def e0(self) -> np.ndarray:
        """Filtered output error e_0 = x_0 - xhat_0 of (11)."""
        return self.x0 - self.xhat[:, 0]


class Observer:
    """Filter (6) + observer (10)/(44) + laws (12), (18), (48), stepped with RK4 and inputs held."""

    def __init__(self, params: dict, batch: int = 1):
        p = params
        n = self.n = p["order"]
        self.dt = p["dt"]
        self.gamma0 = p["gamma0"]
        self.networks = GaussianNetworks(p["rbf_centers"], p["rbf_width"], p["fault_rbf_width"])
        r = self.r = self.networks.r
        self.theta_amplitude = np.asarray(p["theta_amplitude"], float)
        self.theta_frequency = np.asarray(p["theta_frequency"], float)
        self.theta_phase = np.asarray(p["theta_phase"], float)
        self.gains = observer_gains(p["l"], p["kappa"])                     # (10)
        self.faulty_gains = observer_gains(*faulty_constants(p))          # (44)
        self.lambda_3 = np.asarray(p["lambda_3"], float)
        self.lambda_4 = np.asarray(p["lambda_4"], float)
        self.weight_rate = np.append(p["lambda_1"], p["chi_1"])[:, None]   # lambda_1i, chi_1
        self.weight_gain = np.append(p["lambda_2"], p["chi_2"])[:, None]   # lambda_2i, chi_2
        # Linear part of (10): xhat_0' = (xhat_1 - xhat_0) / gamma_0 (the (1-gamma_0)/gamma_0 term folded in),
        # xhat_i' = xhat_{i+1}.
        shift = np.eye(n + 1, k=1)
        shift[0, :2] = [-1.0 / self.gamma0, 1.0 / self.gamma0]
        self._shift_t = shift.T.copy()
        self.xh = slice(1, n + 2)
        self.dh = slice(n + 2, 2 * n + 3)
        self.ws = slice(2 * n + 3, 2 * n + 3 + (n + 1) * r)
        self.state = np.zeros((batch, 2 * n + 3 + (n + 1) * r))
        self.state[:, 0] = p["initial_filter"]
        self.state[:, self.xh] = p["initial_estimate"]
        self.batch = batch
        self._held = None

    def theta(self, t: float) -> np.ndarray:
        """Multiplicative gain perturbations (1, theta_1(t), ..., theta_n(t)) of (10)."""
        return np.append(1.0, 1.0 + self.theta_amplitude * np.sin(self.theta_frequency * t + self.theta_phase))

    def estimate(self) -> Estimate:
        s = self.state
        n, B = self.n, self.batch
        weights = s[:, self.ws].reshape(B, n + 1, self.r)
        nn = np.einsum("bir,bir->bi", weights, self.networks(s[:, self.xh][:, 1:]))
        return Estimate(s[:, 0].copy(), s[:, self.xh].copy(), s[:, self.dh].copy(), nn[:, :n], nn[:, n],
                        np.linalg.norm(weights, axis=2))

    def _rhs(self, t: float, s: np.ndarray) -> np.ndarray:
        y, u, faulty_f, gains_at = self._held
        n, B = self.n, s.shape[0]
        x0 = s[:, 0]
        xhat = s[:, self.xh]
        dhat = s[:, self.dh]
        weights = s[:, self.ws].reshape(B, n + 1, self.r)
        e0 = x0 - xhat[:, 0]
        basis = self.networks(xhat[:, 1:])                     # phi_1..phi_n, psi at xhat
        nn = np.einsum("bir,bir->bi", weights, basis)
        ds = np.empty_like(s)
        ds[:, 0] = output_filter_rate(x0, y, self.gamma0)       # (6)
        dxhat = xhat @ self._shift_t + dhat + gains_at[t] * e0[:, None]                   # (10)
        dxhat[:, 1:] += nn[:, :n]
        dxhat[:, n] += u + faulty_f * nn[:, n]                  # varpi^T psi only in (44)
        ds[:, self.xh] = dxhat
        ds[:, self.dh] = self.lambda_3 * (e0[:, None] - self.lambda_4 * dhat)                 # (12)
        dw = self.weight_rate * (self.weight_gain * e0[:, None, None] * basis - weights)      # (18), (48)
        dw[:, n] *= faulty_f[:, None]                           # varpi is adapted only after detection
        ds[:, self.ws] = dw.reshape(B, -1)
        return ds

    def _hold(self, t: float, y, u, faulty) -> None:
        faulty = np.asarray(faulty, bool)
        base = np.where(faulty[:, None], self.faulty_gains, self.gains)
        h = self.dt
        # theta_i(t) at the three RK4 stage times, computed once per step
        gains_at = {s: base * self.theta(s) for s in (t, t + 0.5 * h, t + h)}
        self._held = (np.asarray(y, float), np.asarray(u, float), faulty.astype(float), gains_at)

    def rate(self, t: float, y, u, faulty) -> np.ndarray:
        """d(state)/dt at the current state and time t, for inputs y, u and the mode."""
        self._hold(t, y, u, faulty)
        return self._rhs(t, self.state)

    def step(self, t: float, y, u, faulty) -> None:
        """One RK4 step over [t, t + dt] with y, u and the mode held (the sampled-data loop of docs/scheme.md)."""
        self._hold(t, y, u, faulty)
        self.state = rk4_step(self._rhs, t, self.state, self.dt)
