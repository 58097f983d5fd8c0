"""The paper's figures (Fig. 1-12 and the Fig. 16 analogue) from recorded runs, as PNG files.

Works on :class:`ftc_core.analysis.runs.RunData`, so the same figures come from a bag (``load_run``) and
from the offline simulator (``RunData.from_sim``). Uses matplotlib's object API with the Agg
canvas (no pyplot, no global backend switch, safe without a display).

Long series (K > 5000 samples) are drawn as a min/max envelope: the samples are cut into 2000
equal bins and each bin contributes its minimum and its maximum, in time order. Unlike plain
striding, this keeps every peak and the full width of the 450-500 rad/s noise band.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ftc_core.recording.aside import save_figure
from ftc_core.analysis.runs import RunData

__all__ = ["write_figures", "envelope", "DOWNSAMPLE_ABOVE", "ENVELOPE_BINS", "DPI"]

DPI = 110
DOWNSAMPLE_ABOVE = 5000
ENVELOPE_BINS = 2000

_TRUE = dict(lw=1.1, color="C0")
_EST = dict(lw=1.1, color="C3", ls="--")
_MARKS = {  # event -> line style and legend text
    "arm": dict(color="0.45", ls="-.", lw=0.9),
    "fault": dict(color="C1", ls=":", lw=1.6),
    "detection": dict(color="C2", ls=":", lw=1.6),
}


def envelope(t: np.ndarray, y: np.ndarray, bins: int = ENVELOPE_BINS,
             above: int = DOWNSAMPLE_ABOVE) -> tuple[np.ndarray, np.ndarray]:
    """(t, y) for plotting: unchanged when ``len(t) <= above``, else the min/max envelope over
    ``bins`` bins (2 points per bin, in time order). NaN samples are ignored (a bin of NaN only
    stays NaN)."""
    t = np.asarray(t, float)
    y = np.asarray(y, float)
    K = t.size
    if K <= above:
        return t, y
    m = math.ceil(K / bins)
    b = math.ceil(K / m)
    pad = b * m - K
    yy = np.concatenate([y, np.full(pad, np.nan)]).reshape(b, m)
    lo = np.argmin(np.where(np.isnan(yy), np.inf, yy), axis=1)
    hi = np.argmax(np.where(np.isnan(yy), -np.inf, yy), axis=1)
    first = np.minimum(lo, hi)
    second = np.maximum(lo, hi)
    base = np.arange(b) * m
    idx = np.column_stack([base + first, base + second]).ravel()
    idx = np.minimum(idx, K - 1)
    return t[idx], y[idx]


def _plot(ax, t, y, **kw):
    return ax.plot(*envelope(t, y), **kw)


def _events(run: RunData, *, raw: bool = False, arm: bool = False) -> list[tuple[str, float, str]]:
    out = []
    if arm and math.isfinite(run.arm_time):
        out.append(("arm", run.arm_time, f"armed, t = {run.arm_time:g} s"))
    if math.isfinite(run.fault_time) and (run.steps == 0 or run.fault_time <= run.t[-1]):
        out.append(("fault", run.fault_time, f"fault, t = {run.fault_time:.3f} s"))
    det = run.raw_detection_time if raw else run.detection_time
    if math.isfinite(det):
        out.append(("detection", det, f"{'alarm' if raw else 'detection'}, t = {det:.3f} s"))
    return out


def _mark(ax, events, label: bool = True) -> None:
    for kind, when, text in events:
        ax.axvline(when, label=text if label else None, **_MARKS[kind])


def _new(rows: int = 1, height: float = 3.6, width: float = 9.0):
    fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    for ax in axes:
        ax.grid(True, lw=0.4, alpha=0.5)
    axes[-1].set_xlabel("t [s]")
    return fig, axes


def _save(fig, path: Path) -> Path:
    return save_figure(fig, path, dpi=DPI)


def _focus(ax, t: np.ndarray, series: Sequence[np.ndarray], after: float, factor: float = 8.0) -> bool:
    """Limit the y-axis to the range after ``after`` when the start-up transient would otherwise
    squash it (full range more than ``factor`` times the later range). True if limited."""
    late = t >= after
    if not late.any() or late.all():
        return False
    values = np.concatenate([np.asarray(s, float) for s in series])
    lates = np.concatenate([np.asarray(s, float)[late] for s in series])
    values, lates = values[np.isfinite(values)], lates[np.isfinite(lates)]
    if lates.size == 0:
        return False
    lo, hi = lates.min(), lates.max()
    span = max(hi - lo, 1e-12)
    if values.max() - values.min() <= factor * span:
        return False
    ax.set_ylim(lo - 0.15 * span, hi + 0.15 * span)
    return True


def _states(run: RunData, path: Path, figs: str, mode: str) -> Path:
    n = run.order
    fig, axes = _new(n + 1, height=2.0 * (n + 1) + 0.6)
    events = _events(run)
    after = run.arm_time if math.isfinite(run.arm_time) else (run.t[-1] * 0.1 if run.steps else 0.0)
    clipped = []
    for i, ax in enumerate(axes):
        true = run.x0 if i == 0 else run.x[:, i - 1]
        est = run.xhat[:, i]
        _plot(ax, run.t, true, label=f"$x_{i}$" + (" (output filter (6))" if i == 0 else ""), **_TRUE)
        _plot(ax, run.t, est, label=rf"$\hat{{x}}_{i}$", **_EST)
        _mark(ax, events, label=(i == 0))
        ax.set_ylabel(rf"$x_{i}$, $\hat{{x}}_{i}$")
        if _focus(ax, run.t, [true, est], after):
            clipped.append(i)
        ax.legend(loc="best", fontsize=8, ncol=4 if i == 0 else 2, framealpha=0.85)
    note = ""
    if clipped:
        note = (f"\ny-range of panel{'s' if len(clipped) > 1 else ''} "
                f"{', '.join(rf'$x_{i}$' for i in clipped)} limited to t $\\geq$ {after:g} s "
                "(start-up transient off scale)")
    fig.suptitle(f"Paper Fig. {figs}: states (solid) and observer estimates (dashed), {mode}{note}",
                 fontsize=11)
    return _save(fig, path)


def _evaluation(run: RunData, path: Path, raw: bool) -> Path:
    fig, (ax,) = _new(height=4.0)
    P, P_th = (run.P_raw, run.P_raw_th) if raw else (run.P, run.P_th)
    _plot(ax, run.t, P, lw=1.1, color="C0", label=r"$P_{raw}(t)$" if raw else r"$P(t)$")
    ax.plot(run.t, P_th, lw=1.3, color="C3", ls="--", label=r"$P_{th}$" + (" (raw)" if raw else ""))
    _mark(ax, _events(run, raw=raw, arm=True))
    ax.set_yscale("log")
    ax.set_ylabel(r"$P_{raw}$ = rms of $y-\hat{x}_1$ over T" if raw else r"$P$ = rms of $e_0$ over T (40)")
    ax.legend(loc="upper right", fontsize=8, framealpha=0.85)
    if raw:
        title = ("Paper Fig. 16 analogue: comparison detector (evaluation of $y-\\hat{x}_1$, "
                 "no output filter) and its threshold")
    else:
        title = "Paper Fig. 9: evaluation function P(t) and threshold $P_{th}$ (log scale)"
    ax.set_title(title, fontsize=11)
    return _save(fig, path)


def _weights(run: RunData, path: Path) -> Path:
    n = run.order
    fig, (ax,) = _new(height=3.8)
    for i in range(n):
        _plot(ax, run.t, run.weight_norms[:, i], lw=1.2, color=f"C{i}", label=rf"$\|\hat\omega_{i + 1}\|$")
    _mark(ax, _events(run))
    ax.set_ylabel("weight norm")
    ax.legend(loc="best", fontsize=8, framealpha=0.85)
    names = ", ".join(rf"$\|\hat\omega_{i + 1}\|$" for i in range(n))
    ax.set_title(f"Paper Fig. 10: NN weight norms {names}", fontsize=11)
    return _save(fig, path)


def _fault_weights(run: RunData, path: Path) -> Path:
    fig, (ax,) = _new(height=3.6)
    _plot(ax, run.t, run.weight_norms[:, run.order], lw=1.2, color="C4", label=r"$\|\hat\varpi\|$")
    _mark(ax, _events(run))
    ax.set_ylabel(r"$\|\hat\varpi\|$")
    ax.legend(loc="best", fontsize=8, framealpha=0.85)
    ax.set_title(r"Paper Fig. 11: fault-network weight norm $\|\hat\varpi\|$ (trained from the detection on)",
                 fontsize=11)
    return _save(fig, path)


def _control(run: RunData, path: Path) -> Path:
    fig, (ax,) = _new(height=4.0)
    _plot(ax, run.t, run.u, lw=1.0, color="C0", label="u(t)")
    _mark(ax, _events(run))
    u = np.asarray(run.u, float)
    after = run.arm_time if math.isfinite(run.arm_time) else 0.0
    late = u[(run.t >= after) & np.isfinite(u)]
    peak = float(np.nanmax(np.abs(u))) if u.size and np.isfinite(u).any() else 0.0
    steady = float(np.max(np.abs(late))) if late.size else peak
    note = ""
    if steady > 0 and peak > 8 * steady:
        decade = 10.0 ** math.floor(math.log10(steady))
        linthresh = next(m * decade for m in (1, 2, 5, 10) if m * decade >= steady)
        ax.set_yscale("symlog", linthresh=linthresh, linscale=2.0)
        note = (f"\nsymlog y-axis (linear within $\\pm${linthresh:g}): the start-up transient reaches "
                f"|u| = {peak:.3g}, |u| $\\leq$ {steady:.3g} from t = {after:g} s")
    ax.set_ylabel("u")
    ax.legend(loc="upper right", fontsize=8, framealpha=0.85)
    ax.set_title(f"Paper Fig. 12: control input u(t){note}", fontsize=11)
    return _save(fig, path)


def write_figures(out_dir: str | Path, with_ftc: RunData, without_ftc: RunData | None = None) -> list[Path]:
    """Write the figures as PNG files into ``out_dir`` (created) and return their paths:
    fig01-04_states_ftc, [fig05-08_states_no_ftc], fig09_evaluation, fig10_weights,
    fig11_fault_weights, fig12_control, fig16_comparison_detector (Fig. 9-16 from ``with_ftc``)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    run = with_ftc
    paths = [_states(run, out / "fig01-04_states_ftc.png", "1-4", "with FTC")]
    if without_ftc is not None:
        paths.append(_states(without_ftc, out / "fig05-08_states_no_ftc.png", "5-8", "without FTC"))
    paths.append(_evaluation(run, out / "fig09_evaluation.png", raw=False))
    paths.append(_weights(run, out / "fig10_weights.png"))
    paths.append(_fault_weights(run, out / "fig11_fault_weights.png"))
    paths.append(_control(run, out / "fig12_control.png"))
    paths.append(_evaluation(run, out / "fig16_comparison_detector.png", raw=True))
    return paths
