"""The Gaussian basis (Lemma 2.4) with uniformly spaced centres (4 exp per row by a recurrence) against
the direct formula, and with other centres (the direct formula itself)."""

from __future__ import annotations

import numpy as np

from ftc_core.scheme.rbf import gaussian_basis


def direct(x, centers, widths):
    d2 = np.cumsum((x[:, None] - centers[None, :]) ** 2, axis=0)             # rows: inputs 1..i
    return np.vstack([np.exp(-d2 / widths[:-1, None]), np.exp(-d2[-1] / widths[-1])])


def test_uniform_centres_match_the_formula_to_an_ulp_of_one():
    rng = np.random.default_rng(4)
    centers = np.arange(4.0, -6.0, -1.0)                                      # the presets' 4, 3, ..., -5
    widths = np.array([0.1, 0.1, 0.1, 3.0])
    out = np.empty((4, centers.size))
    for _ in range(2000):
        x = rng.normal(size=3) * rng.choice([0.1, 1.0, 3.0, 10.0])
        gaussian_basis(x, centers, widths, out)
        np.testing.assert_allclose(out, direct(x, centers, widths), rtol=1e-12, atol=3e-16)
    x = np.array([np.nan, 0.0, 0.0])
    gaussian_basis(x, centers, widths, out)
    assert np.isnan(out).all()                                                # divergence shows, not zeros


def test_other_centres_use_the_formula():
    centers = np.array([-1.0, 0.1, 0.5, 2.0])
    widths = np.array([0.4, 0.7, 1.5])
    out = np.empty((3, centers.size))
    x = np.array([0.3, -0.2])
    gaussian_basis(x, centers, widths, out)
    np.testing.assert_array_equal(out, direct(x, centers, widths))
