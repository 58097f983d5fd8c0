"""Tests of ftc_core.scheme.design: the design-condition check (Lemma 2.3, (6), (18), (34)-(38), gains)."""
import json
import math

import numpy as np
import pytest

from ftc_core.scheme.design import (
    check_design,
    observer_matrix,
    rbf_norm_bound,
    theta_corners,
)
from ftc_core.scheme.lyapunov import common_lyapunov

PAPER = dict(order=3, l=5, kappa=[5, 8, 10, 15], gamma0=1, theta_amplitude=[0.1, 0.1, 0.05],
             theta_max=1.1, lambda_1=[2 / 3] * 3, lambda_2=[3] * 3, lambda_3=[1] * 4,
             lambda_4=[3] * 4, dsc_lambda=[0.8, 0.5, 0.001], rho=[5, 6, 3, 2],
             rbf_centers=[5 - m for m in range(1, 11)], rbf_width=[0.1] * 3)
PRACTICAL = dict(PAPER, l=1, kappa=[16.7, 4.9, 2.8, 0.15], rho=[1.05, 0.4, 55, 0.1],
                 dsc_lambda=[0.25, 0.15, 0.075], lambda_3=[0.5] * 4, lambda_4=[10] * 4,
                 lambda_1=[1.5] * 3)
SMALL = dict(order=2, l=1, gamma0=1, theta_max=1.5, lambda_1=[1.5] * 2, lambda_2=[1] * 2,
             lambda_3=[1] * 3, lambda_4=[3] * 3, dsc_lambda=[0.1] * 2, rho=[1] * 3,
             rbf_centers=[0, 1], rbf_width=[1, 1])


def corner_matrices(kappa, a):
    return np.array([observer_matrix(kappa, th) for th in theta_corners(a)])


def assert_normalised(P, As, tol=1e-9):
    """A_c^T P + P A_c <= -I on every corner, and P > 0."""
    assert np.linalg.eigvalsh(P).min() > 0
    for A in As:
        assert np.linalg.eigvalsh(A.T @ P + P @ A + np.eye(len(P))).max() <= tol


def test_observer_matrix_structure():
    A = observer_matrix([5, 8, 10, 15], [1.1, 1.0, 0.9])
    expected = np.array([[-5, 1, 0, 0], [-8.8, 0, 1, 0], [-10, 0, 0, 1], [-13.5, 0, 0, 0]])
    np.testing.assert_allclose(A, expected)
    assert len(theta_corners([0.1, 0.2, 0.3])) == 8


def test_known_eigenvalues_2x2_and_3x3():
    # n = 1: s^2 + 3 s + 2 = (s+1)(s+2); l = 2 doubles the roots
    r = check_design(**dict(SMALL, order=1, kappa=[3, 2], theta_amplitude=[0.0], lambda_1=[1.5],
                            lambda_2=[1], lambda_3=[1, 1], lambda_4=[3, 3], dsc_lambda=[0.1],
                            rho=[1, 1], rbf_width=[1], l=2))
    np.testing.assert_allclose(np.sort(r.eig_nominal.real), [-4, -2], atol=1e-12)
    # n = 2: s^3 + 6 s^2 + 11 s + 6 = (s+1)(s+2)(s+3)
    r = check_design(**dict(SMALL, kappa=[6, 11, 6], theta_amplitude=[0.0, 0.0]))
    np.testing.assert_allclose(np.sort(r.eig_nominal.real), [-3, -2, -1], atol=1e-9)
    assert r.condition("observer_hurwitz").holds is True
    assert r.condition("lemma_2_3").holds is True  # a single matrix: the Lyapunov equation works
    assert_normalised(r.P, corner_matrices([6, 11, 6], [0.0, 0.0]))


def test_corner_not_hurwitz_fails_lemma():
    # s^3 + k0 s^2 + k1 th1 s + k2 th2 is Hurwitz iff k0 k1 th1 > k2 th2: 1 > 0.9 at theta = 1,
    # but 0.8 < 1.08 at the corner (0.8, 1.2)
    r = check_design(**dict(SMALL, kappa=[1, 1, 0.9], theta_amplitude=[0.2, 0.2]))
    assert np.all(r.eig_nominal.real < 0)
    hur, lem = r.condition("observer_hurwitz"), r.condition("lemma_2_3")
    assert hur.holds is False and "no common Lyapunov matrix" in hur.detail
    assert lem.holds is False and "not Hurwitz" in lem.detail
    assert r.P is None and r.condition("gamma0").holds is None
    assert not r.ok


def test_all_corners_hurwitz_but_no_common_P():
    # every corner is Hurwitz, yet the LP cutting-plane bound proves that no common P exists
    r = check_design(**dict(SMALL, kappa=[0.76, 5.282, 0.724], theta_amplitude=[0.556, 0.63],
                            theta_max=1.7))
    assert r.condition("observer_hurwitz").holds is True
    lem = r.condition("lemma_2_3")
    assert lem.holds is False and "no common P exists" in lem.detail
    assert r.P is None


def test_lyapunov_normalisation_on_all_corners():
    kappa, a = [16.7, 4.9, 2.8, 0.15], [0.1, 0.1, 0.05]
    As = corner_matrices(kappa, a)
    res = common_lyapunov(As)
    assert res["found"]
    assert_normalised(res["P"], As)
    assert res["P_norm"] == pytest.approx(np.linalg.norm(res["P"], 2))
    # the affine dependence on theta: the inequality also holds inside the box
    rng = np.random.default_rng(1)
    for _ in range(50):
        th = 1 + np.array(a) * rng.uniform(-1, 1, 3)
        A = observer_matrix(kappa, th)
        assert np.linalg.eigvalsh(A.T @ res["P"] + res["P"] @ A).max() < -1 + 1e-9


def test_minimal_norm_hand_checked():
    # A = -2 I: A^T P + P A = -4 P <= -I  <=>  P >= I/4, so min ||P|| = 1/4
    res = common_lyapunov(np.array([-2.0 * np.eye(2)]))
    assert res["P_norm"] == pytest.approx(0.25, rel=1e-3)
    # diag(-1, -3) and diag(-3, -1): the (1,1) entry of the first needs p11 >= 1/2, and
    # P = I/2 works for both, so min ||P|| = 1/2
    As = np.array([np.diag([-1.0, -3.0]), np.diag([-3.0, -1.0])])
    res = common_lyapunov(As)
    assert_normalised(res["P"], As)
    assert res["P_norm"] == pytest.approx(0.5, rel=1e-3)
    # a single matrix: P >= P_lyap for every Q >= I, so the Lyapunov-equation solution is minimal
    A = observer_matrix([3, 2], [1.0])
    K = np.kron(np.eye(2), A.T) + np.kron(A.T, np.eye(2))  # vec(A^T P + P A) = K vec(P)
    P_lyap = np.linalg.solve(K, -np.eye(2).ravel()).reshape(2, 2)
    res = common_lyapunov(A[None])
    assert res["P_norm"] == pytest.approx(np.linalg.norm(P_lyap, 2), rel=1e-6)


def test_rbf_norm_bound():
    assert rbf_norm_bound([0.0], 0.5, 3) == pytest.approx(1.0)
    # two centres, wide Gaussians: the maximum is midway, ||phi||^2 = 2 exp(-2 * 0.25 / 10)
    assert rbf_norm_bound([0.0, 1.0], 10.0, 1) == pytest.approx(math.sqrt(2 * math.exp(-0.05)))
    # dimension 2: the sup over R^2 lies on the diagonal (Hoelder); no random point beats it
    c, w = np.array([0.0, 0.7, 2.0]), 1.3
    bound = rbf_norm_bound(c, w, 2)
    x = np.random.default_rng(0).uniform(-1, 3, (20000, 2))
    norms = np.sqrt((np.exp(-((x[:, None, :] - c[None, :, None]) ** 2).sum(-1) / w) ** 2).sum(-1))
    assert norms.max() <= bound + 1e-12
    assert norms.max() > bound - 1e-2


def test_paper_preset_flagged():
    r = check_design(**PAPER)
    lead = r.eig_nominal[np.argmax(r.eig_nominal.real)]
    assert lead.real == pytest.approx(0.502, abs=1e-3) and abs(lead.imag) == pytest.approx(7.378, abs=1e-3)
    # the +0.54 +- 7.27j of docs/presets.md is the linear part l*A + B (the -e0/gamma0 filter term included)
    lead = r.eig_error_nominal[np.argmax(r.eig_error_nominal.real)]
    assert lead.real == pytest.approx(0.543, abs=1e-3) and abs(lead.imag) == pytest.approx(7.274, abs=1e-3)
    expect = {"observer_hurwitz": False, "lemma_2_3": False, "gamma0": None, "lambda_1": False,
              "lambda_3_4": True, "dsc_lambda": False, "ineq_37": False, "theta_max": True,
              "gains": False}
    assert {c.key: c.holds for c in r.conditions} == expect
    assert r.condition("dsc_lambda").value == pytest.approx(0.0, abs=1e-12)  # 1/0.8 = 5/4 exactly
    assert r.largest_gain == pytest.approx(5 ** 8 * 15 ** 2 * 1.1 ** 2 + 2 + 1, rel=1e-12)
    assert r.largest_gain == pytest.approx(1.063e8, rel=1e-3)
    assert r.explicit_step_estimate == pytest.approx(2.785 / r.largest_gain)
    assert r.explicit_step_estimate < 3e-8
    assert r.gains[0] == pytest.approx(105 / 4 + 5)  # (21)
    assert not r.ok
    assert {c.key for c in r.failures} == {k for k, v in expect.items() if v is False}


def test_practical_preset_pattern():
    r = check_design(**PRACTICAL)
    expect = {"observer_hurwitz": True, "lemma_2_3": True, "gamma0": True, "lambda_1": True,
              "lambda_3_4": True, "dsc_lambda": True, "ineq_37": False, "theta_max": True,
              "gains": True}
    assert {c.key: c.holds for c in r.conditions} == expect
    assert_normalised(r.P, corner_matrices(PRACTICAL["kappa"], PRACTICAL["theta_amplitude"]))
    assert r.P_norm == pytest.approx(640, rel=0.02)
    assert r.phibar == pytest.approx(1.0, abs=1e-6)
    assert r.a1 == pytest.approx(2.0) and r.a2 == pytest.approx(0.4)
    assert r.lhs_37 < 0 and r.extra["ineq_37_without_P"] == pytest.approx(-41.875, rel=1e-6)
    assert [c.key for c in r.failures] == ["ineq_37"]


def test_ineq_37_can_hold():
    # high gain l, small lambda_2 and lambda_3, large lambda_1 and lambda_4: Phi_2 > 0
    r = check_design(order=1, l=100, kappa=[2, 1], gamma0=1, theta_amplitude=[0.0], theta_max=1,
                     lambda_1=[100], lambda_2=[0.01], lambda_3=[0.1, 0.1], lambda_4=[1000, 1000],
                     dsc_lambda=[0.1], rho=[1, 1], rbf_centers=[0.0], rbf_width=[1.0])
    c = r.condition("ineq_37")
    assert c.holds is True and c.value == pytest.approx(r.lhs_37) and r.lhs_37 > 0
    assert r.condition("gains").holds is False  # ... at the price of a 1e8 gain


def test_to_dict_json_safe_and_format():
    for preset in (PAPER, PRACTICAL):
        r = check_design(**preset)
        d = r.to_dict()
        text = json.dumps(d, allow_nan=False)
        assert json.loads(text)["ok"] is False
        assert len(d["conditions"]) == 9
        assert all(len(z) == 2 for z in d["eig_nominal"])  # complex numbers as [re, im]
        lines = r.format().splitlines()
        assert len(lines) == 1 + len(r.conditions)
        for line, c in zip(lines[1:], r.conditions):
            assert line.startswith(c.status) and c.key in line


def test_bad_lengths_rejected():
    with pytest.raises(ValueError):
        check_design(**dict(PAPER, kappa=[5, 8, 10]))
    with pytest.raises(ValueError):
        check_design(**dict(PAPER, theta_amplitude=[0.1, 1.2, 0.0]))
