"""What ftc-tune writes besides the diagnoser snippet: the table of settings, the JSON document and the
plots (P of every run against the threshold, delay against the window, the trade-off over the threshold,
the operating curve: delay against the fault-free false-alarm rate with its interval, per window)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import numpy as np

from ftc_core.analysis import rates, tuning
from ftc_core.analysis.running_maxima import evaluation_series
from ftc_core.recording.aside import save_figure


def _fmt(v: float, spec: str = ".3f") -> str:
    return "-" if v is None or not math.isfinite(v) else format(v, spec)


def table(settings: Sequence[tuning.Setting], chosen: tuning.Setting | None) -> list[str]:
    show_switch = any(s.past_switch for s in settings)
    head = (f"  {'detector':<9}{'T [s]':>7}  {'P_th':<13}{'delay min / median / max [s]':<31}"
            f"{'misses':>8}{'false alarms':>14}{'LOO false alarms':>18}" + ("  past switch" if show_switch else ""))
    lines = [head]
    for s in settings:
        lo, med, hi = s.delay_stats()
        mark = " <" if s is chosen else ""
        nf, nff = len(s.faulty), len(s.fault_free)
        delays = f"{_fmt(lo)} / {_fmt(med)} / {_fmt(hi)}"
        lines.append(f"  {s.detector:<9}{s.window:>7g}  {s.threshold:<13.6g}{delays:<31}"
                     f"{f'{s.misses}/{nf}':>8}{f'{s.false_alarms}/{nf + nff}':>14}"
                     f"{f'{s.loo_false_alarms}/{nff}':>18}"
                     + (f"{f'{s.past_switch}/{nf}':>13}" if show_switch else "") + mark)
    return lines


def rates_table(settings: Sequence[tuning.Setting]) -> list[str]:
    """Per setting: the leave-one-out false-alarm rate (the fresh-draw estimate) and the miss rate with their
    95 % Clopper-Pearson intervals, the delay's median and 5-95 percentiles, and for a requested rate the
    Beta interval of its threshold's fresh-draw false-alarm probability."""
    requested = any(s.false_alarm_rate is not None for s in settings)
    lines = [f"  {'detector':<9}{'T [s]':>7}  {'LOO false-alarm rate [95 % CI]':<34}{'miss rate [95 % CI]':<34}"
             f"{'delay median [p5, p95] s':<27}" + ("fresh false-alarm prob. [95 %]" if requested else "")]
    for s in settings:
        r = s.rates()
        d = r["delay"]
        delay = "-" if d["median"] is None else f"{d['median']:.3f} [{d['p5']:.3f}, {d['p95']:.3f}]"
        line = (f"  {s.detector:<9}{s.window:>7g}  {rates.format_rate(r['leave_one_out']):<34}"
                f"{rates.format_rate(r['misses']):<34}{delay:<27}")
        if "fresh_exceedance" in r:
            e = r["fresh_exceedance"]
            line += f"{100 * e['expected']:.2f} % [{100 * e['ci_low']:.2f}, {100 * e['ci_high']:.2f}] %"
        lines.append(line)
    return lines


def tuning_document(runs: Sequence[tuning.TuningRun], settings: Sequence[tuning.Setting], chosen: tuning.Setting,
                    *, margin: float, arm_time: float | None, snippet: str, source: str, wall_s: float) -> dict:
    """The JSON document of ftc-tune: the runs, every setting and the chosen one with its snippet."""
    return {"source": source, "runs": [{"path": r.path, "faulty": r.faulty,
                                        "fault_time": r.fault_time if math.isfinite(r.fault_time) else None,
                                        "arm_time": r.arm_time if math.isfinite(r.arm_time) else None,
                                        "steps": r.steps, "truncated": r.truncated} for r in runs],
            "windows": sorted({s.window for s in settings}), "margin": margin, "arm_time": arm_time,
            "false_alarm_rate": chosen.false_alarm_rate,
            "settings": [s.to_dict() for s in settings],
            "chosen": {"detector": chosen.detector, "window": chosen.window, "threshold": chosen.threshold,
                       "arm_time": chosen.arm_time},
            "diagnoser_yaml": snippet, "wall_s": round(wall_s, 3)}


# ---------------------------------------------------------------------------------------------
# Plots


def _figure(rows: int = 1, height: float = 3.8, width: float = 9.0, sharex: bool = False):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(width, height), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=sharex, squeeze=False)[:, 0]
    for ax in axes:
        ax.grid(True, lw=0.4, alpha=0.5)
    return fig, axes


def plot_runs(path: Path, runs: Sequence[tuning.TuningRun], setting: tuning.Setting, signals) -> Path:
    """P(t) of every run against the threshold: fault-free runs over t, faulty runs over t - t_fault."""
    from ftc_core.analysis.figures import envelope  # matplotlib only when plotting
    P = evaluation_series(signals, runs[0].dt, setting.window, tuning.recorded_max_window(runs))
    fig, (top, bottom) = _figure(2, height=7.0)
    detections = dict(zip(setting.faulty, setting.detection_time))
    for run, p in zip(runs, P):
        if run.faulty:
            armed = run.t >= (run.arm_time if setting.arm_time is None else setting.arm_time)
            bottom.plot(*envelope(run.t[armed] - run.fault_time, p[armed]), lw=0.6, color="C1", alpha=0.6)
            det = detections[run.path]
            if math.isfinite(det):
                k = int(np.searchsorted(run.t, det))
                bottom.plot(det - run.fault_time, p[k], "o", ms=3, color="C2")
        else:
            top.plot(*envelope(run.t, p), lw=0.6, color="C0", alpha=0.6)
    arms = sorted({setting.arm_time} if setting.arm_time is not None else {r.arm_time for r in runs})
    for ax in (top, bottom):
        ax.axhline(setting.threshold, color="C3", ls="--", lw=1.3, label=f"$P_{{th}}$ = {setting.threshold:.4g}")
        ax.set_yscale("log")
    for a in arms[:1]:
        top.axvline(a, color="0.45", ls="-.", lw=0.9, label=f"armed, t = {a:g} s")
    bottom.axvline(0.0, color="C1", ls=":", lw=1.6, label="fault")
    name = "e_0" if setting.detector == "e0" else r"y-\hat{x}_1"
    top.set_title(f"{len(setting.fault_free)} fault-free runs: P(t) of ${name}$ over T = {setting.window:g} s "
                  f"(sup after arming = $P_{{th}}${f' / (1 + {setting.margin:g})' if setting.margin else ''})",
                  fontsize=10)
    top.set_xlabel("t [s]")
    lo, med, hi = setting.delay_stats()
    bottom.set_title(f"{len(setting.faulty)} faulty runs from t_arm on, aligned on their fault: detection delay "
                     f"{_fmt(lo)} / {_fmt(med)} / {_fmt(hi)} s (min / median / max), {setting.misses} missed",
                     fontsize=10)
    bottom.set_xlabel(r"t - $t_{fault}$ [s]")
    for ax in (top, bottom):
        ax.set_ylabel("P")
        ax.legend(loc="upper right", fontsize=8, framealpha=0.85)
    return save_figure(fig, path)


def plot_delay_vs_window(path: Path, settings: Sequence[tuning.Setting]) -> Path:
    fig, (ax,) = _figure(height=3.8)
    for detector, color, label in (("e0", "C0", "filtered detector ($e_0$)"),
                                   ("raw", "C3", r"comparison ($y-\hat{x}_1$)")):
        own = [s for s in settings if s.detector == detector]
        if not own:
            continue
        T = np.array([s.window for s in own])
        stats = np.array([s.delay_stats() for s in own])
        ax.errorbar(T, stats[:, 1], yerr=[stats[:, 1] - stats[:, 0], stats[:, 2] - stats[:, 1]], fmt="o-",
                    color=color, capsize=4, label=f"{label}: median, min-max")
        for s, t, m in zip(own, T, stats[:, 1]):
            if s.misses or s.false_alarms:
                ax.annotate(f"{s.misses} missed, {s.false_alarms} false", (t, m), fontsize=7,
                            textcoords="offset points", xytext=(4, 4))
    windows = sorted({s.window for s in settings})
    ax.set_xscale("log")
    ax.set_xticks(windows, [f"{w:g}" for w in windows])
    ax.minorticks_off()
    ax.set_xlabel("window T [s]")
    ax.set_ylabel("detection delay [s]")
    ax.legend(loc="best", fontsize=8)
    ax.set_title("Detection delay against the window T (P_th = sup over the fault-free runs)", fontsize=10)
    return save_figure(fig, path)


def plot_tradeoff(path: Path, settings: Sequence[tuning.Setting], chosen: tuning.Setting) -> Path:
    fig, (ax,) = _figure(height=4.2)
    for i, s in enumerate(settings):
        pts = [p for p in s.tradeoff if p["delay_median"] is not None]
        if not pts:
            continue
        style = "-" if s.detector == "e0" else "--"
        x = [100 * p["false_alarm_rate"] for p in pts]
        ax.plot(x, [p["delay_median"] for p in pts], style, marker=".", color=f"C{i % 10}",
                label=f"{s.detector}, T = {s.window:g} s")
        at = next(p for p in s.tradeoff if p["threshold"] == s.threshold)
        if at["delay_median"] is not None:
            ax.plot(100 * at["false_alarm_rate"], at["delay_median"], "s" if s is chosen else "o",
                    ms=8 if s is chosen else 5, color=f"C{i % 10}", mfc="none" if s is not chosen else None)
    ax.set_xlabel("false alarms [% of runs] (fault-free runs above P_th, faulty runs alarming before the fault)")
    ax.set_ylabel("median detection delay [s]")
    ax.legend(loc="best", fontsize=8, ncol=2)
    ax.set_title("Trade-off over the threshold (marker: P_th = sup over the fault-free runs; square: chosen)",
                 fontsize=10)
    return save_figure(fig, path)


def plot_operating_curve(path: Path, settings: Sequence[tuning.Setting], chosen: tuning.Setting) -> Path:
    """Per window: median delay (band: 5-95 percentiles) against the fault-free runs' false-alarm rate,
    with its 95 % interval as horizontal bars, over the threshold (the detector's operating curve)."""
    fig, (ax,) = _figure(height=4.4)
    for i, s in enumerate(x for x in settings if x.detector == chosen.detector):
        lowest = {}                              # per alarm count, the lowest threshold: the fastest detection
        for p in s.tradeoff:
            if p["delay_median"] is not None:
                count = p["fault_free"]["count"]
                if count not in lowest or p["threshold"] < lowest[count]["threshold"]:
                    lowest[count] = p
        pts = [lowest[c] for c in sorted(lowest)]
        if not pts:
            continue
        n = pts[0]["fault_free"]["runs"]
        floor = 0.5 / n                          # a zero rate drawn at half a run on the log axis
        x = np.array([max(p["fault_free"]["rate"], floor) for p in pts])
        lo = np.array([max(p["fault_free"]["ci_low"], floor) for p in pts])
        hi = np.array([p["fault_free"]["ci_high"] for p in pts])
        med = np.array([p["delay_median"] for p in pts])
        color = f"C{i % 10}"
        ax.errorbar(x, med, xerr=[x - lo, np.maximum(hi - x, 0)], fmt="o-", ms=3, lw=1, elinewidth=0.5,
                    color=color, label=f"T = {s.window:g} s")
        ax.fill_between(x, [p["delay_p5"] for p in pts], [p["delay_p95"] for p in pts], color=color, alpha=0.12)
        at = next(p for p in s.tradeoff if p["threshold"] == s.threshold)
        if at["delay_median"] is not None:
            ax.plot(max(at["fault_free"]["rate"], floor), at["delay_median"], "s", ms=9 if s is chosen else 6,
                    color=color, mfc="none")
    ax.set_xscale("log")
    ax.set_xlabel("false-alarm rate of the fault-free runs (bars: 95 % Clopper-Pearson; 0 drawn at 1/(2n))")
    ax.set_ylabel("detection delay [s] (median; band 5-95 %)")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(f"Operating curve of the {chosen.detector} detector over P_th (square: the setting's P_th)",
                 fontsize=10)
    fig.savefig(path)
    return path


def write_plots(out: Path, runs, settings, chosen) -> list[Path]:
    signals = [r.e0 if chosen.detector == "e0" else r.raw_residual for r in runs]
    return [plot_runs(out / f"tune_P_T{chosen.window:g}.png", runs, chosen, signals),
            plot_delay_vs_window(out / "tune_delay_vs_window.png", settings),
            plot_tradeoff(out / "tune_tradeoff.png", settings, chosen),
            plot_operating_curve(out / "tune_operating_curve.png", settings, chosen)]
