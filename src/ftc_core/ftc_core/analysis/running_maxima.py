"""P of the detector (40) over many signals and windows in one TrailingRMS batch, and the records of
its running maximum after arming: the first step with P > P_th is the first record above P_th, so the
detection time for any threshold is a search in them."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
from numba import njit, prange

from ftc_core.scheme.evaluation import TrailingRMS, WindowState, trailing_rms_update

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


@njit(cache=True, error_model="numpy", parallel=True)
def _records(flat, starts, lengths, signal, segments, arm, capacity, dt, offsets, steps, values):
    """Per column c (signal[c] with segments[c]): P of (40) by the diagnoser's own update, and the
    records of its running maximum from arm[c] on. With offsets empty, only their number (returned);
    else they are written at offsets[c] into steps and values."""
    C = signal.size
    counts = np.zeros(C, np.int64)
    write = offsets.size > 0
    for c in prange(C):
        seg = np.array([segments[c]])
        window = WindowState(seg, np.zeros((1, capacity)), np.zeros(1), np.zeros(1))
        first = starts[signal[c]]
        best = -np.inf
        n = 0
        for k in range(lengths[signal[c]]):
            P = trailing_rms_update(0, flat[first + k], k, dt, window)
            if k >= arm[c] and P > best:
                best = P
                if write:
                    steps[offsets[c] + n] = k
                    values[offsets[c] + n] = P
                n += 1
        counts[c] = n
    return counts


def running_maxima(signals: Sequence[np.ndarray], dt: float, windows, arm_steps: Sequence[int], *,
                   max_window: float | None = None, progress: Progress = None) -> RunningMaxima:
    """Recompute P (40) of every signal with every window and keep the records of its running maximum
    from each signal's arm step to its end: compiled, the columns in parallel, in two passes (count,
    then write), in blocks of signals between progress reports."""
    windows = np.asarray(windows, float)
    W, S = windows.size, len(signals)
    capacity = int(round(max(float(windows.max()), max_window or 0.0) / dt))     # as the node's ring
    segments = np.rint(windows / dt).astype(np.int64)
    if (segments < 1).any():
        raise ValueError(f"window must be between dt and max_window ({capacity * dt:g} s)")
    lengths = np.array([len(s) for s in signals], np.int64)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    flat = np.concatenate([np.asarray(s, float) for s in signals]) if S else np.empty(0)
    arm = np.asarray(arm_steps, np.int64)
    block = max(1, 256 // W)
    parts = []
    for lo in range(0, S, block):
        signal = np.repeat(np.arange(lo, min(lo + block, S)), W)
        args = (flat, starts, lengths, signal, np.tile(segments, signal.size // W), np.repeat(arm[signal[::W]], W),
                capacity, float(dt))
        counts = _records(*args, np.empty(0, np.int64), np.empty(0, np.int64), np.empty(0))
        offsets = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
        steps, values = np.empty(counts.sum(), np.int64), np.empty(counts.sum())
        _records(*args, offsets, steps, values)
        parts.append((counts, steps, values))
        if progress is not None:
            progress(min(lo + block, S), S)
    counts = np.concatenate([p[0] for p in parts]) if parts else np.zeros(0, np.int64)
    bounds = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    if not parts:
        return RunningMaxima(np.empty(0, np.int64), np.empty(0), bounds)
    return RunningMaxima(np.concatenate([p[1] for p in parts]), np.concatenate([p[2] for p in parts]), bounds)


def evaluation_series(signals: Sequence[np.ndarray], dt: float, window: float,
                      max_window: float | None = None) -> list[np.ndarray]:
    """P(t) of (40) for each signal with one window (for plots)."""
    K = max(len(s) for s in signals)
    out = np.empty((K, len(signals)))
    for k, P in _stream(signals, dt, np.array([float(window)]), max_window, None):
        out[k] = P
    return [out[:len(s), i] for i, s in enumerate(signals)]
