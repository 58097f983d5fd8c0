"""The short human summary of one run, as ftc-sim and ftc-launch print it (from the summary's JSON keys)."""

from __future__ import annotations


def _fmt(value) -> str:
    return "n/a" if value is None else f"{value:.4g}"


def describe(summary: dict) -> list[str]:
    """The summary's lines: fault, detection (and its delay), the comparison detector, the control figures."""
    lines = []
    end = summary.get("run_end")
    if summary["fault_time"] is None:
        lines.append("  no fault injected")
    elif end is not None and summary["fault_time"] >= end:
        lines.append(f"  no fault injected: its time, {summary['fault_time']:.3f} s, is after the run's end "
                     f"({end:g} s)")
    else:
        lines.append(f"  fault injected at {summary['fault_time']:.3f} s")
    if summary["detection_time"] is None:
        lines.append(f"  no detection (P_th = {summary['threshold']:.6g})")
    else:
        delay = summary["detection_delay"]
        lines.append(f"  detected at {summary['detection_time']:.3f} s"
                     + (f" (delay {delay:.3f} s)" if delay is not None else "")
                     + f" with P_th = {summary['threshold']:.6g}"
                     + ("  ** FALSE ALARM **" if summary["false_alarm"] else ""))
    raw = summary["raw_detection_time"]
    lines.append(f"  comparison detector on y - xhat1 (P_th = {summary['raw_threshold']:.6g}): "
                 + ("no alarm" if raw is None else f"alarm at {raw:.3f} s"))
    if summary["rms_x1_last_10s"] is not None:
        window = summary.get("rms_x1_window_s", 10.0)
        over = ("the last 10 s" if window >= 10.0
                else f"the whole run ({window:g} s, shorter than the 10 s of the figure)")
        lines.append(f"  rms x1 over {over}: {summary['rms_x1_last_10s']:.4g}; "
                     f"max |u| after arming: {_fmt(summary['max_abs_u_after_arm'])}; u(0) = {_fmt(summary['u0'])}")
    return lines
