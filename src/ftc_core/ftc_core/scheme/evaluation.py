"""The evaluation function (40), the latched decision logic, and the raw-residual comparison detector.

(40) is read as a causal trailing window (docs/scheme.md, our reading of the gaps):
    P(t_k) = sqrt( (1/T) * integral over [t_k - T, t_k] of e_0^2 ),
with the integral by the trapezoid rule over the samples, and over the samples so far while t_k < T.
The window sum is updated in O(1) per step from a ring of segment areas, and re-summed exactly once
per ring turn so that rounding cannot accumulate. T may differ per run (a batch of windows) and may
change at run time up to `max_window`. The compiled kernels update run b of batch arrays in place;
`diagnose` is the diagnoser's step, the same for the node, the offline loop and the lanes.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from ftc_core.scheme.compiled import entry_point


class WindowState(NamedTuple):
    """The trailing window of (40) for a batch: per run its length in segments, the ring of segment
    areas, the window's sum and the previous sample's square."""
    segments: np.ndarray     # (B,) int64
    ring: np.ndarray         # (B, capacity)
    sums: np.ndarray         # (B,)
    previous: np.ndarray     # (B,)


class DetectorState(NamedTuple):
    """The latched decision for a batch: armed from arm_time, fault when P > threshold."""
    arm_time: float
    threshold: np.ndarray        # (B,)
    flag: np.ndarray             # (B,) bool
    detection_time: np.ndarray   # (B,), NaN until detection


@njit(cache=True, error_model="numpy")
def window_sum(b, k, segments, ring):
    """Exact sum of run b's window from its ring (after a window change, and once per ring turn)."""
    capacity = ring.shape[1]
    total = 0.0
    for age in range(min(segments[b], k)):          # age 0 = newest segment
        total += ring[b, (k - age) % capacity]
    return total


@njit(cache=True, error_model="numpy")
def trailing_rms_update(b, e, k, dt, window):
    """Add run b's sample e_k (k counts from 0) to its WindowState and return P_k of (40)."""
    segments, ring, sums, previous = window
    square = e * e
    if k == 0:
        previous[b] = square
        return np.sqrt(square)
    capacity = ring.shape[1]
    area = 0.5 * dt * (previous[b] + square)         # trapezoid of segment k
    previous[b] = square
    row = k % capacity
    leaving = k - segments[b]                        # segment that leaves the window
    old = ring[b, leaving % capacity] if leaving >= 1 else 0.0
    ring[b, row] = area
    if row == 0:
        sums[b] = window_sum(b, k, segments, ring)
    else:
        sums[b] = sums[b] + area - old
    covered = min(segments[b], k) * dt
    return np.sqrt(max(sums[b], 0.0) / covered)


@njit(cache=True, error_model="numpy")
def latch(b, t, P, detector):
    """Decision after (40) for run b: armed from t_arm, fault when P > P_th, latched; returns the flag."""
    if t >= detector.arm_time and not detector.flag[b] and P > detector.threshold[b]:
        detector.flag[b] = True
        detector.detection_time[b] = t
    return detector.flag[b]


@njit(cache=True, error_model="numpy")
def diagnose(b, k, t, dt, e0, raw_residual, window, detector, raw_window, raw_detector):
    """The diagnoser's step k (at t) for run b: (P, P_raw, flag, raw flag) from e_0 and y - xhat_1."""
    P = trailing_rms_update(b, e0, k, dt, window)                                # (40)
    P_raw = trailing_rms_update(b, raw_residual, k, dt, raw_window)
    return P, P_raw, latch(b, t, P, detector), latch(b, t, P_raw, raw_detector)


@njit(cache=True, error_model="numpy")
def _diagnose_batch(k, t, dt, e0, raw_residual, window, detector, raw_window, raw_detector, P, P_raw, flag,
                    raw_flag):
    for b in range(e0.size):
        P[b], P_raw[b], flag[b], raw_flag[b] = diagnose(b, k, t, dt, e0[b], raw_residual[b], window, detector,
                                                        raw_window, raw_detector)


@njit(cache=True, error_model="numpy")
def _update_batch(e, k, dt, window):
    P = np.empty(e.size)
    for b in range(e.size):
        P[b] = trailing_rms_update(b, e[b], k, dt, window)
    return P


@njit(cache=True, error_model="numpy")
def _resum_batch(k, segments, ring, sums):
    for b in range(sums.size):
        sums[b] = window_sum(b, k, segments, ring)


@njit(cache=True, error_model="numpy")
def _latch_batch(t, P, detector):
    for b in range(P.size):
        latch(b, t, P[b], detector)


class TrailingRMS:
    """Streaming P_k of (40) for a batch of residual signals."""

    def __init__(self, dt: float, window, max_window: float, batch: int = 1):
        self.dt = dt
        self.batch = batch
        self.capacity = int(round(max_window / dt))
        self.ring = np.zeros((batch, self.capacity))      # segment areas, segment j at column j % capacity
        self.sum = np.zeros(batch)
        self.previous = np.zeros(batch)                   # e^2 at the previous sample
        self.k = -1                                       # index of the last sample
        self.set_window(window)

    @property
    def window(self) -> np.ndarray:
        return self.segments * self.dt

    def set_window(self, window) -> None:
        """New T (scalar or per run); takes effect at the next update, with the history kept."""
        segments = np.broadcast_to(np.rint(np.asarray(window, float) / self.dt).astype(np.int64), (self.batch,))
        if (segments < 1).any() or (segments > self.capacity).any():
            raise ValueError(f"window must be between dt and max_window ({self.capacity * self.dt:g} s)")
        self.segments = segments.copy()
        if self.k >= 1:
            _resum_batch(self.k, self.segments, self.ring, self.sum)

    def update(self, e: np.ndarray) -> np.ndarray:
        """Add the sample e_k (shape (B,)) and return P_k."""
        self.k += 1
        e = np.broadcast_to(np.asarray(e, float), (self.batch,)).copy()
        return _update_batch(e, self.k, self.dt, self.state)

    @property
    def state(self) -> WindowState:
        return WindowState(self.segments, self.ring, self.sum, self.previous)


class LatchedDetector:
    """Decision logic after (40): armed from t_arm, fault when P > P_th, and latched (docs/scheme.md)."""

    def __init__(self, threshold, arm_time: float, batch: int = 1):
        self.threshold = np.broadcast_to(np.asarray(threshold, float), (batch,)).copy()
        self.arm_time = arm_time
        self.flag = np.zeros(batch, bool)
        self.detection_time = np.full(batch, np.nan)

    @property
    def state(self) -> DetectorState:
        return DetectorState(float(self.arm_time), self.threshold, self.flag, self.detection_time)

    def update(self, t: float, P: np.ndarray) -> np.ndarray:
        _latch_batch(t, np.asarray(P, float), self.state)
        return self.flag

    def set_threshold(self, threshold) -> None:
        """New P_th (scalar or per run), for the next decision."""
        self.threshold[:] = threshold

    def clear(self) -> None:
        """Unlatch: no fault detected (a reset after repair)."""
        self.flag[:] = False
        self.detection_time[:] = np.nan


class Diagnoser:
    """The diagnoser block: P from e_0 (40) driving the flag, and the comparison detector on y - xhat_1.

    The comparison detector ("method of [31]" in the paper's Fig. 13-16) applies the same evaluation
    function to the raw output error, without the output filter; it is computed and reported, but only
    the filtered detector drives the fault-tolerant switch.
    """

    def __init__(self, params: dict, batch: int = 1, threshold=None, raw_threshold=None):
        p = params
        self.evaluation = TrailingRMS(p["dt"], p["window"], p["max_window"], batch)
        self.raw_evaluation = TrailingRMS(p["dt"], p["window"], p["max_window"], batch)
        self.detector = LatchedDetector(p["threshold"] if threshold is None else threshold, p["arm_time"], batch)
        self.raw_detector = LatchedDetector(p["raw_threshold"] if raw_threshold is None else raw_threshold,
                                            p["arm_time"], batch)
        self.batch = batch
        self._e0, self._raw_residual = np.empty(batch), np.empty(batch)
        self._diagnose = entry_point(_diagnose_batch)

    def set_window(self, window) -> None:
        self.evaluation.set_window(window)
        self.raw_evaluation.set_window(window)

    def set_arm_time(self, arm_time: float) -> None:
        self.detector.arm_time = self.raw_detector.arm_time = arm_time

    def set_threshold(self, threshold=None, raw_threshold=None) -> None:
        """New P_th and (or) the comparison detector's, for the next step."""
        if threshold is not None:
            self.detector.set_threshold(threshold)
        if raw_threshold is not None:
            self.raw_detector.set_threshold(raw_threshold)

    def clear_fault(self) -> None:
        """Unlatch the fault flag (a reset after repair); re-arm with set_arm_time."""
        self.detector.clear()

    def update(self, t: float, e0, raw_residual):
        """(P, P_raw, flag, raw_flag) at t_k."""
        evaluation, raw_evaluation = self.evaluation, self.raw_evaluation
        evaluation.k += 1
        raw_evaluation.k += 1
        self._e0[:], self._raw_residual[:] = e0, raw_residual
        B = self.batch
        P, P_raw, flag, raw_flag = np.empty(B), np.empty(B), np.empty(B, bool), np.empty(B, bool)
        self._diagnose(evaluation.k, float(t), float(evaluation.dt), self._e0, self._raw_residual, evaluation.state,
                       self.detector.state, raw_evaluation.state, self.raw_detector.state, P, P_raw, flag, raw_flag)
        return P, P_raw, flag, raw_flag
