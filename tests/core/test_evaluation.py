"""The evaluation function (40) as a trailing window, against a brute-force integral; the decision logic."""

from __future__ import annotations

import numpy as np
import pytest

from ftc_core.scheme.evaluation import LatchedDetector, TrailingRMS


def brute_force_P(e: np.ndarray, k: int, dt: float, window: float) -> float:
    """sqrt((1/T) * trapezoid integral of e^2 over [t_k - T, t_k]), over the samples so far before T."""
    segments = int(round(window / dt))
    first = max(0, k - segments)
    if k == 0:
        return abs(e[0])
    part = e[first:k + 1] ** 2
    return float(np.sqrt(np.sum(0.5 * dt * (part[1:] + part[:-1])) / ((k - first) * dt)))


def test_trailing_window_matches_brute_force_through_several_ring_turns():
    dt, window = 1e-3, 0.05
    rng = np.random.default_rng(0)
    e = rng.normal(size=700) * np.linspace(0.1, 3.0, 700)
    rms = TrailingRMS(dt, window, max_window=0.08)        # ring of 80 segments: wraps 8 times
    for k in range(e.size):
        P = rms.update(e[k:k + 1])[0]
        assert P == pytest.approx(brute_force_P(e, k, dt, window), rel=1e-12, abs=1e-15)


def test_window_change_at_run_time_uses_the_kept_history():
    dt = 1e-2
    rng = np.random.default_rng(1)
    e = rng.normal(size=400)
    rms = TrailingRMS(dt, 0.5, max_window=2.0)
    for k in range(e.size):
        if k == 150:
            rms.set_window(1.7)            # longer: the older samples come back into the window
        if k == 300:
            rms.set_window(0.2)
        window = 0.5 if k < 150 else (1.7 if k < 300 else 0.2)
        assert rms.update(e[k:k + 1])[0] == pytest.approx(brute_force_P(e, k, dt, window), rel=1e-12)
    with pytest.raises(ValueError, match="max_window"):
        rms.set_window(2.5)


def test_batch_of_windows():
    dt = 1e-2
    rng = np.random.default_rng(2)
    e = rng.normal(size=(300, 3))
    windows = np.array([0.1, 0.5, 1.0])
    rms = TrailingRMS(dt, windows, max_window=1.0, batch=3)
    for k in range(300):
        P = rms.update(e[k])
        for b in range(3):
            assert P[b] == pytest.approx(brute_force_P(e[:, b], k, dt, windows[b]), rel=1e-12)


def test_constant_residual_gives_its_magnitude():
    rms = TrailingRMS(1e-3, 1.0, 1.0)
    for _ in range(3000):
        P = rms.update(np.array([-0.25]))
    assert P[0] == pytest.approx(0.25, rel=1e-12)


def test_detector_arms_and_latches():
    det = LatchedDetector(threshold=1.0, arm_time=5.0)
    assert not det.update(4.0, np.array([10.0]))[0]          # not armed yet
    assert not det.update(5.0, np.array([1.0]))[0]           # P = P_th is fault-free
    assert det.update(5.5, np.array([1.5]))[0]
    assert det.update(6.0, np.array([0.1]))[0]               # latched
    assert det.detection_time[0] == 5.5
