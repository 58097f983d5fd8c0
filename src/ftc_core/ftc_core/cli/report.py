"""ftc-report: the paper's Fig. 1-16 analogues and a Markdown summary beside the paper's numbers.

Reads a run directory as ftc-launch writes it (``ftc/`` bag, optionally ``no_ftc/`` and
``summary.json``), or with --simulate makes one with the offline simulator first. Every number in the
summary is computed from the recordings (and, for the comparison detector's noise-free threshold, from
one extra fault-free simulation without measurement noise); only the paper's stated values are quoted.
"""

from __future__ import annotations

import json
import math
import sys
import warnings
from pathlib import Path

import numpy as np

from ftc_core.analysis import tuning
from ftc_core.analysis.figures import envelope, write_figures
from ftc_core.cli.common import ArgumentParser, load_or_exit, output_directory, positive_float, yaml_file
from ftc_core.cli.tune import one_line_warnings
from ftc_core.graph.exit_codes import EXIT_BAD_INPUT, EXIT_DIVERGED
from ftc_core.parameters.schema import ParameterError, load_parameter_file
from ftc_core.recording.runs import RunData, load_run, summary, write_run_bag
from ftc_core.scheme.simulation import simulate

# What the paper states (Sec. 4): fault at 20 s, detected "at around 22s with the threshold P_th = 0.04"
# (Fig. 9); the method of [31] "detected for the fault" at 2.5 s (Fig. 16), its states divergent (Fig. 13-15).
PAPER = {"fault_time": 20.0, "detection_time": 22.0, "threshold": 0.04, "raw_detection_time": 2.5}


def simulate_run_dir(run_dir: Path, params_path: str, duration: float | None) -> None:
    """The ftc-launch layout from the offline simulator: ftc/ and no_ftc/ bags and summary.json."""
    params = load_or_exit(params_path, "ftc-report", **({"duration": duration} if duration is not None else {}))
    run_dir.mkdir(parents=True, exist_ok=True)
    docs = {}
    for label, ftc in (("ftc", True), ("no_ftc", False)):
        p = params.with_overrides(ftc_enabled=ftc)
        print(f"  simulating '{label}' ({p['plant_sim']['duration']:g} s) ...", flush=True)
        result = simulate(p, ftc=ftc)
        if result.diverged:
            print(f"ftc-report: the '{label}' run diverged: {result.divergence}", file=sys.stderr)
            raise SystemExit(EXIT_DIVERGED)
        run = RunData.from_sim(result, 0, p)
        write_run_bag(run_dir / label, run)
        docs[label] = dict(result.summary(), params=params_path, mode="offline simulator", ftc=ftc,
                           bag=str(run_dir / label))
    main_doc = dict(docs["ftc"], no_ftc=docs["no_ftc"])
    (run_dir / "summary.json").write_text(json.dumps(main_doc, indent=2, allow_nan=False) + "\n")


def _first_time(t: np.ndarray, mask: np.ndarray) -> float:
    return float(t[int(np.argmax(mask))]) if mask.any() else math.nan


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
        "P_below_threshold_again": _first_time(t, after & (P <= th)),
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
    fig.savefig(path)
    return path


def _t(v: float, unit: str = " s", spec: str = ".3f") -> str:
    return "none" if v is None or not math.isfinite(v) else f"{v:{spec}}{unit}"


def markdown(run_dir: Path, doc: dict, ours: dict, no_ftc: dict | None, noise_free: dict, figures: list[Path],
             out: Path, design: dict | None) -> str:
    fault, det = ours["fault_time"], ours["detection_time"]
    detected = math.isfinite(det)
    ratio = PAPER["threshold"] / ours["threshold"]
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
    lines += [
        "| control input | bounded (Fig. 12; no number stated) | "
        f"max abs u from t_arm on = {ours['max_abs_u_after_arm']:.3g}; "
        f"u(0) = {ours['u0']:.3g} |",
        "| method of [31]: states diverge (Fig. 13-15) | shown | not reproduced: its observer is not implemented; "
        "`fig13-15` shows the comparison detector's input instead |",
        "",
        "## Figures",
        "",
    ]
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
    for p in figures:
        lines.append(f"- [{captions.get(p.name, p.name)}]({p.name})")
    lines += ["", "## Differences, and why", ""]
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
            f"about {design['explicit_step']:.2g} s. This run uses the practical preset's constants (readings.md).")
    else:
        lines.append("- **The paper's example does not run as printed** (readings.md; `ftc-design --params "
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
            "(readings.md).")
    lines.append(
        f"- **The comparison detector.** It is (40) applied to y - xhat_1 of our observer, without the output "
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
        "noise amplitude of the calibration draws (readings.md), and "
        + (f"detects {ours['raw_detection_time'] - fault:.3f} s after the fault against {ours['delay']:.3f} s for e0."
           if math.isfinite(ours['raw_detection_time']) and ours['raw_detection_time'] >= fault and detected
           else "does not detect the fault cleanly here." if not math.isfinite(ours['raw_detection_time'])
           else f"alarms at t = {ours['raw_detection_time']:.3f} s, before the fault."))
    lines.append(
        "- **Fig. 13-15.** The paper shows the states of the method of [31] diverging. We do not implement that "
        "method, so we do not show diverging states; the figure shows the inputs of the two detectors instead.")
    return "\n".join(lines) + "\n"


def _json_safe(v):
    if isinstance(v, dict):
        return {k: _json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_safe(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _design_numbers(path: Path | None) -> dict | None:
    if path is None or not path.exists():
        return None
    from ftc_core.cli.design import design_report
    try:
        report = design_report(load_parameter_file(path))
    except ParameterError:
        return None
    return {"path": str(path), "max_re_error": float(np.max(np.real(report.eig_error_nominal))),
            "largest_gain": float(report.largest_gain), "explicit_step": float(report.explicit_step_estimate)}


def main(argv=None) -> int:
    ap = ArgumentParser(prog="ftc-report", description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dir", type=output_directory, help="run directory (ftc/ bag, optionally no_ftc/ and summary.json)")
    ap.add_argument("--out", type=output_directory, help="report directory (default RUN_DIR/report)")
    ap.add_argument("--simulate", action="store_true", help="make the run directory with the offline simulator first")
    ap.add_argument("--params", type=yaml_file, help="--simulate: the parameter file")
    ap.add_argument("--duration", type=positive_float, help="--simulate: run length [s] (default: the file's)")
    ap.add_argument("--paper-params", type=yaml_file, help="the paper preset, for its design-check numbers "
                                           "(default: paper.yaml beside the run's parameter file, if any)")
    args = ap.parse_args(argv)
    if args.simulate and not args.params:
        ap.error("--simulate needs --params")
    one_line_warnings("ftc-report")
    run_dir = Path(args.run_dir)
    out = Path(args.out) if args.out else run_dir / "report"
    if args.simulate:
        print(f"ftc-report: simulating {args.params} into {run_dir}", flush=True)
        simulate_run_dir(run_dir, args.params, args.duration)
    try:
        ftc = load_run(run_dir / "ftc")
        no_ftc = load_run(run_dir / "no_ftc") if (run_dir / "no_ftc").exists() else None
    except (FileNotFoundError, ValueError) as exc:
        print(f"ftc-report: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if ftc.params is None:
        print(f"ftc-report: error: {ftc.path} records no parameters", file=sys.stderr)
        return EXIT_BAD_INPUT
    doc = json.loads((run_dir / "summary.json").read_text()) if (run_dir / "summary.json").exists() else {}
    print(f"ftc-report: {run_dir} -> {out}", flush=True)
    ours = run_numbers(ftc)
    theirs = run_numbers(no_ftc) if no_ftc is not None else None
    print("  noise-free fault-free run for the comparison thresholds ...", flush=True)
    noise_free = noise_free_thresholds(ftc)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")          # matplotlib's glyph warnings are not the user's concern
        figures = write_figures(out, ftc, no_ftc)
        figures.insert(-1, comparison_figure(out / "fig13-15_comparison_inputs.png", ftc, noise_free))
    paper_params = Path(args.paper_params) if args.paper_params else (
        Path(doc["params"]).with_name("paper.yaml") if doc.get("params") else None)
    design = _design_numbers(paper_params)
    text = markdown(run_dir, doc, ours, theirs, noise_free, figures, out, design)
    (out / "report.md").write_text(text)
    numbers = {"paper": PAPER, "ftc": ours, "no_ftc": theirs, "noise_free": noise_free, "design_paper": design,
               "summary": summary(ftc)}
    (out / "report.json").write_text(json.dumps(_json_safe(numbers), indent=1, allow_nan=False) + "\n")
    print(f"  figures: {', '.join(p.name for p in figures)}")
    print(f"  summary: {out / 'report.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
