"""P of the detector (40) over many signals and windows in one TrailingRMS batch, and the records of
its running maximum after arming: the first step with P > P_th is the first record above P_th, so the
detection time for any threshold is a search in them."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from ftc_core.scheme.evaluation import TrailingRMS

#: ``progress(done, total)``, or None.
Progress = Callable[[int, int], None] | None


def _stream(signals: Sequence[np.ndarray], dt: float, windows: np.ndarray, max_window: float | None,
            progress: Progress):
    """(k, P_k) with P_k of shape (S * W,), column s * W + w = signal s with window w (40).
    ``max_window`` as the recording's diagnoser had it: TrailingRMS re-sums its window once per
    ring turn, so the same ring length gives P bit for bit as the node computed it."""
    S, W = len(signals), len(windows)
    K = max(len(s) for s in signals)
    E = np.zeros((K, S))
    for i, s in enumerate(signals):
        E[:len(s), i] = s
    rms = TrailingRMS(dt, np.tile(windows, S), max(float(windows.max()), max_window or 0.0), batch=S * W)
    with np.errstate(invalid="ignore", over="ignore"):
        for k in range(K):
            yield k, rms.update(np.repeat(E[k], W))
            if progress is not None and (k % 2000 == 0 or k == K - 1):
                progress(k + 1, K)


@dataclass
class RunningMaxima:
    """Per column: the records of the running maximum of P over the armed steps (steps, values,
    both increasing), concatenated column after column; column c is ``bounds[c]:bounds[c+1]``."""
    steps: np.ndarray
    values: np.ndarray
    bounds: np.ndarray

    @property
    def columns(self) -> int:
        return self.bounds.size - 1

    def sup(self) -> np.ndarray:
        """sup of P over the armed steps, per column (-inf: never armed)."""
        last = self.bounds[1:] - 1
        have = self.bounds[1:] > self.bounds[:-1]
        return np.where(have, self.values[np.maximum(last, 0)] if self.values.size else -np.inf, -np.inf)

    def first_steps(self, column: int, thresholds) -> np.ndarray:
        """First armed step with P > threshold, for each threshold (-1: none)."""
        lo, hi = self.bounds[column], self.bounds[column + 1]
        thresholds = np.asarray(thresholds, float)
        if hi == lo:
            return np.full(thresholds.shape, -1, np.int64)
        j = lo + np.searchsorted(self.values[lo:hi], thresholds, side="right")
        return np.where(j < hi, self.steps[np.minimum(j, hi - 1)], -1)


def running_maxima(signals: Sequence[np.ndarray], dt: float, windows, arm_steps: Sequence[int], *,
                   max_window: float | None = None, progress: Progress = None) -> RunningMaxima:
    """Recompute P (40) of every signal with every window in one TrailingRMS batch and keep the
    records of its running maximum from each signal's arm step to its end."""
    windows = np.asarray(windows, float)
    W = windows.size
    lengths = np.repeat([len(s) for s in signals], W)
    arm = np.repeat(np.asarray(arm_steps, np.int64), W)
    best = np.full(lengths.size, -np.inf)
    ks, cs, vs = [], [], []
    for k, P in _stream(signals, dt, windows, max_window, progress):
        new = (P > best) & (arm <= k) & (k < lengths)
        if new.any():
            c = np.flatnonzero(new)
            best[c] = P[c]
            ks.append(np.full(c.size, k))
            cs.append(c)
            vs.append(P[c])
    if not ks:
        return RunningMaxima(np.empty(0, np.int64), np.empty(0), np.zeros(lengths.size + 1, np.int64))
    ks, cs, vs = np.concatenate(ks), np.concatenate(cs), np.concatenate(vs)
    order = np.argsort(cs, kind="stable")                         # by column, steps kept in order
    bounds = np.searchsorted(cs[order], np.arange(lengths.size + 1))
    return RunningMaxima(ks[order], vs[order], bounds)


def evaluation_series(signals: Sequence[np.ndarray], dt: float, window: float,
                      max_window: float | None = None) -> list[np.ndarray]:
    """P(t) of (40) for each signal with one window (for plots)."""
    K = max(len(s) for s in signals)
    out = np.empty((K, len(signals)))
    for k, P in _stream(signals, dt, np.array([float(window)]), max_window, None):
        out[k] = P
    return [out[:len(s), i] for i, s in enumerate(signals)]
