"""Design-condition check for the fault-free observer/controller (paper Sec. 3.1-3.3).

`check_design(...)` evaluates, before any simulation, the conditions the paper's proof
(Lemma 2.3, (6), (18), (34)-(38)) and its controller (21), (25), (30) rely on, and returns a
`DesignReport`. Pure numpy/scipy, no ROS.

Lemma 2.3 is tested as an LMI over the theta box: A(theta) of (14) is affine in theta, so a
common P with A_c^T P + P A_c < 0 on the 2^n corners A_c works on the whole box. A P we find is
verified exactly (eigenvalues of every corner inequality). "fails" is definite only when a corner
is not Hurwitz or a cutting-plane LP bound proves that no P exists; otherwise an unsuccessful
search is reported as "not established" (and counted as a failure, since the proof needs P).
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg
import scipy.optimize

RK4_REAL_AXIS_LIMIT = 2.785  # |h * lambda| stability limit of classical RK4 on the negative real axis


@dataclass
class Condition:
    key: str
    title: str
    holds: bool | None  # None = could not be evaluated
    value: float | None
    detail: str

    @property
    def status(self) -> str:
        return {True: "PASS", False: "FAIL", None: "n/a"}[self.holds]


@dataclass
class DesignReport:
    conditions: list[Condition]
    order: int
    corners: np.ndarray  # (2^n, n) theta at each corner of the box
    eig_nominal: np.ndarray  # eigenvalues of l*A at theta = 1
    eig_error_nominal: np.ndarray  # eigenvalues of the linear part l*A + B + C of (14), theta = 1
    eig_corners: np.ndarray  # (2^n, n+1) eigenvalues of l*A at each corner
    P: np.ndarray | None  # common Lyapunov matrix, normalised: A_c^T P + P A_c <= -I
    P_norm: float | None  # spectral norm ||P||
    lyapunov_margin: float | None  # min_c lambda_min(-(A_c^T P + P A_c)) at the P found, trace P = 1
    lyapunov_method: str
    phibar: float
    phibar_per_network: list[float]
    a1: float | None
    a2: float | None
    lhs_37: float | None
    gains: list[float]  # |coefficient of z_i| in (21), (25), (30), i = 0..n
    largest_gain: float
    explicit_step_estimate: float  # RK4 real-axis limit / largest gain [s]
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return all(c.holds for c in self.conditions if c.holds is not None)

    @property
    def failures(self) -> list[Condition]:
        return [c for c in self.conditions if c.holds is False]

    def condition(self, key: str) -> Condition:
        for c in self.conditions:
            if c.key == key:
                return c
        raise KeyError(key)

    def to_dict(self) -> dict[str, Any]:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "conditions"}
        d["conditions"] = [dict(key=c.key, title=c.title, holds=c.holds, status=c.status,
                                value=c.value, detail=c.detail) for c in self.conditions]
        d["ok"] = self.ok
        d["failures"] = [c.key for c in self.failures]
        return _json_safe(d)

    def format(self) -> str:
        nfail = len(self.failures)
        head = "design check: " + ("OK" if self.ok else f"{nfail} condition(s) FAIL")
        w = max(len(c.key) for c in self.conditions)
        lines = [head]
        for c in self.conditions:
            v = "-" if c.value is None else f"{c.value:.4g}"
            lines.append(f"{c.status:4s}  {c.key:{w}s}  {v:>11s}  {c.detail}")
        return "\n".join(lines)


def _json_safe(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, np.ndarray):
        return _json_safe(x.tolist())
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, (complex, np.complexfloating)):
        return [_json_safe(float(x.real)), _json_safe(float(x.imag))]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    return x


# ---------------------------------------------------------------- observer matrix (14)

def observer_matrix(kappa, theta) -> np.ndarray:
    """A of (14): first column -kappa_0, -kappa_i theta_i; ones on the superdiagonal."""
    kappa = np.asarray(kappa, float)
    m = kappa.size
    A = np.eye(m, k=1)
    A[:, 0] = -kappa * np.concatenate(([1.0], np.asarray(theta, float)))
    return A


def theta_corners(theta_amplitude) -> np.ndarray:
    a = np.asarray(theta_amplitude, float)
    return np.array([1.0 + a * np.array(s) for s in itertools.product((-1.0, 1.0), repeat=a.size)])


# ---------------------------------------------------------------- common Lyapunov matrix (Lemma 2.3, (4))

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

    # step 4: minimise ||P|| subject to A_c^T P + P A_c <= -I  <=> maximise t(P) / lambda_max(P)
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
    P = P / (lyapunov_margin(As, P) * (1.0 - 1e-9))  # now A_c^T P + P A_c < -I on every corner
    out.update(P=P, P_norm=float(np.linalg.norm(P, 2)), found=True,
               method=out["method"] + "; ||P|| minimised under A_c^T P + P A_c <= -I")
    return out


# ---------------------------------------------------------------- Gaussian basis bound phibar (34)

def rbf_norm_bound(centers, width: float, dim: int) -> float:
    """sup over x in R^dim of ||phi(x)||, phi_m(x) = exp(-sum_j (x_j - c_m)^2 / width).

    ||phi(x)||^2 = sum_m prod_j g_m(x_j) with g_m(s) = exp(-2 (s - c_m)^2 / width); by Hoelder's
    inequality this is <= max_j sum_m g_m(x_j)^dim, with equality on the diagonal x = (s, ..., s),
    so the sup is the 1-D maximum of sum_m exp(-2 dim (s - c_m)^2 / width) (it lies in
    [min c, max c]); found on a fine grid, then refined with a bounded scalar search.
    """
    c = np.asarray(centers, float)
    k = 2.0 * dim / width

    def f(s):
        return np.exp(-k * (np.asarray(s)[..., None] - c) ** 2).sum(-1)

    lo, hi = c.min(), c.max()
    if hi - lo == 0:
        return float(math.sqrt(f(lo)))
    h = min(0.1 / math.sqrt(k), (hi - lo) / 200.0)
    grid = np.linspace(lo, hi, int(math.ceil((hi - lo) / h)) + 1)
    vals = f(grid)
    i = int(np.argmax(vals))
    s0 = grid[i]
    r = scipy.optimize.minimize_scalar(lambda s: -f(s), bounds=(max(lo, s0 - h), min(hi, s0 + h)),
                                       method="bounded", options=dict(xatol=1e-12))
    return float(math.sqrt(max(vals[i], -r.fun)))


# ---------------------------------------------------------------- the check

def _vec(name, x, size):
    v = np.atleast_1d(np.asarray(x, float))
    if v.shape != (size,):
        raise ValueError(f"{name} must have {size} entries, got {v.size}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite")
    return v


def check_design(*, order, l, kappa, gamma0, theta_amplitude, theta_max, lambda_1, lambda_2,
                 lambda_3, lambda_4, dsc_lambda, rho, rbf_centers, rbf_width,
                 gain_limit: float = 1e4) -> DesignReport:
    n = int(order)
    if n < 1:
        raise ValueError("order must be >= 1")
    m = n + 1
    kappa = _vec("kappa", kappa, m)
    a = _vec("theta_amplitude", theta_amplitude, n)
    lam1, lam2 = _vec("lambda_1", lambda_1, n), _vec("lambda_2", lambda_2, n)
    lam3, lam4 = _vec("lambda_3", lambda_3, m), _vec("lambda_4", lambda_4, m)
    dsc = _vec("dsc_lambda", dsc_lambda, n)
    rho = _vec("rho", rho, m)
    width = _vec("rbf_width", rbf_width, n)
    centers = np.atleast_1d(np.asarray(rbf_centers, float))
    l, gamma0, theta_max = float(l), float(gamma0), float(theta_max)
    if l <= 0 or gamma0 <= 0 or theta_max <= 0:
        raise ValueError("l, gamma0 and theta_max must be positive")
    if np.any(a < 0) or np.any(a >= 1):
        raise ValueError("theta_amplitude must be in [0, 1) so that theta_i(t) stays positive")
    if np.any(dsc <= 0) or np.any(width <= 0) or centers.size == 0:
        raise ValueError("dsc_lambda and rbf_width must be positive, rbf_centers non-empty")
    tol = 1e-12
    conds: list[Condition] = []

    # 1. observer error matrix A of (14), at theta = 1 and on the 2^n corners of the theta box
    corners = theta_corners(a)
    As = np.array([observer_matrix(kappa, th) for th in corners])
    eig_nom = np.linalg.eigvals(l * observer_matrix(kappa, np.ones(n))).astype(complex)
    eig_c = np.array([np.linalg.eigvals(l * Ac) for Ac in As], dtype=complex)
    re_max = eig_c.real.max(axis=1)
    all_hurwitz = bool(np.all(re_max < 0))
    worst = int(np.argmax(re_max))
    E = l * observer_matrix(kappa, np.ones(n))  # linear part of (14) with B, C: l*A + B + C
    E[0, 0] -= 1 / gamma0
    E[0, 1] += l * (1 - gamma0) / gamma0
    eig_err = np.linalg.eigvals(E).astype(complex)

    def _lead(ev):
        z = ev[np.argmax(ev.real)]
        return f"{z.real:.4g}" + (f" +- {abs(z.imag):.4g}j" if z.imag else "")

    txt = f"nominal l*A: max Re eig {_lead(eig_nom)} (l*A+B+C: {_lead(eig_err)})"
    if all_hurwitz:
        txt += f"; Hurwitz at all {len(corners)} corners (max Re {re_max.max():.4g})"
    else:
        bad = int(np.sum(re_max >= 0))
        txt += (f"; {bad} of {len(corners)} corners not Hurwitz (worst theta="
                f"{np.round(corners[worst], 4).tolist()}, Re {re_max[worst]:.4g}): "
                "no common Lyapunov matrix can exist")
    conds.append(Condition("observer_hurwitz", "observer matrix l*A of (14) Hurwitz on the theta box",
                           all_hurwitz, float(re_max.max()), txt))

    # 2. Lemma 2.3 / (4): common P on all corners (A affine in theta -> corners suffice)
    title = "common Lyapunov matrix P (Lemma 2.3, (4))"
    if not all_hurwitz:
        lyap = dict(P=None, P_norm=None, margin=None, found=False, method="not attempted")
        conds.append(Condition("lemma_2_3", title, False, None, "fails (a corner of A is not Hurwitz)"))
    else:
        lyap = common_lyapunov(As)
        if lyap["found"]:
            verdict = (f"holds (P found, margin {lyap['margin']:.3g} at trace P = 1; "
                       f"||P|| = {lyap['P_norm']:.4g} with A_c^T P + P A_c <= -I)")
        elif lyap["infeasible"]:
            verdict = "fails (no common P exists)"
        else:  # counted as a failure: the proof needs P and we could not show one exists
            verdict = f"not established (sufficient test failed, best margin {lyap['margin']:.3g})"
        conds.append(Condition("lemma_2_3", title, lyap["found"], lyap["margin"],
                               verdict + ": " + lyap["method"]))
    Pn = lyap["P_norm"]

    # 3. output filter constant, under (6): gamma0 >= ||P|| / (1/2 + ||P||)
    if Pn is None:
        conds.append(Condition("gamma0", "gamma0 >= ||P||/(1/2+||P||)  (6)", None, None, "no P"))
    else:
        need = Pn / (0.5 + Pn)
        conds.append(Condition("gamma0", "gamma0 >= ||P||/(1/2+||P||)  (6)", gamma0 >= need - tol,
                               gamma0 - need, f"gamma0 = {gamma0:.4g}, needs >= {need:.4g}"))

    # 4. weight laws (18): lambda_1i > 1
    mg = float(lam1.min() - 1.0)
    conds.append(Condition("lambda_1", "lambda_1i > 1  (18)", mg > tol, mg,
                           f"min lambda_1i = {lam1.min():.4g}"))
    a1 = 1.0 / mg if mg > tol else None  # infimum of a1 with lambda_1i - 1 - 1/a1 > 0 (37)

    # 5. d-hat laws (12) in (37): lambda_3i lambda_4i - 1/a2 - (n+7)/4 > 0 for some a2 > 0
    prod = lam3 * lam4
    mg = float(prod.min() - (n + 7) / 4.0)
    conds.append(Condition("lambda_3_4", "lambda_3i lambda_4i > (n+7)/4  (37)", mg > tol, mg,
                           f"min lambda_3i lambda_4i = {prod.min():.4g} vs {(n + 7) / 4:.4g}"))
    a2 = 1.0 / mg if mg > tol else None

    # 6. DSC filters (16) in (37): 1/lambda_i - 5/4 > 0 (strict)
    mg = float((1.0 / dsc).min() - 1.25)
    conds.append(Condition("dsc_lambda", "1/lambda_i > 5/4 (DSC filters, (37))", mg > tol, mg,
                           f"max lambda_i = {dsc.max():.4g}, must be < 0.8 (strict; 0.8 gives exactly 5/4)"))

    # 7. first inequality after (37), with a1, a2 at their infima (the most favourable choice)
    phis = [rbf_norm_bound(centers, width[i], i + 1) for i in range(n)]
    phibar = max(phis)
    free = (l / 2 - 1 / gamma0
            - ((n + 1) * np.abs(lam1).max() ** 2 * np.abs(lam2).max() ** 2 * phibar ** 2
               + np.abs(lam3).max() ** 2) / 2 - n / 4)  # the part without ||P||, a1, a2
    lhs = None
    key, title = "ineq_37", "first inequality after (37) (Phi_2 > 0)"
    if Pn is not None and a1 is not None and a2 is not None:
        lhs = float(free - (1 / gamma0 - 1) * Pn ** 2 - a1 * n ** 2 * phibar ** 2 * Pn ** 2
                    - a2 * n * Pn ** 2)
        conds.append(Condition(key, title, lhs > 0, lhs,
                               f"LHS with a1 -> {a1:.4g}+, a2 -> {a2:.4g}+, ||P|| = {Pn:.4g}, "
                               f"phibar = {phibar:.4g}; part without P, a1, a2: {free:.4g}"
                               + (" (so it fails for any P, a1, a2)" if gamma0 <= 1 and free <= 0 else "")))
    elif gamma0 <= 1 and free <= 0:  # every omitted term is <= 0 when gamma0 <= 1
        missing = [s for s, v in (("P", Pn), ("a1", a1), ("a2", a2)) if v is None]
        conds.append(Condition(key, title, False, float(free),
                               f"fails for any P, a1, a2: the part without them is already {free:.4g} "
                               f"(phibar = {phibar:.4g}; {', '.join(missing)} not available)"))
    else:
        missing = [s for s, v in (("P", Pn), ("a1", a1), ("a2", a2)) if v is None]
        conds.append(Condition(key, title, None, None,
                               f"{', '.join(missing)} not available; part without them {free:.4g}"))

    # 8. the controller's theta_max covers the perturbation box
    need = float((1 + a).max())
    conds.append(Condition("theta_max", "theta_max >= max(1 + a_i)  (29)", theta_max >= need - tol,
                           theta_max - need, f"theta_max = {theta_max:.4g}, theta_i up to {need:.4g}"))

    # 9. controller gains: |coefficient of z_i| in (21), (25), (30)
    gains = [(4 * l ** 2 + 5) / (4 * gamma0) + rho[0] * gamma0]  # (21)
    for i in range(1, n + 1):
        hi_gain = l ** (2 * i + 2) * kappa[i] ** 2 * theta_max ** 2
        gains.append(rho[i] + hi_gain + (2.0 if i < n else 1.0))  # (25) for i < n, (30) for i = n
    gains = [float(abs(g)) for g in gains]
    gmax = max(gains)
    dt = RK4_REAL_AXIS_LIMIT / gmax
    conds.append(Condition("gains", f"controller gains moderate (< {gain_limit:g})", gmax < gain_limit,
                           gmax, f"largest z-gain {gmax:.4g} (z_{int(np.argmax(gains))}); explicit "
                           f"RK4 step must be below ~{dt:.3g} s"))

    return DesignReport(conditions=conds, order=n, corners=corners, eig_nominal=eig_nom,
                        eig_error_nominal=eig_err,                        eig_corners=eig_c, P=lyap["P"], P_norm=Pn, lyapunov_margin=lyap["margin"],
                        lyapunov_method=lyap["method"], phibar=phibar, phibar_per_network=phis,
                        a1=a1, a2=a2, lhs_37=lhs, gains=gains, largest_gain=gmax,
                        explicit_step_estimate=dt,
                        extra=dict(ineq_37_without_P=float(free), gain_limit=gain_limit))
