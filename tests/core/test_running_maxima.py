"""The compiled running maxima of P (40) against the diagnoser's TrailingRMS streamed step by step."""

from __future__ import annotations

import numpy as np

from ftc_core.analysis.running_maxima import evaluation_series, running_maxima


def reference_records(p: np.ndarray, arm: int) -> tuple[list[int], list[float]]:
    steps, values, best = [], [], -np.inf
    for k in range(arm, p.size):
        if p[k] > best:
            best = p[k]
            steps.append(k)
            values.append(p[k])
    return steps, values


def test_records_equal_the_streamed_evaluation_bit_for_bit():
    rng = np.random.default_rng(1)
    signals = [np.cumsum(rng.normal(size=n)) * 0.01 for n in (3000, 2500, 3000, 100)]
    arms, windows = [500, 0, 2600, 10], [0.01, 0.25, 1.0]
    seen = []
    m = running_maxima(signals, 1e-3, windows, arms, max_window=2.0, progress=lambda d, t: seen.append((d, t)))
    assert seen[-1] == (4, 4)
    for w, window in enumerate(windows):
        P = evaluation_series(signals, 1e-3, window, max_window=2.0)
        for i, (p, arm) in enumerate(zip(P, arms)):
            c = i * len(windows) + w
            steps, values = reference_records(p, arm)
            lo, hi = m.bounds[c], m.bounds[c + 1]
            assert m.steps[lo:hi].tolist() == steps and m.values[lo:hi].tolist() == values
            assert m.sup()[c] == (values[-1] if values else -np.inf)
