"""The evaluation function (40), the latched decision logic, and the raw-residual comparison detector.

(40) is read as a causal trailing window (docs/scheme.md, our reading of the gaps):
    P(t_k) = sqrt( (1/T) * integral over [t_k - T, t_k] of e_0^2 ),
with the integral by the trapezoid rule over the samples, and over the samples so far while t_k < T.
The window sum is updated in O(1) per step from a ring of segment areas, and re-summed exactly once
per ring turn so that rounding cannot accumulate. T may differ per run (a batch of windows) and may
change at run time up to `max_window`.
"""

from __future__ import annotations

import numpy as np


class TrailingRMS:
    """Streaming P_k of (40) for a batch of residual signals."""

    def __init__(self, dt: float, window, max_window: float, batch: int = 1):
        self.dt = dt
        self.batch = batch
        self.capacity = int(round(max_window / dt))
        self.ring = np.zeros((self.capacity, batch))      # segment areas, segment j at row j % capacity
        self.sum = np.zeros(batch)
        self.previous = np.zeros(batch)                   # e^2 at the previous sample
        self.k = -1                                       # index of the last sample
        self._cols = np.arange(batch)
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
        self._resum()

    def _resum(self) -> None:
        """Exact window sums from the ring (after a window change, and once per ring turn)."""
        if self.k < 1:
            return
        count = np.minimum(self.segments, self.k)               # segments in the window now
        ages = np.arange(self.capacity)[:, None]                 # 0 = newest segment
        rows = (self.k - ages) % self.capacity
        inside = ages < count[None, :]
        self.sum = np.where(inside, self.ring[rows, self._cols[None, :]], 0.0).sum(axis=0)

    def update(self, e: np.ndarray) -> np.ndarray:
        """Add the sample e_k (shape (B,)) and return P_k."""
        square = np.asarray(e, float) ** 2
        self.k += 1
        k = self.k
        if k == 0:
            self.previous = square
            return np.sqrt(square)
        area = 0.5 * self.dt * (self.previous + square)
        self.previous = square
        row = k % self.capacity
        leaving = k - self.segments                              # segment that leaves the window
        old = np.where(leaving >= 1, self.ring[leaving % self.capacity, self._cols], 0.0)
        self.ring[row] = area
        if row == 0:
            self._resum()
        else:
            self.sum = self.sum + area - old
        covered = np.minimum(self.segments, k) * self.dt
        return np.sqrt(np.maximum(self.sum, 0.0) / covered)


class LatchedDetector:
    """Decision logic after (40): armed from t_arm, fault when P > P_th, and latched (docs/scheme.md)."""

    def __init__(self, threshold, arm_time: float, batch: int = 1):
        self.threshold = np.broadcast_to(np.asarray(threshold, float), (batch,)).copy()
        self.arm_time = arm_time
        self.flag = np.zeros(batch, bool)
        self.detection_time = np.full(batch, np.nan)

    def update(self, t: float, P: np.ndarray) -> np.ndarray:
        if t >= self.arm_time:
            rising = ~self.flag & (P > self.threshold)
            if rising.any():
                self.detection_time[rising] = t
                self.flag = self.flag | rising
        return self.flag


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

    def set_window(self, window) -> None:
        self.evaluation.set_window(window)
        self.raw_evaluation.set_window(window)

    def set_arm_time(self, arm_time: float) -> None:
        self.detector.arm_time = self.raw_detector.arm_time = arm_time

    def update(self, t: float, e0: np.ndarray, raw_residual: np.ndarray):
        """(P, P_raw, flag, raw_flag) at t_k."""
        P = self.evaluation.update(e0)
        P_raw = self.raw_evaluation.update(raw_residual)
        return P, P_raw, self.detector.update(t, P).copy(), self.raw_detector.update(t, P_raw).copy()
