"""Gaussian radial-basis-function networks (Lemma 2.4).

Network i (i = 1..n) takes (x_1, ..., x_i); the fault network psi of (48) takes (x_1, ..., x_n).
Every network uses the same centres per input, (c_m, ..., c_m), m = 1..r, and its own denominator w:
phi_im(x) = exp(-sum_{j<=i} (x_j - c_m)^2 / w_i).
"""

from __future__ import annotations

import numpy as np


class GaussianNetworks:
    """The n function networks phi_1..phi_n and the fault network psi, evaluated together."""

    def __init__(self, centers, widths, fault_width: float):
        self.centers = np.asarray(centers, float)                   # (r,)
        self.n = len(widths)
        self.r = self.centers.size
        self.widths = np.append(np.asarray(widths, float), fault_width)[:, None]   # (n+1, 1)
        # Row i of the output uses the squared distance summed over inputs 1..i+1; psi (last row) over all n.
        self._rows = np.append(np.arange(self.n), self.n - 1)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Basis vectors for x of shape (B, n): (B, n+1, r), rows phi_1..phi_n, psi."""
        d2 = np.cumsum((x[:, :, None] - self.centers) ** 2, axis=1)   # (B, n, r): sum over j <= i
        return np.exp(-d2[:, self._rows] / self.widths)
