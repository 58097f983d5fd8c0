"""A common Lyapunov matrix for a set of matrices (Lemma 2.3, (4)): P > 0 with A_c^T P + P A_c < 0 on
every A_c (the corners of the theta box, see :mod:`ftc_core.scheme.design`), with ||P|| made small
under the normalisation A_c^T P + P A_c <= -I. Pure numpy/scipy, no ROS."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import scipy.linalg
import scipy.optimize


def _lyap_M(As: np.ndarray, P: np.ndarray) -> np.ndarray:
    """-(A_c^T P + P A_c) for every corner (stacked)."""
    AtP = np.swapaxes(As, 1, 2) @ P
    return -(AtP + np.swapaxes(AtP, 1, 2))


def lyapunov_margin(As, P) -> float:
    """min over corners of lambda_min(-(A_c^T P + P A_c)); > 0 means P certifies all corners."""
    return float(np.linalg.eigvalsh(_lyap_M(np.asarray(As), P)).min())


def _softmin_M(As, P, beta):
    """Smooth concave under-estimate of lyapunov_margin and its gradient in P.
    softmin = -log(sum exp(-beta*lam))/beta, lam over all eigenvalues of all corners."""
    lam, V = np.linalg.eigh(_lyap_M(As, P))
    lo = lam.min()
    w = np.exp(-beta * (lam - lo))
    z = w.sum()
    G = np.einsum("kij,kj,klj->kil", V, w / z, V)  # d softmin / d M_c
    grad = -(As @ G + G @ np.swapaxes(As, 1, 2)).sum(axis=0)
    return lo - math.log(z) / beta, grad


def _softmax_eig(P, beta):
    """Smooth convex over-estimate of lambda_max(P) and its gradient."""
    lam, V = np.linalg.eigh(P)
    hi = lam.max()
    w = np.exp(beta * (lam - hi))
    z = w.sum()
    return hi + math.log(z) / beta, (V * (w / z)) @ V.T


def _dinkelbach(As, P, beta, q):
    """Smoothed t(P) - q lambda_max(P) (concave) and its gradient."""
    t, gt = _softmin_M(As, P, beta)
    s, gs = _softmax_eig(P, beta)
    return t - q * s, gt - q * gs


def _trace_free_basis(m: int) -> np.ndarray:
    """Orthonormal (Frobenius) basis of the symmetric trace-zero m x m matrices."""
    mats = []
    for i in range(m):
        for j in range(i, m):
            E = np.zeros((m, m))
            E[i, j] = E[j, i] = 1.0 if i == j else 1.0 / math.sqrt(2.0)
            mats.append(E.ravel())
    X = np.array(mats)
    u = np.eye(m).ravel() / math.sqrt(m)
    X = X - np.outer(X @ u, u)
    _, _, Vt = np.linalg.svd(X)
    return Vt[: len(mats) - 1].reshape(-1, m, m)


def _maximise_on_trace_one(obj, P0, basis, maxiter=300):
    """Maximise a smooth concave obj(P) -> (value, grad) over {P : trace P = trace P0}."""
    def f(p):
        v, g = obj(P0 + np.tensordot(p, basis, 1))
        return -v, -np.tensordot(basis, g, ((1, 2), (0, 1)))

    res = scipy.optimize.minimize(f, np.zeros(len(basis)), jac=True, method="BFGS",
                                  options=dict(maxiter=maxiter, gtol=1e-10))
    return P0 + np.tensordot(res.x, basis, 1)


def _beta_schedule(As, P):
    scale = float(np.abs(np.linalg.eigvalsh(_lyap_M(As, P))).max()) or 1.0
    return [10.0 ** k / scale for k in (1, 2, 3, 4)]


def _lp_outer_bound(As, P_seed, iters=100):
    """Kelley cutting planes on  max t  s.t.  v^T M_c(P) v >= t (cuts),  trace P = 1.

    Any P > 0 with trace 1 has diag in [0, 1] and |P_ij| <= 1/2, so with these bounds every LP
    optimum is an upper bound on the best margin of a positive-definite P: a negative optimum
    proves that no common P exists. Returns (upper_bound, feasible P or None)."""
    m = As.shape[1]
    iu = np.triu_indices(m)
    wgt = np.where(iu[0] == iu[1], 1.0, 2.0)  # <F, P> = sum wgt * F[iu] * P[iu]
    bounds = [(0.0, 1.0) if i == j else (-0.5, 0.5) for i, j in zip(*iu)] + [(None, None)]
    c = np.zeros(len(wgt) + 1)
    c[-1] = -1.0
    a_eq = np.append(np.where(iu[0] == iu[1], 1.0, 0.0), 0.0)[None]
    cuts: list[np.ndarray] = []

    def add_cuts(P, t_lp):
        lam, V = np.linalg.eigh(_lyap_M(As, P))
        for A, lk, Vk in zip(As, lam, V):
            for j in np.flatnonzero(lk < t_lp)[:2]:  # v^T M v = <-(A vv^T + vv^T A^T), P>
                vv = np.outer(Vk[:, j], Vk[:, j])
                cuts.append(np.append(wgt * (A @ vv + vv @ A.T)[iu], 1.0))
        return lam.min()

    add_cuts(P_seed, np.inf)
    ub = np.inf
    for _ in range(iters):
        res = scipy.optimize.linprog(c, A_ub=np.array(cuts), b_ub=np.zeros(len(cuts)), A_eq=a_eq,
                                     b_eq=[1.0], bounds=bounds, method="highs")
        if res.status != 0:
            break
        ub = -res.fun
        P = np.zeros((m, m))
        P[iu] = res.x[:-1]
        P = P + np.triu(P, 1).T
        if ub < 0:
            return ub, None
        if add_cuts(P, ub - 1e-9 * max(1.0, abs(ub))) > 0:
            return ub, P
    return ub, None


def _minimise_norm(As, P, basis):
    """Step 4 of :func:`common_lyapunov`: from a verified P, maximise t(P) / lambda_max(P) (Dinkelbach
    iterations), then scale P so that A_c^T P + P A_c < -I on every corner: ||P|| as small as found."""
    def ratio(X):
        tx = lyapunov_margin(As, X)
        return tx / np.linalg.eigvalsh(X).max() if tx > 0 else -np.inf

    q = ratio(P)
    for _ in range(8):
        cand = P
        for beta in _beta_schedule(As, P)[1:]:
            cand = _maximise_on_trace_one(lambda X, b=beta: _dinkelbach(As, X, b, q), cand, basis)
        qc = ratio(cand)
        if not qc > q * (1 + 1e-7):
            break
        P, q = cand, qc
    return P / (lyapunov_margin(As, P) * (1.0 - 1e-9))  # now A_c^T P + P A_c < -I on every corner


def common_lyapunov(As) -> dict[str, Any]:
    """Search for P > 0 with A_c^T P + P A_c < 0 on all corners A_c, then minimise ||P|| under
    the normalisation A_c^T P + P A_c <= -I (lambda_0 = 1 in (4), as (34) uses it).

    1. P from the Lyapunov equation of the centre (mean) matrix, checked on every corner;
    2. if that fails: maximise the margin t(P) = min_c lambda_min(-(A_c^T P + P A_c)) over
       trace(P) = 1 (a convex problem; solved on a log-sum-exp smoothing, beta increased in 4 stages,
       BFGS), and verify the result with the exact eigenvalues;
    3. if that fails too: Kelley cutting planes (LP), which either find a P or prove that none
       exists (LP upper bound on the margin < 0), within 100 LPs;
    4. with a feasible P: minimise lambda_max(P) / t(P) (Dinkelbach iterations on the smoothed
       concave problems t(P) - q lambda_max(P) over trace(P) = 1). Any verified P gives a valid
       ||P||; step 4 only makes it as small as it can (an upper bound on the minimum).
    Returns dict(P, P_norm, margin, method, found, infeasible, margin_upper_bound).
    """
    As = np.asarray(As, float)
    m = As.shape[1]
    basis = _trace_free_basis(m)
    try:
        P = scipy.linalg.solve_continuous_lyapunov(As.mean(axis=0).T, -np.eye(m))
        P = 0.5 * (P + P.T) / np.trace(P)
    except (np.linalg.LinAlgError, ValueError):
        P = np.eye(m) / m
    if not np.all(np.isfinite(P)):
        P = np.eye(m) / m
    t = lyapunov_margin(As, P)
    out = dict(P=None, P_norm=None, found=False, infeasible=False, margin_upper_bound=None,
               method="Lyapunov P of the centre matrix, verified on all corners")
    if t <= 0:
        for beta in _beta_schedule(As, P):
            P = _maximise_on_trace_one(lambda X, b=beta: _softmin_M(As, X, b), P, basis)
        t = lyapunov_margin(As, P)
        out["method"] = ("centre Lyapunov P fails on a corner; max-margin LMI over trace P = 1 "
                         "(smoothed, BFGS), verified exactly")
    if t <= 0:
        ub, P_lp = _lp_outer_bound(As, P)
        out["margin_upper_bound"] = ub
        if P_lp is not None:
            P, t = P_lp, lyapunov_margin(As, P_lp)
            out["method"] += "; cutting-plane LP found P"
        elif ub < 0:
            out["infeasible"] = True
            out["method"] += f"; cutting-plane LP proves no P exists (margin <= {ub:.3g} < 0)"
        else:
            out["method"] += f"; cutting-plane LP undecided (margin <= {ub:.3g})"
    out["margin"] = t  # at trace(P) = 1, before the norm minimisation
    if not (t > 0 and np.linalg.eigvalsh(P).min() > 0):
        return out

    P = _minimise_norm(As, P, basis)
    out.update(P=P, P_norm=float(np.linalg.norm(P, 2)), found=True,
               method=out["method"] + "; ||P|| minimised under A_c^T P + P A_c <= -I")
    return out
