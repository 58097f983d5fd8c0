"""Design-condition check for the fault-free observer/controller (paper Sec. 3.1-3.3).

`check_design(...)` evaluates, before any simulation, the conditions the paper's proof
(Lemma 2.3, (6), (18), (34)-(38)) and its controller (21), (25), (30) rely on, and returns a
`DesignReport`. Pure numpy/scipy, no ROS.

Lemma 2.3 is tested as an LMI over the theta box (the search: :mod:`ftc_core.scheme.lyapunov`): A(theta) of (14) is affine in theta, so a
common P with A_c^T P + P A_c < 0 on the 2^n corners A_c works on the whole box. A P we find is
verified exactly (eigenvalues of every corner inequality). "fails" is definite only when a corner
is not Hurwitz or a cutting-plane LP bound proves that no P exists; otherwise an unsuccessful
search is reported as "not established" (and counted as a failure, since the proof needs P).
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import numpy as np
import scipy.optimize

from ftc_core.scheme.backstepping import law_constants
from ftc_core.scheme.lyapunov import common_lyapunov

RK4_REAL_AXIS_LIMIT = 2.785  # |h * lambda| stability limit of classical RK4 on the negative real axis

# law_constants builds the FTC law too: its constants left at the fault-free ones (only those are checked)
_FTC_AS_NOMINAL = dict(faulty_l=-1.0, faulty_kappa=[], faulty_rho=[], faulty_dsc_lambda=[])
_TOL = 1e-12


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


def _constants(order, l, kappa, gamma0, theta_amplitude, theta_max, lambda_1, lambda_2, lambda_3, lambda_4,
               dsc_lambda, rho, rbf_centers, rbf_width) -> SimpleNamespace:
    """The constants as floats and arrays of the right sizes (ValueError, one line, otherwise)."""
    n = int(order)
    if n < 1:
        raise ValueError("order must be >= 1")
    m = n + 1
    c = SimpleNamespace(
        n=n, kappa=_vec("kappa", kappa, m), a=_vec("theta_amplitude", theta_amplitude, n),
        lam1=_vec("lambda_1", lambda_1, n), lam2=_vec("lambda_2", lambda_2, n),
        lam3=_vec("lambda_3", lambda_3, m), lam4=_vec("lambda_4", lambda_4, m),
        dsc=_vec("dsc_lambda", dsc_lambda, n), rho=_vec("rho", rho, m), width=_vec("rbf_width", rbf_width, n),
        centers=np.atleast_1d(np.asarray(rbf_centers, float)), l=float(l), gamma0=float(gamma0),
        theta_max=float(theta_max))
    if c.l <= 0 or c.gamma0 <= 0 or c.theta_max <= 0:
        raise ValueError("l, gamma0 and theta_max must be positive")
    if np.any(c.a < 0) or np.any(c.a >= 1):
        raise ValueError("theta_amplitude must be in [0, 1) so that theta_i(t) stays positive")
    if np.any(c.dsc <= 0) or np.any(c.width <= 0) or c.centers.size == 0:
        raise ValueError("dsc_lambda and rbf_width must be positive, rbf_centers non-empty")
    return c


def _lead(ev) -> str:
    z = ev[np.argmax(ev.real)]
    return f"{z.real:.4g}" + (f" +- {abs(z.imag):.4g}j" if z.imag else "")


def _observer_spectra(c: SimpleNamespace) -> tuple[SimpleNamespace, Condition]:
    """The observer error matrix A of (14) at theta = 1 and on the 2^n corners of the theta box."""
    corners = theta_corners(c.a)
    As = np.array([observer_matrix(c.kappa, th) for th in corners])
    eig_nom = np.linalg.eigvals(c.l * observer_matrix(c.kappa, np.ones(c.n))).astype(complex)
    eig_c = np.array([np.linalg.eigvals(c.l * Ac) for Ac in As], dtype=complex)
    re_max = eig_c.real.max(axis=1)
    all_hurwitz = bool(np.all(re_max < 0))
    worst = int(np.argmax(re_max))
    E = c.l * observer_matrix(c.kappa, np.ones(c.n))  # linear part of (14) with B, C: l*A + B + C
    E[0, 0] -= 1 / c.gamma0
    E[0, 1] += c.l * (1 - c.gamma0) / c.gamma0
    eig_err = np.linalg.eigvals(E).astype(complex)
    txt = f"nominal l*A: max Re eig {_lead(eig_nom)} (l*A+B+C: {_lead(eig_err)})"
    if all_hurwitz:
        txt += f"; Hurwitz at all {len(corners)} corners (max Re {re_max.max():.4g})"
    else:
        bad = int(np.sum(re_max >= 0))
        txt += (f"; {bad} of {len(corners)} corners not Hurwitz (worst theta="
                f"{np.round(corners[worst], 4).tolist()}, Re {re_max[worst]:.4g}): "
                "no common Lyapunov matrix can exist")
    spectra = SimpleNamespace(corners=corners, As=As, eig_nom=eig_nom, eig_c=eig_c, eig_err=eig_err)
    return spectra, Condition("observer_hurwitz", "observer matrix l*A of (14) Hurwitz on the theta box",
                              all_hurwitz, float(re_max.max()), txt)


def _lemma_2_3(As: np.ndarray, all_hurwitz: bool) -> tuple[dict[str, Any], Condition]:
    """Lemma 2.3 / (4): a common P on all corners (A is affine in theta, so the corners suffice)."""
    title = "common Lyapunov matrix P (Lemma 2.3, (4))"
    if not all_hurwitz:
        lyap = dict(P=None, P_norm=None, margin=None, found=False, method="not attempted")
        return lyap, Condition("lemma_2_3", title, False, None, "fails (a corner of A is not Hurwitz)")
    lyap = common_lyapunov(As)
    if lyap["found"]:
        verdict = (f"holds (P found, margin {lyap['margin']:.3g} at trace P = 1; "
                   f"||P|| = {lyap['P_norm']:.4g} with A_c^T P + P A_c <= -I)")
    elif lyap["infeasible"]:
        verdict = "fails (no common P exists)"
    else:  # counted as a failure: the proof needs P and we could not show one exists
        verdict = f"not established (sufficient test failed, best margin {lyap['margin']:.3g})"
    return lyap, Condition("lemma_2_3", title, lyap["found"], lyap["margin"], verdict + ": " + lyap["method"])


def _filter_and_law_conditions(c: SimpleNamespace, Pn: float | None
                               ) -> tuple[list[Condition], float | None, float | None]:
    """(6), (18) and the terms of (37) that constrain one constant each; a1, a2 at their infima."""
    conds = []
    # output filter constant, under (6): gamma0 >= ||P|| / (1/2 + ||P||)
    if Pn is None:
        conds.append(Condition("gamma0", "gamma0 >= ||P||/(1/2+||P||)  (6)", None, None, "no P"))
    else:
        need = Pn / (0.5 + Pn)
        conds.append(Condition("gamma0", "gamma0 >= ||P||/(1/2+||P||)  (6)", c.gamma0 >= need - _TOL,
                               c.gamma0 - need, f"gamma0 = {c.gamma0:.4g}, needs >= {need:.4g}"))
    # weight laws (18): lambda_1i > 1
    mg = float(c.lam1.min() - 1.0)
    conds.append(Condition("lambda_1", "lambda_1i > 1  (18)", mg > _TOL, mg, f"min lambda_1i = {c.lam1.min():.4g}"))
    a1 = 1.0 / mg if mg > _TOL else None  # infimum of a1 with lambda_1i - 1 - 1/a1 > 0 (37)
    # d-hat laws (12) in (37): lambda_3i lambda_4i - 1/a2 - (n+7)/4 > 0 for some a2 > 0
    prod = c.lam3 * c.lam4
    mg = float(prod.min() - (c.n + 7) / 4.0)
    conds.append(Condition("lambda_3_4", "lambda_3i lambda_4i > (n+7)/4  (37)", mg > _TOL, mg,
                           f"min lambda_3i lambda_4i = {prod.min():.4g} vs {(c.n + 7) / 4:.4g}"))
    a2 = 1.0 / mg if mg > _TOL else None
    # DSC filters (16) in (37): 1/lambda_i - 5/4 > 0 (strict)
    mg = float((1.0 / c.dsc).min() - 1.25)
    conds.append(Condition("dsc_lambda", "1/lambda_i > 5/4 (DSC filters, (37))", mg > _TOL, mg,
                           f"max lambda_i = {c.dsc.max():.4g}, must be < 0.8 (strict; 0.8 gives exactly 5/4)"))
    return conds, a1, a2


def _inequality_37(c: SimpleNamespace, Pn: float | None, a1: float | None, a2: float | None
                   ) -> tuple[Condition, SimpleNamespace]:
    """The first inequality after (37), with a1, a2 at their infima (the most favourable choice)."""
    n, gamma0 = c.n, c.gamma0
    phis = [rbf_norm_bound(c.centers, c.width[i], i + 1) for i in range(n)]
    phibar = max(phis)
    free = (c.l / 2 - 1 / gamma0
            - ((n + 1) * np.abs(c.lam1).max() ** 2 * np.abs(c.lam2).max() ** 2 * phibar ** 2
               + np.abs(c.lam3).max() ** 2) / 2 - n / 4)  # the part without ||P||, a1, a2
    terms = SimpleNamespace(phis=phis, phibar=phibar, free=float(free), lhs=None)
    key, title = "ineq_37", "first inequality after (37) (Phi_2 > 0)"
    missing = [s for s, v in (("P", Pn), ("a1", a1), ("a2", a2)) if v is None]
    if not missing:
        terms.lhs = lhs = float(free - (1 / gamma0 - 1) * Pn ** 2 - a1 * n ** 2 * phibar ** 2 * Pn ** 2
                                - a2 * n * Pn ** 2)
        return Condition(key, title, lhs > 0, lhs,
                         f"LHS with a1 -> {a1:.4g}+, a2 -> {a2:.4g}+, ||P|| = {Pn:.4g}, "
                         f"phibar = {phibar:.4g}; part without P, a1, a2: {free:.4g}"
                         + (" (so it fails for any P, a1, a2)" if gamma0 <= 1 and free <= 0 else "")), terms
    if gamma0 <= 1 and free <= 0:  # every omitted term is <= 0 when gamma0 <= 1
        return Condition(key, title, False, float(free),
                         f"fails for any P, a1, a2: the part without them is already {free:.4g} "
                         f"(phibar = {phibar:.4g}; {', '.join(missing)} not available)"), terms
    return Condition(key, title, None, None, f"{', '.join(missing)} not available; part without them {free:.4g}"), terms


def _gains(c: SimpleNamespace) -> list[float]:
    """|coefficient of z_i| in (21), (25), (30), i = 0..n, as the controller computes them."""
    nominal, _ = law_constants(dict(order=c.n, l=c.l, kappa=c.kappa, rho=c.rho, dsc_lambda=c.dsc, gamma0=c.gamma0,
                                    theta_max=c.theta_max, **_FTC_AS_NOMINAL))
    return [float(abs(g)) for g in (nominal.alpha0_gain, *nominal.z_gains)]


def check_design(*, order, l, kappa, gamma0, theta_amplitude, theta_max, lambda_1, lambda_2,
                 lambda_3, lambda_4, dsc_lambda, rho, rbf_centers, rbf_width,
                 gain_limit: float = 1e4) -> DesignReport:
    c = _constants(order, l, kappa, gamma0, theta_amplitude, theta_max, lambda_1, lambda_2, lambda_3, lambda_4,
                   dsc_lambda, rho, rbf_centers, rbf_width)
    spectra, hurwitz = _observer_spectra(c)
    lyap, lemma = _lemma_2_3(spectra.As, hurwitz.holds)
    Pn = lyap["P_norm"]
    laws, a1, a2 = _filter_and_law_conditions(c, Pn)
    ineq, terms = _inequality_37(c, Pn, a1, a2)
    # the controller's theta_max covers the perturbation box
    need = float((1 + c.a).max())
    theta = Condition("theta_max", "theta_max >= max(1 + a_i)  (29)", c.theta_max >= need - _TOL,
                      c.theta_max - need, f"theta_max = {c.theta_max:.4g}, theta_i up to {need:.4g}")
    gains = _gains(c)
    gmax = max(gains)
    dt = RK4_REAL_AXIS_LIMIT / gmax
    moderate = Condition("gains", f"controller gains moderate (< {gain_limit:g})", gmax < gain_limit,
                         gmax, f"largest z-gain {gmax:.4g} (z_{int(np.argmax(gains))}); explicit "
                         f"RK4 step must be below ~{dt:.3g} s")
    return DesignReport(conditions=[hurwitz, lemma, *laws, ineq, theta, moderate], order=c.n,
                        corners=spectra.corners, eig_nominal=spectra.eig_nom, eig_error_nominal=spectra.eig_err,
                        eig_corners=spectra.eig_c, P=lyap["P"], P_norm=Pn, lyapunov_margin=lyap["margin"],
                        lyapunov_method=lyap["method"], phibar=terms.phibar, phibar_per_network=terms.phis,
                        a1=a1, a2=a2, lhs_37=terms.lhs, gains=gains, largest_gain=gmax,
                        explicit_step_estimate=dt, extra=dict(ineq_37_without_P=terms.free, gain_limit=gain_limit))
