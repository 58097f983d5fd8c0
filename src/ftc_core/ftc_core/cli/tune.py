"""ftc-tune: pick the detector's window T and threshold P_th offline from recorded runs.

The runs are labelled from their recorded ground truth (/ftc/plant/fault). For every window, P(t)
of (40) is recomputed from the recorded e0 (or, with --reobserve, from the observer rerun over the
recorded y, u and decision with other observer constants); P_th is the sup over the fault-free runs
after t_arm (times 1 + margin), and the faulty runs give the detection delays. Output: a table, a
JSON document, a diagnoser parameter snippet for the chosen setting and PNG plots.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import warnings
from pathlib import Path
from typing import Sequence

import numpy as np

from ftc_core.analysis import tuning
from ftc_core.cli.common import (
    ArgumentParser,
    apply_settings,
    existing_path,
    load_or_exit,
    non_negative_float,
    output_directory,
    output_file,
    positive_float,
    yaml_file,
)
from ftc_core.graph.exit_codes import EXIT_BAD_INPUT
from ftc_core.parameters.schema import ParameterError
from ftc_core.recording.reader import TopicNotFoundError

DEFAULT_WINDOWS = "0.25,0.5,1,2"


class ProgressBar:
    """A one-line progress bar on stderr (only on a terminal): ``bar(done, total)``."""

    def __init__(self, label: str, enabled: bool = True, stream=None):
        self.label = label
        self.stream = stream or sys.stderr
        self.enabled = enabled and self.stream.isatty()
        self.started = time.monotonic()
        self.shown = False

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled or total <= 0:
            return
        width = 30
        filled = int(width * done / total)
        elapsed = time.monotonic() - self.started
        print(f"\r  {self.label} [{'#' * filled}{'.' * (width - filled)}] {done}/{total} {elapsed:5.1f} s",
              end="", file=self.stream, flush=True)
        self.shown = True

    def done(self) -> None:
        if self.shown:
            print(file=self.stream, flush=True)
            self.shown = False


def one_line_warnings(prog: str) -> None:
    """Warnings (a truncated bag, dropped steps) as one line naming the file, on stderr."""
    def show(message, category, filename, lineno, file=None, line=None):
        print(f"{prog}: warning: {message}", file=sys.stderr)
    warnings.showwarning = show


def parse_windows(text: str) -> list[float]:
    try:
        windows = [float(w) for w in text.split(",") if w.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--windows: expected numbers separated by commas, got {text!r}") from None
    if not windows or any(not (w > 0 and math.isfinite(w)) for w in windows):
        raise argparse.ArgumentTypeError(f"--windows: positive window lengths in seconds, got {text!r}")
    return windows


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
    from ftc_core.analysis.figures import envelope
    P = tuning.evaluation_series(signals, runs[0].dt, setting.window, tuning.recorded_max_window(runs))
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
    fig.savefig(path)
    return path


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
    fig.savefig(path)
    return path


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
    fig.savefig(path)
    return path


def write_plots(out: Path, runs, settings, chosen) -> list[Path]:
    signals = [r.e0 if chosen.detector == "e0" else r.raw_residual for r in runs]
    return [plot_runs(out / f"tune_P_T{chosen.window:g}.png", runs, chosen, signals),
            plot_delay_vs_window(out / "tune_delay_vs_window.png", settings),
            plot_tradeoff(out / "tune_tradeoff.png", settings, chosen)]


# ---------------------------------------------------------------------------------------------


def tune(runs: Sequence[tuning.TuningRun], *, windows: Sequence[float], arm_time: float | None, margin: float,
         raw: bool, choose: float | None, out: Path, json_path: str | None, plots: bool, quiet: bool,
         source: str, stream=None) -> dict:
    """Sweep, print the table, write the JSON, the diagnoser snippet and the plots; returns the JSON document."""
    stream = stream or sys.stdout
    say = lambda *a: print(*a, file=stream, flush=True)       # noqa: E731
    free = [r for r in runs if not r.faulty]
    faulty = [r for r in runs if r.faulty]
    arms = {r.arm_time for r in runs} if arm_time is None else {arm_time}
    fault_times = [r.fault_time for r in faulty]
    say(f"ftc-tune: {len(runs)} runs ({source}): {len(free)} fault-free, {len(faulty)} faulty"
        + (f" (fault at {min(fault_times):.3g}-{max(fault_times):.3g} s)" if faulty else "")
        + f"; dt = {runs[0].dt:g} s; armed from {', '.join(f'{a:g}' for a in sorted(arms))} s"
        + f"{' (each run its own)' if arm_time is None and len(arms) > 1 else ''}; margin {margin:g}")
    bar = ProgressBar("sweep", not quiet)
    start = time.perf_counter()
    settings = tuning.sweep(runs, windows, arm_time=arm_time, margin=margin, raw=raw, progress=bar)
    bar.done()
    wall = time.perf_counter() - start
    chosen = tuning.choose(settings, choose)
    say(f"  {len(runs)} runs x {len({s.window for s in settings})} windows"
        + (" x 2 detectors" if raw else "") + f" in {wall:.2f} s")
    say("\n".join(table(settings, chosen)))
    say("  P_th = sup of P after t_arm over the fault-free runs" + (f" x (1 + {margin:g})" if margin else "")
        + "; false alarms: fault-free runs above it + faulty runs alarming before their fault;")
    say("  LOO: fault-free runs above the threshold set from the others (estimates false alarms on fresh draws)")
    if any(s.past_switch for s in settings):
        say("  past switch: detections later than the recorded run's own FTC switch; the recorded e0 there is the "
            "faulty-mode observer's, so those delays are not a closed loop's (record with FTC off to tune)")
    truncated = [r.path for r in runs if r.truncated]
    if truncated:
        say(f"  truncated bags (read up to their last complete chunk): {', '.join(truncated)}")
    raw_match = next((s for s in settings if s.detector == "raw" and s.window == chosen.window), None)
    snippet = tuning.diagnoser_snippet(
        chosen, raw_match, comment=f"ftc-tune: T = {chosen.window:g} s, P_th = sup of P after t_arm over "
                                   f"{len(free)} fault-free runs{f' x (1 + {margin:g})' if margin else ''}")
    out.mkdir(parents=True, exist_ok=True)
    (out / "diagnoser.yaml").write_text(snippet)
    say(f"  chosen: {chosen.detector}, T = {chosen.window:g} s"
        + ("" if choose is not None else " (fewest false alarms and leave-one-out false alarms, then misses, "
                                         "then the shortest delay)")
        + f"; parameter snippet {out / 'diagnoser.yaml'}:")
    say("    " + snippet.rstrip().replace("\n", "\n    "))
    doc = {"source": source, "runs": [{"path": r.path, "faulty": r.faulty,
                                        "fault_time": r.fault_time if math.isfinite(r.fault_time) else None,
                                        "arm_time": r.arm_time if math.isfinite(r.arm_time) else None,
                                        "steps": r.steps, "truncated": r.truncated} for r in runs],
           "windows": sorted({s.window for s in settings}), "margin": margin, "arm_time": arm_time,
           "settings": [s.to_dict() for s in settings],
           "chosen": {"detector": chosen.detector, "window": chosen.window, "threshold": chosen.threshold,
                      "arm_time": chosen.arm_time},
           "diagnoser_yaml": snippet, "wall_s": round(wall, 3)}
    json_file = Path(json_path) if json_path else out / "tuning.json"
    json_file.parent.mkdir(parents=True, exist_ok=True)
    json_file.write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
    say(f"  JSON: {json_file}")
    if plots:
        paths = write_plots(out, runs, settings, chosen)
        say(f"  plots: {', '.join(str(p) for p in paths)}")
    return doc


def main(argv=None) -> int:
    ap = ArgumentParser(prog="ftc-tune", description=__doc__.split("\n\n")[0])
    ap.add_argument("bags", nargs="+", type=existing_path, help="bags (.mcap, bag directories, or directories holding bags)")
    ap.add_argument("--windows", type=parse_windows, default=parse_windows(DEFAULT_WINDOWS),
                    help=f"windows T of (40) to try [s], comma-separated (default {DEFAULT_WINDOWS})")
    ap.add_argument("--arm-time", type=non_negative_float, help="t_arm [s] (default: each run's recorded one)")
    ap.add_argument("--margin", type=non_negative_float, default=0.0, help="P_th = sup * (1 + margin) (default 0)")
    ap.add_argument("--raw", action="store_true", help="also the comparison detector on y - xhat_1")
    ap.add_argument("--reobserve", action="store_true",
                    help="rerun the observer over the recorded y, u and decision instead of using the recorded e0")
    ap.add_argument("--params", type=yaml_file, help="--reobserve: the observer constants (default: the runs' recorded ones)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="--reobserve: override a constant, e.g. --set gamma0=0.8 --set 'kappa=[20.0, 5.0, 3.0, 0.2]'")
    ap.add_argument("--choose", type=positive_float, metavar="T", help="the window to write the snippet for (default: best)")
    ap.add_argument("--out", default="tuning", type=output_directory, help="output directory (default ./tuning)")
    ap.add_argument("--json", type=output_file, help="JSON path (default OUT/tuning.json)")
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--quiet", action="store_true", help="no progress bars")
    args = ap.parse_args(argv)
    if (args.params or args.set) and not args.reobserve:
        ap.error("--params and --set only apply with --reobserve")
    if args.choose is not None and not any(abs(w - args.choose) < 1e-9 for w in args.windows):
        args.windows.append(args.choose)
    one_line_warnings("ftc-tune")
    try:
        paths = tuning.bag_paths(args.bags)
        bar = ProgressBar("reading", not args.quiet)
        runs = tuning.load_runs(paths, bar)
        bar.done()
        source = f"{len(paths)} bags"
        if args.reobserve:
            if args.params:
                params = load_or_exit(args.params, "ftc-tune")
            else:
                recorded = [r.params for r in runs]
                if any(p is None for p in recorded) or any(p["observer"] != recorded[0]["observer"] for p in recorded):
                    raise ValueError("--reobserve without --params needs every bag to record the same observer "
                                     "constants")
                params = recorded[0]
            params = apply_settings(params, args.set)
            bar = ProgressBar("observer replay", not args.quiet)
            runs = tuning.reobserved(runs, params, bar)
            bar.done()
            source += f", observer rerun with {args.params or 'the recorded constants'}" + (
                f" ({', '.join(args.set)})" if args.set else "")
        tune(runs, windows=args.windows, arm_time=args.arm_time, margin=args.margin, raw=args.raw,
             choose=args.choose, out=Path(args.out), json_path=args.json, plots=not args.no_plots,
             quiet=args.quiet, source=source)
    except (TopicNotFoundError, FileNotFoundError, ValueError, ParameterError) as exc:
        print(f"ftc-tune: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return 0


if __name__ == "__main__":
    sys.exit(main())
