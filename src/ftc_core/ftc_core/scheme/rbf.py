"""Gaussian radial-basis-function networks (Lemma 2.4).

Network i (i = 1..n) takes (x_1, ..., x_i); the fault network psi of (48) takes (x_1, ..., x_n).
Every network uses the same centres per input, (c_m, ..., c_m), m = 1..r, and its own denominator w:
phi_im(x) = exp(-sum_{j<=i} (x_j - c_m)^2 / w_i).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, error_model="numpy")
def _uniform_step(centers):
    """The spacing of centres c_m = c_0 + m h exactly (0.0: not so spaced, or fewer than 3)."""
    r = centers.size
    if r < 3:
        return 0.0
    h = centers[1] - centers[0]
    for m in range(2, r):
        if centers[m] != centers[0] + m * h:
            return 0.0
    return h


@njit(cache=True, error_model="numpy")
def _gaussian_row(d2, width, inputs, step, out):
    """out[m] = exp(-d2[m] / width) for centres `step` apart, with 4 exp instead of r: d2 is quadratic in m
    with second difference 2 inputs step^2, so from the nearest centre on each side the ratio of
    neighbours changes by the constant factor exp(-2 inputs step^2 / width); the values only fall
    away from the nearest centre (no overflow). d2 and out may be the same array."""
    r = d2.size
    top = 0
    for m in range(1, r):
        if d2[m] < d2[top]:
            top = m
    peak = np.exp(-d2[top] / width)
    factor = np.exp(-2.0 * inputs * step * step / width)
    up = np.exp(-(d2[top + 1] - d2[top]) / width) if top + 1 < r else 0.0
    down = np.exp(-(d2[top - 1] - d2[top]) / width) if top > 0 else 0.0
    out[top] = peak
    v = peak
    for m in range(top + 1, r):
        v *= up
        out[m] = v
        up *= factor
    v = peak
    for m in range(top - 1, -1, -1):
        v *= down
        out[m] = v
        down *= factor


@njit(cache=True, error_model="numpy")
def gaussian_basis(x, centers, widths, out):
    """out (n+1, r): rows phi_1..phi_n, psi at x (n,); widths (n+1,) = (w_1..w_n, w_psi)."""
    n, r = x.size, centers.size
    d2 = out[n]                              # sum over j <= i of (x_j - c_m)^2, psi's row until the end
    d2[:] = 0.0
    step = _uniform_step(centers)
    for i in range(n):
        for m in range(r):
            d = x[i] - centers[m]
            d2[m] += d * d
        if step != 0.0:
            _gaussian_row(d2, widths[i], i + 1, step, out[i])
        else:
            for m in range(r):
                out[i, m] = np.exp(-d2[m] / widths[i])
    if step != 0.0:
        _gaussian_row(d2, widths[n], n, step, out[n])
    else:
        for m in range(r):
            out[n, m] = np.exp(-d2[m] / widths[n])


class GaussianNetworks:
    """The n function networks phi_1..phi_n and the fault network psi, evaluated together."""

    def __init__(self, centers, widths, fault_width: float):
        self.centers = np.asarray(centers, float)                   # (r,)
        self.n = len(widths)
        self.r = self.centers.size
        self.widths = np.append(np.asarray(widths, float), fault_width)   # (n+1,)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Basis vectors for x of shape (B, n): (B, n+1, r), rows phi_1..phi_n, psi."""
        x = np.asarray(x, float)
        out = np.empty((x.shape[0], self.n + 1, self.r))
        for b in range(x.shape[0]):
            gaussian_basis(x[b], self.centers, self.widths, out[b])
        return out
