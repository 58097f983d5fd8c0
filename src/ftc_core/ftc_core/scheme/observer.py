"""The non-fragile high-gain NN observer (10), its faulty form (44), and the adaptive laws
(12) (d-hat), (18)/(47) (function-network weights) and (48) (fault-network weights).

The observer block also integrates the output filter (6), since x_0 exists only inside it.
One state vector of size S holds, per run:
    x_0 | xhat_0..xhat_n | dhat_0..dhat_n | weights (n+1, r) row by row: omega_1..omega_n, varpi
The compiled kernels work on one run; `constants` is the ObserverConstants observer_constants() builds.
Each equation is a function on numbers (xhat_rate, dhat_rate, weight_rate, perturbation) that these kernels
and the SIMD lanes (lanes.py) both call.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from ftc_core.graph.topics import estimate_names
from ftc_core.scheme.compiled import entry_point, equation
from ftc_core.scheme.filter import output_filter_rate
from ftc_core.scheme.integrate import RK4_NODES, rk4_combine, rk4_stage
from ftc_core.scheme.rbf import gaussian_basis


def observer_gains(l: float, kappa) -> np.ndarray:
    """(l kappa_0, l^2 kappa_1, ..., l^{n+1} kappa_n): the injection gains of (10) before theta_i(t)."""
    kappa = np.asarray(kappa, float)
    return l ** np.arange(1, kappa.size + 1) * kappa


def faulty_constants(params: dict) -> tuple[float, list]:
    """l_c and kappa_c of (44): the fault-free values unless the file sets them (docs/scheme.md)."""
    l_c = params["l"] if params["faulty_l"] < 0 else params["faulty_l"]
    kappa_c = params["faulty_kappa"] or params["kappa"]
    return l_c, kappa_c


class ObserverConstants(NamedTuple):
    """What the observer's kernels read besides the state."""
    centers: np.ndarray          # (r,) c_m of the RBF networks
    widths: np.ndarray           # (n+1,) w_1..w_n, w_psi
    theta_amplitude: np.ndarray  # (n,) theta_i(t) = 1 + a_i sin(w_i t + phi_i) of (10)
    theta_frequency: np.ndarray
    theta_phase: np.ndarray
    gains: np.ndarray            # (n+1,) l^{i+1} kappa_i of (10)
    faulty_gains: np.ndarray     # (n+1,) the same of (44)
    lambda_3: np.ndarray         # (n+1,) of (12)
    lambda_4: np.ndarray
    weight_rate: np.ndarray      # (n+1,) lambda_1i, chi_1 of (18), (48)
    weight_gain: np.ndarray      # (n+1,) lambda_2i, chi_2
    gamma0: float


def observer_constants(params: dict) -> ObserverConstants:
    """The kernels' constants from an observer parameter set."""
    p = params
    return ObserverConstants(np.asarray(p["rbf_centers"], float),
            np.append(np.asarray(p["rbf_width"], float), p["fault_rbf_width"]),
            np.asarray(p["theta_amplitude"], float), np.asarray(p["theta_frequency"], float),
            np.asarray(p["theta_phase"], float),
            observer_gains(p["l"], p["kappa"]),                          # (10)
            observer_gains(*faulty_constants(p)),                        # (44)
            np.asarray(p["lambda_3"], float), np.asarray(p["lambda_4"], float),
            np.append(p["lambda_1"], p["chi_1"]).astype(float),          # lambda_1i, chi_1
            np.append(p["lambda_2"], p["chi_2"]).astype(float),          # lambda_2i, chi_2
            float(p["gamma0"]))


@equation
def output_error(x0, xhat0):
    """e_0 = x_0 - xhat_0  (11)."""
    return x0 - xhat0


@equation
def leading_rate(xhat0, xhat1, inv_gamma0):
    """The linear part of xhat_0' in (10), (xhat_1 - xhat_0) / gamma_0 (the (1-gamma_0)/gamma_0 term folded in)."""
    return xhat0 * -inv_gamma0 + xhat1 * inv_gamma0


@equation
def xhat_rate(linear, dhat, gain, e0):
    """xhat_i' of (10)/(44) before its network terms: xhat_{i+1} (or the leading part) + dhat_i + gain_i e_0."""
    return linear + dhat + gain * e0


@equation
def dhat_rate(lambda_3, lambda_4, e0, dhat):
    """dhat_i' = lambda_3i (e_0 - lambda_4i dhat_i)  (12)."""
    return lambda_3 * (e0 - lambda_4 * dhat)


@equation
def weight_rate(rate, gain, e0, basis, weight):
    """omega_im' = lambda_1i (lambda_2i e_0 phi_im - omega_im)  (18), and varpi's of (48) with chi_1, chi_2."""
    return rate * (gain * e0 * basis - weight)


@equation
def perturbation(amplitude, frequency, phase, t):
    """theta_i(t) = 1 + a_i sin(w_i t + phi_i), the gain perturbation of (10)."""
    return 1.0 + amplitude * np.sin(frequency * t + phase)


@njit(cache=True, error_model="numpy")
def network_outputs(s, constants, basis, nn):
    """nn (n+1,) = (omega_1^T phi_1, ..., omega_n^T phi_n, varpi^T psi) at xhat_1..xhat_n; fills basis."""
    centers, widths = constants.centers, constants.widths
    n, r = widths.size - 1, centers.size
    gaussian_basis(s[2:n + 2], centers, widths, basis)
    w0 = 2 * n + 3
    for i in range(n + 1):
        acc = 0.0
        for m in range(r):
            acc += s[w0 + i * r + m] * basis[i, m]
        nn[i] = acc


@njit(cache=True, error_model="numpy")
def injection_gains(t, faulty, constants, out):
    """The gains of (10) (or (44) if faulty) at time t: (l kappa_0, l^2 kappa_1 theta_1(t), ...)."""
    c = constants
    gains = c.faulty_gains if faulty else c.gains
    out[0] = gains[0] * 1.0
    for i in range(1, gains.size):
        out[i] = gains[i] * perturbation(c.theta_amplitude[i - 1], c.theta_frequency[i - 1], c.theta_phase[i - 1], t)


@njit(cache=True, error_model="numpy")
def observer_rate(s, y, u, faulty, gains_now, constants, basis, nn, ds):
    """d(state)/dt of (6), (10)/(44), (12), (18), (48) with y, u and the mode held, the injection gains
    at the time of the rate, and basis, nn holding the networks at s (network_outputs)."""
    c = constants
    n, r = gains_now.size - 1, c.centers.size
    faulty_f = 1.0 if faulty else 0.0
    e0 = output_error(s[0], s[1])
    ds[0] = output_filter_rate(s[0], y, c.gamma0)                # (6)
    ds[1] = xhat_rate(leading_rate(s[1], s[2], 1.0 / c.gamma0), s[n + 2], gains_now[0], e0)
    for i in range(1, n + 1):
        ds[1 + i] = xhat_rate(s[i + 2] if i < n else 0.0, s[n + 2 + i], gains_now[i], e0) + nn[i - 1]
    ds[n + 1] += u + faulty_f * nn[n]                            # varpi^T psi only in (44)
    for i in range(n + 1):
        ds[n + 2 + i] = dhat_rate(c.lambda_3[i], c.lambda_4[i], e0, s[n + 2 + i])
    w0 = 2 * n + 3
    for i in range(n + 1):
        for m in range(r):
            j = w0 + i * r + m
            ds[j] = weight_rate(c.weight_rate[i], c.weight_gain[i], e0, basis[i, m], s[j])
            if i == n:
                ds[j] *= faulty_f                                # varpi is adapted only after detection


@njit(cache=True, error_model="numpy")
def observer_step(t, h, s, y, u, faulty, constants, rates, stage, basis, nn, gains):
    """One RK4 step of s over [t, t + h] with y, u and the mode held. On entry basis and nn hold the
    networks at s (as observer_estimate leaves them); rates (4, S), stage (S,) and gains (3, n+1), the
    injection gains at t, t + h/2 and t + h, are work space."""
    for j in range(3):
        injection_gains(t + 0.5 * j * h, faulty, constants, gains[j])
    for j in range(4):
        if j > 0:
            rk4_stage(s, rates[j - 1], RK4_NODES[j], h, stage)
            network_outputs(stage, constants, basis, nn)
        observer_rate(s if j == 0 else stage, y, u, faulty, gains[(j + 1) // 2], constants, basis, nn, rates[j])
    rk4_combine(s, rates, h, s)


@njit(cache=True, error_model="numpy")
def observer_estimate(s, constants, basis, nn, weight_norms):
    """nn (n+1,) as network_outputs and the weight norms (||omega_1||..||omega_n||, ||varpi||)."""
    network_outputs(s, constants, basis, nn)
    n, r = basis.shape[0] - 1, basis.shape[1]
    w0 = 2 * n + 3
    for i in range(n + 1):
        acc = 0.0
        for m in range(r):
            acc += s[w0 + i * r + m] ** 2
        weight_norms[i] = np.sqrt(acc)


@njit(cache=True, error_model="numpy")
def _step_batch(t, h, states, y, u, faulty, constants, rates, stage, basis, nn, gains):
    for b in range(states.shape[0]):
        network_outputs(states[b], constants, basis, nn)
        observer_step(t, h, states[b], y[b], u[b], faulty[b], constants, rates, stage, basis, nn, gains)


@njit(cache=True, error_model="numpy")
def _rate_batch(t, states, y, u, faulty, constants):
    n, r = constants.widths.size - 1, constants.centers.size
    out = np.empty_like(states)
    basis, nn, gains = np.empty((n + 1, r)), np.empty(n + 1), np.empty(n + 1)
    for b in range(states.shape[0]):
        injection_gains(t, faulty[b], constants, gains)
        network_outputs(states[b], constants, basis, nn)
        observer_rate(states[b], y[b], u[b], faulty[b], gains, constants, basis, nn, out[b])
    return out


@njit(cache=True, error_model="numpy")
def _estimate_batch(states, constants, basis, nn, norms):
    for b in range(states.shape[0]):
        observer_estimate(states[b], constants, basis, nn[b], norms[b])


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

    @staticmethod
    def names(n: int) -> list[str]:
        """Entry names of the flat vector (the JointState `name` of /ftc/observer/estimate)."""
        return estimate_names(n)

    def to_vector(self, b: int = 0) -> list[float]:
        return ([float(self.x0[b])] + self.xhat[b].tolist() + self.dhat[b].tolist() + self.nn[b].tolist()
                + [float(self.fault_nn[b]), float(self.e0[b])] + self.weight_norms[b].tolist())

    @classmethod
    def from_vector(cls, n: int, values) -> "Estimate":
        v = np.asarray(values, float)
        if v.shape != (4 * n + 6,):
            raise ValueError(f"estimate vector: expected {4 * n + 6} entries for order {n}, got {v.size}")
        row = v[None, :]
        return cls(row[:, 0], row[:, 1:n + 2], row[:, n + 2:2 * n + 3], row[:, 2 * n + 3:3 * n + 3],
                   row[:, 3 * n + 3], row[:, 3 * n + 5:4 * n + 6])


class Observer:
    """Filter (6) + observer (10)/(44) + laws (12), (18), (48), stepped with RK4 and inputs held."""

    def __init__(self, params: dict, batch: int = 1):
        p = params
        n = self.n = p["order"]
        self.dt = p["dt"]
        self.constants = observer_constants(p)
        r = self.r = self.constants.centers.size
        self.xh = slice(1, n + 2)
        self.dh = slice(n + 2, 2 * n + 3)
        size = 2 * n + 3 + (n + 1) * r
        self.state = np.zeros((batch, size))
        self.state[:, 0] = p["initial_filter"]
        self.state[:, self.xh] = p["initial_estimate"]
        self.batch = batch
        # the inputs and the kernels' work space, reused at every step
        self._y, self._u, self._faulty = np.empty(batch), np.empty(batch), np.empty(batch, bool)
        self._work = (np.empty((4, size)), np.empty(size), np.empty((n + 1, r)), np.empty(n + 1), np.empty((3, n + 1)))
        self._step, self._estimate = entry_point(_step_batch), entry_point(_estimate_batch)

    def estimate(self) -> Estimate:
        s = self.state
        nn, norms = np.empty((self.batch, self.n + 1)), np.empty((self.batch, self.n + 1))
        self._estimate(s, self.constants, self._work[2], nn, norms)
        return Estimate(s[:, 0].copy(), s[:, self.xh].copy(), s[:, self.dh].copy(), nn[:, :self.n],
                        nn[:, self.n].copy(), norms)

    def _inputs(self, y, u, faulty):
        self._y[:], self._u[:], self._faulty[:] = y, u, faulty
        return self._y, self._u, self._faulty

    def rate(self, t: float, y, u, faulty) -> np.ndarray:
        """d(state)/dt at the current state and time t, for inputs y, u and the mode."""
        return _rate_batch(t, self.state, *self._inputs(y, u, faulty), self.constants)

    def step(self, t: float, y, u, faulty) -> None:
        """One RK4 step over [t, t + dt] with y, u and the mode held (the sampled-data loop of docs/scheme.md)."""
        self._step(float(t), float(self.dt), self.state, *self._inputs(y, u, faulty), self.constants, *self._work)
