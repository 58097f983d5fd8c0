"""Gaussian radial-basis-function networks (Lemma 2.4).

Network i (i = 1..n) takes (x_1, ..., x_i); the fault network psi of (48) takes (x_1, ..., x_n).
Every network uses the same centres per input, (c_m, ..., c_m), m = 1..r, and its own denominator w:
phi_im(x) = exp(-sum_{j<=i} (x_j - c_m)^2 / w_i).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, error_model="numpy")
def gaussian_basis(x, centers, widths, out):
    """out (n+1, r): rows phi_1..phi_n, psi at x (n,); widths (n+1,) = (w_1..w_n, w_psi)."""
    n, r = x.size, centers.size
    d2 = out[n]                              # sum over j <= i of (x_j - c_m)^2, psi's row until the end
    d2[:] = 0.0
    for i in range(n):
        for m in range(r):                   # independent across m, so the loop vectorizes
            d = x[i] - centers[m]
            d2[m] += d * d
            out[i, m] = np.exp(-d2[m] / widths[i])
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
