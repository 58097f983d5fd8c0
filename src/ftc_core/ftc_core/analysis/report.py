"""The paper-reproduction report of a recorded run: the numbers the summary compares with the paper's,
the comparison detector's noise-free thresholds and figure, report.md and report.json (ftc-report)."""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import numpy as np

from ftc_core.analysis import tuning
from ftc_core.analysis.figures import envelope, write_figures
from ftc_core.recording.aside import save_figure, write_text_aside
from ftc_core.analysis.runs import RunData, first_time, summary
from ftc_core.scheme.simulation import simulate

# What the paper states (Sec. 4): fault at 20 s, detected "at around 22s with the threshold P_th = 0.04"
# (Fig. 9); the method of [31] "detected for the fault" at 2.5 s (Fig. 16), its states divergent (Fig. 13-15).
PAPER = {"fault_time": 20.0, "detection_time": 22.0, "threshold": 0.04, "raw_detection_time": 2.5}


def _fraction_below(t: np.ndarray, P: np.ndarray, threshold: float, after: np.ndarray) -> float:
    """Share of the steps from the first return below the threshold (after detection) on which P <= it."""
    back = after & (P <= threshold)
    if not back.any():
        return math.nan
    tail = P[int(np.argmax(back)):]
    return float(np.mean(tail <= threshold))


def run_numbers(run: RunData) -> dict:
    """The quantities the summary compares, from one recorded run."""
    t, x1, P = run.t, run.x[:, 0], run.P
    armed = t >= run.arm_time
    before = armed & (t < run.fault_time)
    last = t >= t[-1] - 10.0 + 0.5 * run.dt
    detected = math.isfinite(run.detection_time)
    after = t > run.detection_time if detected else np.zeros(t.size, bool)
    th = float(run.P_th[-1])
    return {
        "fault_time": run.fault_time, "detection_time": run.detection_time,
        "delay": run.detection_time - run.fault_time if detected else math.nan,
        "threshold": th, "raw_threshold": float(run.P_raw_th[-1]), "window": float(run.window[0]),
        "arm_time": run.arm_time, "raw_detection_time": run.raw_detection_time,
        "sup_P_armed_before_fault": float(P[before].max()) if before.any() else math.nan,
        "max_P_before_arming": float(P[~armed].max()) if (~armed).any() else math.nan,
        "max_P_after_fault": float(P[t >= run.fault_time].max()) if (t >= run.fault_time).any() else math.nan,
        "P_below_threshold_again": first_time(t, after & (P <= th)),
        "fraction_below_after": _fraction_below(t, P, th, after),
        "P_end": float(P[-1]),
        "rms_x1_last_10s": float(np.sqrt(np.mean(x1[last] ** 2))), "mean_x1_last_10s": float(np.mean(x1[last])),
        "max_abs_x1_last_10s": float(np.max(np.abs(x1[last]))),
        "max_abs_u_after_arm": float(np.max(np.abs(run.u[armed]))) if armed.any() else math.nan,
        "u0": float(run.u[0]), "duration": float(t[-1] + run.dt), "dt": run.dt,
        "rms_noise_in_raw_residual": float(np.sqrt(np.mean((run.y - run.xhat[:, 1])[before] ** 2)))
        if before.any() else math.nan,
    }


def noise_free_thresholds(run: RunData) -> dict:
    """Both detectors' sup after t_arm on a fault-free run without measurement noise (same parameters
    otherwise), and when each would alarm on the recorded run with that threshold."""
    params = run.params.with_overrides(node="plant_sim", noise_amplitude=0.0, fault_enabled=False)
    duration = float(run.t[-1] + run.dt)
    result = simulate(params, duration=duration, record=False)
    tr = tuning.TuningRun.from_run(run)
    window = float(run.window[0])
    out = {"threshold": float(result.sup_P_after_arm[0]), "raw_threshold": float(result.sup_P_raw_after_arm[0])}
    out["detection_time"] = float(tuning.detection_times([tr], window, out["threshold"])[0, 0])
    out["raw_detection_time"] = float(tuning.detection_times([tr], window, out["raw_threshold"], raw=True)[0, 0])
    return out


def comparison_figure(path: Path, run: RunData, noise_free: dict) -> Path:
    """Fig. 13-15 analogue: what the comparison detector sees (our observer's y - xhat_1) beside e0,
    and P_raw against a noise-free and a noisy-calibrated threshold."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(9.0, 8.2), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(3, 1, sharex=True)
    t = run.t
    late = t >= run.arm_time
    for ax, series, label, color in ((axes[0], run.e0, r"$e_0 = x_0 - \hat{x}_0$ (input of (40))", "C0"),
                                     (axes[1], run.y - run.xhat[:, 1], r"$y - \hat{x}_1$ (comparison detector's input)",
                                      "C3")):
        ax.plot(*envelope(t, series), lw=0.8, color=color, label=label)
        lo, hi = np.min(series[late]), np.max(series[late])
        pad = 0.15 * (hi - lo)
        ax.set_ylim(lo - pad, hi + pad)
        ax.legend(loc="upper right", fontsize=8)
    axes[0].set_title("Fig. 13-15 analogue: not the method of [31] (its observer is not implemented, so no "
                      "diverging states);\nthe comparison detector here is (40) on our observer's raw output "
                      f"error, y-range from t = {run.arm_time:g} s", fontsize=10)
    ax = axes[2]
    ax.plot(*envelope(t, run.P_raw), lw=1.0, color="C3", label=r"$P_{raw}$ (40) of $y-\hat{x}_1$")
    ax.axhline(noise_free["raw_threshold"], color="k", ls="--", lw=1.2,
               label=f"threshold set on a noise-free run: {noise_free['raw_threshold']:.3g}")
    ax.axhline(float(run.P_raw_th[-1]), color="C2", ls="--", lw=1.2,
               label=f"threshold calibrated on noisy runs: {float(run.P_raw_th[-1]):.3g}")
    for when, text, style in ((run.arm_time, "armed", dict(color="0.45", ls="-.")),
                              (run.fault_time, "fault", dict(color="C1", ls=":")),
                              (noise_free["raw_detection_time"], "alarm, noise-free threshold",
                               dict(color="k", ls=":")),
                              (run.raw_detection_time, "alarm, noisy-calibrated threshold", dict(color="C2", ls=":"))):
        if math.isfinite(when):
            ax.axvline(when, lw=1.4, label=f"{text}, t = {when:.3f} s", **style)
    ax.set_yscale("log")
    ax.set_xlabel("t [s]")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.22), fontsize=7, ncol=2, framealpha=0.85)
    for a in axes:
        a.grid(True, lw=0.4, alpha=0.5)
    return save_figure(fig, path)


def _t(v: float, unit: str = " s", spec: str = ".3f") -> str:
    return "none" if v is None or not math.isfinite(v) else f"{v:{spec}}{unit}"


def _numbers_table(run_dir: Path, doc: dict, ours: dict, no_ftc: dict | None, noise_free: dict) -> list[str]:
    """The heading and the table of our numbers beside the paper's."""
    fault, det = ours["fault_time"], ours["detection_time"]
    source = doc.get("mode", "recorded run")
    lines = [
        "# Paper reproduction report",
        "",
        f"Run directory `{run_dir}`: parameters `{doc.get('params', 'from the bag')}`, {source}, "
        f"{ours['duration']:g} s at dt = {ours['dt']:g} s; "
        + ("with and without FTC." if no_ftc else "with FTC only (no `no_ftc/` run: `ftc-launch --compare-no-ftc`)."),
        "Every number below is computed by `ftc-report` from the recorded bags, except the paper's stated values and "
        "the noise-free thresholds (one extra fault-free simulation with the measurement noise set to 0).",
        "",
        "## Our numbers beside the paper's",
        "",
        "| | paper (Sec. 4) | this run |",
        "|---|---|---|",
        f"| fault injected | t = {PAPER['fault_time']:g} s | t = {_t(fault)} |",
        f"| detection by (40) on e0 | around {PAPER['detection_time']:g} s (Fig. 9), "
        f"about {PAPER['detection_time'] - PAPER['fault_time']:g} s after the fault | t = {_t(det)}, "
        f"{_t(ours['delay'])} after the fault |",
        f"| threshold P_th | {PAPER['threshold']:g} | {ours['threshold']:.4g} (window T = {ours['window']:g} s, "
        f"armed from t = {ours['arm_time']:g} s) |",
        f"| fault-free margin | - | sup P over [t_arm, t_fault) = {ours['sup_P_armed_before_fault']:.4g}, "
        f"{100 * ours['sup_P_armed_before_fault'] / ours['threshold']:.0f} % of P_th: no false alarm |",
        f"| comparison detector (\"method of [31]\", Fig. 16) | alarm at {PAPER['raw_detection_time']:g} s, "
        f"{PAPER['fault_time'] - PAPER['raw_detection_time']:g} s before the fault | threshold set on a noise-free "
        f"run ({noise_free['raw_threshold']:.3g}): alarm at t = {_t(noise_free['raw_detection_time'])}"
        + (f", {fault - noise_free['raw_detection_time']:.3f} s before the fault"
           if noise_free["raw_detection_time"] < fault else "")
        + f"; threshold calibrated on noisy runs ({ours['raw_threshold']:.3g}): "
        + (f"alarm at t = {_t(ours['raw_detection_time'])}" if math.isfinite(ours['raw_detection_time'])
           else "no alarm")
        + " |",
        f"| x1 with FTC, last 10 s | back near 0 (Fig. 2; no number stated) | rms = {ours['rms_x1_last_10s']:.4f} rad, "
        f"max abs {ours['max_abs_x1_last_10s']:.4f} rad |",
    ]
    if no_ftc:
        lines.append("| x1 without FTC, last 10 s | stays off (Fig. 6; no number stated) | "
                     f"mean = {no_ftc['mean_x1_last_10s']:.3f}"
                     f" rad (rms {no_ftc['rms_x1_last_10s']:.3f}), bounded |")
    return lines + [
        "| control input | bounded (Fig. 12; no number stated) | "
        f"max abs u from t_arm on = {ours['max_abs_u_after_arm']:.3g}; "
        f"u(0) = {ours['u0']:.3g} |",
        "| method of [31]: states diverge (Fig. 13-15) | shown | not reproduced: its observer is not implemented; "
        "`fig13-15` shows the comparison detector's input instead |",
        "",
        "## Figures",
        "",
    ]


def _figure_list(figures: list[Path]) -> list[str]:
    captions = {
        "fig01-04_states_ftc.png": "Fig. 1-4: states and estimates with FTC",
        "fig05-08_states_no_ftc.png": "Fig. 5-8: states and estimates without FTC",
        "fig09_evaluation.png": "Fig. 9: P(t) and P_th",
        "fig10_weights.png": "Fig. 10: NN weight norms",
        "fig11_fault_weights.png": "Fig. 11: fault-network weight norm",
        "fig12_control.png": "Fig. 12: control input",
        "fig13-15_comparison_inputs.png": "Fig. 13-15 analogue: the comparison detector's input (not [31]'s states)",
        "fig16_comparison_detector.png": "Fig. 16: the comparison detector's P and threshold",
    }
    return [f"- [{captions.get(p.name, p.name)}]({p.name})" for p in figures]


def _differences(ours: dict, noise_free: dict, design: dict | None) -> list[str]:
    """The bullets on where and why this run differs from the paper."""
    ratio = PAPER["threshold"] / ours["threshold"]
    lines = []
    lines.append(
        f"- **Scale of P_th.** Ours is {ours['threshold']:.4g}, the paper's {PAPER['threshold']:g} "
        f"({ratio:.0f} times ours). P_th is the sup of P over fault-free operation, so it follows the size of e0 "
        "with the observer constants in use; the paper's e0 comes from constants that do not run (next point), ours "
        "from the practical preset, so the two scales cannot agree. What carries over is the logic: P stays below "
        f"P_th fault-free (here at most {100 * ours['sup_P_armed_before_fault'] / ours['threshold']:.0f} % of it) "
        f"and crosses it after the fault (P reaches {ours['max_P_after_fault']:.3g}, "
        f"{ours['max_P_after_fault'] / ours['threshold']:.0f} times P_th).")
    if design is not None:
        lines.append(
            f"- **The paper's example does not run as printed** (`{design['path']}`, design check): the observer error "
            f"matrix of (14) has eigenvalues with real part up to {design['max_re_error']:+.3g} (not Hurwitz); the "
            f"largest controller gain is {design['largest_gain']:.3g}, so an explicit RK4 step would have to be below "
            f"about {design['explicit_step']:.2g} s. This run uses the practical preset's constants (docs/presets.md).")
    else:
        lines.append("- **The paper's example does not run as printed** (docs/presets.md; `ftc-design --params "
                     "config/paper.yaml`): this run uses the practical preset's constants.")
    lines.append(
        f"- **Detection delay.** {_t(ours['delay'])} after the fault against about "
        f"{PAPER['detection_time'] - PAPER['fault_time']:g} s in the paper. Our readings differ from the paper's "
        "text in ways that bear on it: (40) is evaluated over the trailing window [t - T, t] (the printed forward "
        f"window [t, t + T] cannot be computed online), T = {ours['window']:g} s, and our presets calibrate P_th "
        "as the sup over a set of randomised fault-free runs (ftc-calibrate, ftc-tune), not over one run.")
    lines.append(
        f"- **Arming.** The decision logic starts at t_arm = {ours['arm_time']:g} s (the paper does not say when): "
        f"before it, the start-up transient drives P up to {ours['max_P_before_arming']:.3g}, "
        f"{ours['max_P_before_arming'] / ours['threshold']:.0f} times P_th.")
    if math.isfinite(ours["P_below_threshold_again"]):
        lines.append(
            f"- **Latched flag.** After the switch, P falls back below P_th (first at t = "
            f"{_t(ours['P_below_threshold_again'])}, below it for {100 * ours['fraction_below_after']:.0f} % of the "
            f"time from then on; P = {ours['P_end']:.3g} at the end, {ours['P_end'] / ours['threshold']:.2g} times "
            "P_th): the paper's decision logic read literally would toggle back to fault-free; the flag is latched "
            "(docs/scheme.md).")
    lines.append(_comparison_detector_note(ours, noise_free))
    lines.append(
        "- **Fig. 13-15.** The paper shows the states of the method of [31] diverging. We do not implement that "
        "method, so we do not show diverging states; the figure shows the inputs of the two detectors instead.")
    return lines


def _comparison_detector_note(ours: dict, noise_free: dict) -> str:
    """Why the comparison detector alarms early with a noise-free threshold, and where its calibrated one sits."""
    fault, detected = ours["fault_time"], math.isfinite(ours["detection_time"])
    return (f"- **The comparison detector.** It is (40) applied to y - xhat_1 of our observer, without the output "
        f"filter (6). That residual carries the measurement noise (its rms before the fault: "
        f"{ours['rms_noise_in_raw_residual']:.3g}). With a threshold set on a noise-free run "
        f"({noise_free['raw_threshold']:.3g}) it alarms at t = {_t(noise_free['raw_detection_time'])}"
        + (", the first armed step" if abs(noise_free['raw_detection_time'] - ours['arm_time']) < 0.5 * ours['dt']
           else "")
        + f" — the paper's point (Fig. 16: 2.5 s, before its fault), although our arming at "
        f"{ours['arm_time']:g} s means it cannot alarm earlier. But our filtered detector with its own noise-free "
        f"threshold ({noise_free['threshold']:.3g}) "
        + (f"alarms at t = {_t(noise_free['detection_time'])} too" if math.isfinite(noise_free['detection_time'])
           else "does not alarm")
        + ": here neither detector works with a threshold from a noise-free run. What separates them is how much "
        f"the noise lifts the fault-free level: the thresholds calibrated on noisy runs are "
        f"{ours['threshold'] / noise_free['threshold']:.2g} times the noise-free sup for e0 and "
        f"{ours['raw_threshold'] / noise_free['raw_threshold']:.2g} times for y - xhat_1. The comparison "
        f"detector's threshold ({ours['raw_threshold']:.3g}) therefore sits on the noise level, depends on the "
        "noise amplitude of the calibration draws (docs/tuning.md), and "
        + (f"detects {ours['raw_detection_time'] - fault:.3f} s after the fault against {ours['delay']:.3f} s for e0."
           if math.isfinite(ours['raw_detection_time']) and ours['raw_detection_time'] >= fault and detected
           else "does not detect the fault cleanly here." if not math.isfinite(ours['raw_detection_time'])
           else f"alarms at t = {ours['raw_detection_time']:.3f} s, before the fault."))


def markdown(run_dir: Path, doc: dict, ours: dict, no_ftc: dict | None, noise_free: dict, figures: list[Path],
             design: dict | None) -> str:
    """report.md: the numbers beside the paper's, the figures, and the differences with their reasons."""
    lines = (_numbers_table(run_dir, doc, ours, no_ftc, noise_free) + _figure_list(figures)
             + ["", "## Differences, and why", ""] + _differences(ours, noise_free, design))
    return "\n".join(lines) + "\n"


def _json_safe(v):
    if isinstance(v, dict):
        return {k: _json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_safe(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def write_report(out: Path, run_dir: Path, doc: dict, ftc: RunData, no_ftc: RunData | None,
                 design: dict | None) -> list[Path]:
    """The figures, report.md and report.json of ``ftc`` (and ``no_ftc``) into ``out``; returns the figures.
    ``doc``: the run directory's summary.json (or {}); ``design``: the paper preset's design-check numbers."""
    ours = run_numbers(ftc)
    theirs = run_numbers(no_ftc) if no_ftc is not None else None
    noise_free = noise_free_thresholds(ftc)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")          # matplotlib's glyph warnings are not the user's concern
        figures = write_figures(out, ftc, no_ftc)
        figures.insert(-1, comparison_figure(out / "fig13-15_comparison_inputs.png", ftc, noise_free))
    write_text_aside(out / "report.md", markdown(run_dir, doc, ours, theirs, noise_free, figures, design))
    numbers = {"paper": PAPER, "ftc": ours, "no_ftc": theirs, "noise_free": noise_free, "design_paper": design,
               "summary": summary(ftc)}
    write_text_aside(out / "report.json", json.dumps(_json_safe(numbers), indent=1, allow_nan=False) + "\n")
    return figures
