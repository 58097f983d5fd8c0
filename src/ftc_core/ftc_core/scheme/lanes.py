"""The sampled-data loop over a batch with its runs as SIMD lanes (Monte Carlo, calibration, sweeps).

Runs go in groups of LANES; within a group the observer's and the controller's states are held as
(entry, lane) arrays, so that every inner loop runs over the lanes with the same operations and
LLVM emits vector instructions for it. The loops here only lay the lanes out: each term is the
equation the one-run kernels call (observer.py, backstepping.py, integrate.py), compiled again with
fused multiply-adds (compiled.fused). The exception is the Gaussian basis: every entry of it is an
exp here (by a polynomial that vectorises, within 2 ulp of numpy's), where the one-run kernel uses
a recurrence of 4 exp per row. The plant, its model's kernels and the diagnoser stay per lane,
through the one-run kernels themselves. A run's result does not depend on the other runs of its
group (a short group is padded with copies that are never stored). The record and diagnose steps
here are those of the one-run loop too (simulation.py).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit, prange

from ftc_core.scheme import backstepping, integrate, observer
from ftc_core.scheme.compiled import FMA, fused
from ftc_core.scheme.evaluation import diagnose
from ftc_core.scheme.filter import output_filter_rate
from ftc_core.scheme.guard import within_bounds
from ftc_core.scheme.integrate import RK4_NODES
from ftc_core.scheme.observer import injection_gains, output_error
from ftc_core.scheme.plant import PlantRuns, plant_measure, plant_step

LANES = 8                        # doubles of one run each, in two AVX2 registers

# the equations of the one-run kernels, with fused multiply-adds
leading_rate = fused(observer.leading_rate)
xhat_rate = fused(observer.xhat_rate)
dhat_rate = fused(observer.dhat_rate)
weight_rate = fused(observer.weight_rate)
first_virtual_control = fused(backstepping.first_virtual_control)
dsc_filter_rate = fused(backstepping.dsc_filter_rate)
virtual_control = fused(backstepping.virtual_control)
fault_tolerant_command = fused(backstepping.fault_tolerant_command)
rk4_stage = fused(integrate.rk4_stage)
rk4_combine = fused(integrate.rk4_combine)

_LOG2E = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01     # fdlibm's split of ln 2: k * _LN2_HI is exact for |k| < 2^11
_LN2_LO = 1.90821492927058770002e-10
_SHIFTER = 6755399441055744.0 + 1023.0   # 1.5 * 2^52 + the exponent bias: round(x) lands in the low bits


@njit(cache=True, error_model="numpy", fastmath=FMA)
def exp_into(x, out, rounded, scale_bits):
    """out = exp(x) elementwise for 1-D arrays (x clamped to [-708, 709]: exp(-708), not 0, below):
    x = k ln 2 + r, |r| <= ln 2 / 2, exp(r) by its Taylor polynomial to degree 13 (remainder under
    1e-17), 2^k from the bits of the rounded float. `rounded` and `scale_bits` are float64 and int64
    work space of x's size."""
    rounded_bits = rounded.view(np.int64)
    scale = scale_bits.view(np.float64)
    for i in range(x.size):
        v = min(max(x[i], -708.0), 709.0)
        t = v * _LOG2E + _SHIFTER
        rounded[i] = t
        k = t - _SHIFTER
        r = (v - k * _LN2_HI) - k * _LN2_LO
        p = 1.0 / 6227020800.0
        p = p * r + 1.0 / 479001600.0
        p = p * r + 1.0 / 39916800.0
        p = p * r + 1.0 / 3628800.0
        p = p * r + 1.0 / 362880.0
        p = p * r + 1.0 / 40320.0
        p = p * r + 1.0 / 5040.0
        p = p * r + 1.0 / 720.0
        p = p * r + 1.0 / 120.0
        p = p * r + 1.0 / 24.0
        p = p * r + 1.0 / 6.0
        p = p * r + 0.5
        p = p * r + 1.0
        out[i] = p * r + 1.0
    for i in range(x.size):
        scale_bits[i] = rounded_bits[i] << 52           # k + 1023 into the exponent field: 2^k
    for i in range(x.size):
        out[i] *= scale[i]


@njit(cache=True, error_model="numpy", fastmath=FMA)
def networks(s, constants, basis, nn, argument, rounded, scale_bits):
    """nn (n+1, L) as network_outputs, lane by lane, at xhat_1..xhat_n of s (S, L); basis (n+1, r, L)."""
    centers, widths = constants.centers, constants.widths
    n, r = widths.size - 1, centers.size
    L = LANES
    d2 = basis[n]                                   # sum over j <= i of (x_j - c_m)^2, psi's row until exp
    d2[:] = 0.0
    for i in range(n + 1):
        if i < n:
            for m in range(r):
                for l in range(L):
                    d = s[2 + i, l] - centers[m]
                    d2[m, l] += d * d
        scale = -1.0 / widths[i]                   # a product, not a quotient, per entry: within 1 ulp
        for m in range(r):
            for l in range(L):
                argument[i, m, l] = d2[m, l] * scale
    exp_into(argument.reshape(argument.size), basis.reshape(basis.size), rounded, scale_bits)
    w0 = 2 * n + 3
    for i in range(n + 1):
        for l in range(L):
            nn[i, l] = 0.0
        for m in range(r):
            for l in range(L):
                nn[i, l] += s[w0 + i * r + m, l] * basis[i, m, l]


@njit(cache=True, error_model="numpy", fastmath=FMA)
def weight_norms(s, n, r, norms):
    """(||omega_1||, ..., ||omega_n||, ||varpi||) per lane."""
    w0 = 2 * n + 3
    L = LANES
    for i in range(n + 1):
        for l in range(L):
            norms[i, l] = 0.0
        for m in range(r):
            for l in range(L):
                norms[i, l] += s[w0 + i * r + m, l] ** 2
        for l in range(L):
            norms[i, l] = np.sqrt(norms[i, l])


@njit(cache=True, error_model="numpy", fastmath=FMA)
def observer_rate(s, y, u, mode, gains, constants, basis, nn, e0, ds):
    """observer_rate (observer.py) per lane: (6), (10)/(44), (12), (18), (48); gains (n+1, L) the injection
    gains of (10) or (44) at the rate's time, mode 1.0 where the lane is faulty, else 0.0."""
    c = constants
    n, r = gains.shape[0] - 1, c.centers.size
    L = LANES
    inv_gamma0 = 1.0 / c.gamma0
    for l in range(L):
        e0[l] = output_error(s[0, l], s[1, l])
        ds[0, l] = output_filter_rate(s[0, l], y[l], c.gamma0)
        ds[1, l] = xhat_rate(leading_rate(s[1, l], s[2, l], inv_gamma0), s[n + 2, l], gains[0, l], e0[l])
    for i in range(1, n + 1):
        for l in range(L):
            linear = s[i + 2, l] if i < n else 0.0
            ds[1 + i, l] = xhat_rate(linear, s[n + 2 + i, l], gains[i, l], e0[l]) + nn[i - 1, l]
    for l in range(L):
        ds[n + 1, l] += u[l] + mode[l] * nn[n, l]                          # varpi^T psi only in (44)
    for i in range(n + 1):
        for l in range(L):
            ds[n + 2 + i, l] = dhat_rate(c.lambda_3[i], c.lambda_4[i], e0[l], s[n + 2 + i, l])
    w0 = 2 * n + 3
    for i in range(n + 1):
        for m in range(r):
            j = w0 + i * r + m
            for l in range(L):
                ds[j, l] = weight_rate(c.weight_rate[i], c.weight_gain[i], e0[l], basis[i, m, l], s[j, l])
    for m in range(r):                                                     # varpi is adapted only after detection
        for l in range(L):
            ds[w0 + n * r + m, l] *= mode[l]


@njit(cache=True, error_model="numpy")
def rk4_stage_lanes(state, rate, a, h, out):
    """rk4_stage over every entry of (entry, lane) arrays."""
    rk4_stage(state.reshape(state.size), rate.reshape(rate.size), a, h, out.reshape(out.size))


@njit(cache=True, error_model="numpy")
def rk4_combine_lanes(state, rates, h):
    """rk4_combine in place over every entry of (entry, lane) arrays; rates (4, entries, L)."""
    flat = state.reshape(state.size)
    rk4_combine(flat, rates.reshape((4, flat.size)), h, flat)


@njit(cache=True, error_model="numpy")
def observer_step(t, h, s, y, u, faulty, constants, w):
    """observer_step (observer.py) per lane; on entry w[4] and w[5] hold the basis and the networks at s."""
    gains, faulty_gains, rates, stage = w[0], w[1], w[2], w[3]
    basis, nn, lane_gains, mode = w[4], w[5], w[10], w[11]
    L = LANES
    for l in range(L):
        mode[l] = 1.0 if faulty[l] else 0.0
    for j in range(3):
        injection_gains(t + 0.5 * j * h, False, constants, gains[j])
        injection_gains(t + 0.5 * j * h, True, constants, faulty_gains[j])
        for i in range(gains.shape[1]):
            for l in range(L):
                lane_gains[j, i, l] = faulty_gains[j, i] if faulty[l] else gains[j, i]
    for j in range(4):
        if j > 0:
            rk4_stage_lanes(s, rates[j - 1], RK4_NODES[j], h, stage)
            networks(stage, constants, basis, nn, w[6], w[7], w[8])
        observer_rate(s if j == 0 else stage, y, u, mode, lane_gains[(j + 1) // 2], constants, basis, nn, w[9],
                      rates[j])
    rk4_combine_lanes(s, rates, h)


@njit(cache=True, error_model="numpy", fastmath=FMA)
def control_command(s, nn, faulty, initialize, laws, filtered, inputs, u):
    """control_command (backstepping.py) per lane: u of (30) or (51); filtered (n, L), inputs (n, L)."""
    n, L = filtered.shape[0], LANES
    alpha = np.empty(L)
    for l in range(L):
        alpha0_gain = laws.alpha0_gains[1] if faulty[l] else laws.alpha0_gains[0]
        alpha[l] = first_virtual_control(alpha0_gain, s[0, l], laws.gamma0, s[n + 2, l])
    for i in range(1, n + 1):
        for l in range(L):
            if initialize:
                filtered[i - 1, l] = alpha[l]        # alpha_i^c(0) = alpha_{i-1}(0) of (16)
            inputs[i - 1, l] = alpha[l]
            inv_lambda = laws.inv_lambdas[1, i - 1] if faulty[l] else laws.inv_lambdas[0, i - 1]
            z_gain = laws.z_gains[1, i - 1] if faulty[l] else laws.z_gains[0, i - 1]
            filtered_rate = dsc_filter_rate(alpha[l], filtered[i - 1, l], inv_lambda)
            alpha[l] = virtual_control(z_gain, s[1 + i, l], filtered[i - 1, l], nn[i - 1, l], s[n + 2 + i, l],
                                       filtered_rate)
    for l in range(L):
        u[l] = fault_tolerant_command(alpha[l], nn[n, l], faulty[l])


@njit(cache=True, error_model="numpy", fastmath=FMA)
def filters_advance(h, filtered, inputs, inv_lambdas, faulty, rates, stage):
    """filters_advance (backstepping.py) per lane: one RK4 step of the filters (16)."""
    n, L = filtered.shape[0], LANES
    for j in range(4):
        if j == 0:
            stage[:] = filtered
        else:
            rk4_stage_lanes(filtered, rates[j - 1], RK4_NODES[j], h, stage)
        for i in range(n):
            for l in range(L):
                inv_lambda = inv_lambdas[1, i] if faulty[l] else inv_lambdas[0, i]
                rates[j, i, l] = dsc_filter_rate(inputs[i, l], stage[i, l], inv_lambda)
    rk4_combine_lanes(filtered, rates, h)


class Series(NamedTuple):
    """The recorded series of simulation.SERIES but t, (steps, B, ...) each; one not recorded has no rows."""
    x: np.ndarray
    y: np.ndarray
    x0: np.ndarray
    xhat: np.ndarray
    dhat: np.ndarray
    nn: np.ndarray
    fault_nn: np.ndarray
    weight_norms: np.ndarray
    e0: np.ndarray
    P: np.ndarray
    P_raw: np.ndarray
    flag: np.ndarray
    raw_flag: np.ndarray
    u: np.ndarray


@njit(cache=True, error_model="numpy")
def record_step(series, k, b, l, x, y, s, nn, norms, e0, P, P_raw, fault_flag, raw_fault_flag, u):
    """Row k of run b of the Series arrays that are recorded (the others have no rows), from lane l of the
    (entry, lane) arrays s, nn and norms (the one-run loop passes them as (entry, 1) views)."""
    n = x.size
    if series.x.shape[0]:
        series.x[k, b] = x
    if series.y.shape[0]:
        series.y[k, b] = y
    if series.x0.shape[0]:
        series.x0[k, b] = s[0, l]
    for i in range(n + 1):
        if series.xhat.shape[0]:
            series.xhat[k, b, i] = s[1 + i, l]
        if series.dhat.shape[0]:
            series.dhat[k, b, i] = s[n + 2 + i, l]
        if series.weight_norms.shape[0]:
            series.weight_norms[k, b, i] = norms[i, l]
        if series.nn.shape[0] and i < n:
            series.nn[k, b, i] = nn[i, l]
    if series.fault_nn.shape[0]:
        series.fault_nn[k, b] = nn[n, l]
    if series.e0.shape[0]:
        series.e0[k, b] = e0
    if series.P.shape[0]:
        series.P[k, b] = P
    if series.P_raw.shape[0]:
        series.P_raw[k, b] = P_raw
    if series.flag.shape[0]:
        series.flag[k, b] = fault_flag
    if series.raw_flag.shape[0]:
        series.raw_flag[k, b] = raw_fault_flag
    if series.u.shape[0]:
        series.u[k, b] = u


@njit(cache=True, error_model="numpy")
def diagnose_step(b, k, dt, e0, raw_residual, window, detector, raw_window, raw_detector, sups):
    """Run b's diagnoser at step k (evaluation.diagnose) and the sups of P and P_raw over t >= arm_time."""
    t = k * dt
    P, P_raw, fault_flag, raw_fault_flag = diagnose(b, k, t, dt, e0, raw_residual, window, detector, raw_window,
                                                    raw_detector)
    if t >= detector.arm_time:
        sups[0, b] = P if np.isnan(P) or P > sups[0, b] else sups[0, b]
        sups[1, b] = P_raw if np.isnan(P_raw) or P_raw > sups[1, b] else sups[1, b]
    return P, P_raw, fault_flag, raw_fault_flag


@njit(cache=True, error_model="numpy")
def _store(lane, b, s, filtered, states, filtered_states):
    for j in range(s.shape[0]):
        states[b, j] = s[j, lane]
    for i in range(filtered.shape[0]):
        filtered_states[b, i] = filtered[i, lane]


@njit(cache=True, error_model="numpy")
def _guard(s, bound, ok):
    """ok[l] = every entry of lane l finite and |.| <= bound (False for NaN), as guard.within_bound."""
    for l in range(LANES):
        ok[l] = True
    for j in range(s.shape[0]):
        for l in range(LANES):
            ok[l] = ok[l] and abs(s[j, l]) <= bound


@njit(cache=True, error_model="numpy")
def run_group(first, k_begin, k_end, last, dt, ftc, bounds, plant, observer_constants, states, laws, filtered_states,
              window, detector, raw_window, raw_detector, pending, u_last, diverged_step, sups, record, series):
    """Steps k_begin..k_end-1 of the runs first..first+LANES-1 not yet stopped, as simulation._run_steps
    does run by run."""
    constants, x = observer_constants, plant.x
    B, n = x.shape
    L, size, r = LANES, states.shape[1], constants.centers.size
    run = np.empty(L, np.int64)
    live = np.zeros(L, np.bool_)
    for l in range(L):
        run[l] = min(first + l, B - 1)            # a short group is padded with its last run, never stored
        live[l] = first + l < B and diverged_step[run[l]] < 0
    if not live.any():
        return
    s, filtered = np.empty((size, L)), np.empty((n, L))
    for l in range(L):
        s[:, l] = states[run[l]]
        filtered[:, l] = filtered_states[run[l]]
    N = (n + 1) * r * L
    w = (np.empty((3, n + 1)), np.empty((3, n + 1)), np.empty((4, size, L)), np.empty((size, L)),
         np.empty((n + 1, r, L)), np.empty((n + 1, L)), np.empty((n + 1, r, L)), np.empty(N), np.empty(N, np.int64),
         np.empty(L), np.empty((3, n + 1, L)), np.empty(L))
    basis, nn = w[4], w[5]
    y, u, applied, norms = np.zeros(L), np.empty(L), np.empty(L), np.zeros((n + 1, L))
    faulty, state_ok = np.zeros(L, np.bool_), np.empty(L, np.bool_)
    inputs, filter_rates, filter_stage = np.empty((n, L)), np.empty((4, n, L)), np.empty((n, L))
    plant_rates, plant_stage, disturbance = np.empty((4, n)), np.empty(n), np.empty(n)
    e0, P, P_raw = np.empty(L), np.empty(L), np.empty(L)
    fault_flag, raw_fault_flag = np.zeros(L, np.bool_), np.zeros(L, np.bool_)
    delay = pending.shape[1]
    for k in range(k_begin, k_end):
        t = k * dt
        for l in range(L):
            if live[l]:
                b = run[l]
                y[l] = plant_measure(t, x[b], plant.kernels, plant.constants, plant.amplitude[b], plant.frequency,
                                     plant.phase[b])
        networks(s, constants, basis, nn, w[6], w[7], w[8])                                # the estimate at t_k
        for l in range(L):
            if live[l]:
                e0[l] = output_error(s[0, l], s[1, l])
                P[l], P_raw[l], fault_flag[l], raw_fault_flag[l] = diagnose_step(run[l], k, dt, e0[l], y[l] - s[2, l],
                                                                                 window, detector, raw_window,
                                                                                 raw_detector, sups)
                faulty[l] = fault_flag[l] and ftc
        control_command(s, nn, faulty, k == 0, laws, filtered, inputs, u)
        _guard(s, bounds.observer_state, state_ok)
        if series.weight_norms.shape[0]:
            weight_norms(s, n, r, norms)
        for l in range(L):
            if not live[l]:
                continue
            b = run[l]
            u_last[b] = u[l]
            if record:
                record_step(series, k, b, l, x[b], y[l], s, nn, norms, e0[l], P[l], P_raw[l], fault_flag[l],
                            raw_fault_flag[l], u[l])
            if not (within_bounds(x[b], bounds.plant_state) and state_ok[l] and abs(u[l]) <= bounds.command):
                diverged_step[b] = k
            if diverged_step[b] >= 0 or k == last:
                _store(l, b, s, filtered, states, filtered_states)
                live[l] = False
                continue
            applied[l] = u[l]
            if delay:
                applied[l] = pending[b, k % delay]      # u_{k-d}, 0 for k < d
                pending[b, k % delay] = u[l]
            plant_step(t, dt, x[b], applied[l], plant.kernels, plant.constants, plant.amplitude[b], plant.frequency,
                       plant.phase[b], plant.fault_time[b], plant_rates, plant_stage, disturbance)
        if not live.any():
            return
        observer_step(t, dt, s, y, applied, faulty, constants, w)
        filters_advance(dt, filtered, inputs, laws.inv_lambdas, faulty, filter_rates, filter_stage)
    for l in range(L):
        if live[l]:
            _store(l, run[l], s, filtered, states, filtered_states)


@njit(cache=True, error_model="numpy", parallel=True)
def run_lanes(k_begin, k_end, last, dt, ftc, bounds, plant, observer_constants, states, laws, filtered, window,
              detector, raw_window, raw_detector, pending, u_last, diverged_step, sups, record, series):
    """simulation._run_steps with the runs in groups of LANES, the groups in parallel."""
    kernels, plant_constants, amplitude, frequency, phase, fault_time, x = plant
    for g in prange((x.shape[0] + LANES - 1) // LANES):
        # the plant is rebuilt inside the parallel loop: numba's parallel lowering takes no nested tuples
        run_group(g * LANES, k_begin, k_end, last, dt, ftc, bounds,
                  PlantRuns(kernels, plant_constants, amplitude, frequency, phase, fault_time, x), observer_constants,
                  states, laws, filtered, window, detector, raw_window, raw_detector, pending, u_last, diverged_step,
                  sups, record, series)
