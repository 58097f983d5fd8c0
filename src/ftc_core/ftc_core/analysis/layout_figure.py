"""The panels of a PlotJuggler layout (layouts/*.xml) drawn from a bag with matplotlib: what PlotJuggler
shows for that recording, where PlotJuggler is not installed.

    python -m ftc_core.analysis.layout_figure BAG LAYOUT OUT.png

Series are named the way PlotJuggler's ROS 2 parser names them: a JointState entry by its name
(`/topic/<name>/position`), a /diagnostics status value by hardware id and status name
(`/diagnostics/<hardware_id>/<name>/level`), any other field by its path (`/topic/data`). Time is the
bag's log time, which the recorder sets to the simulated time.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from xml.etree import ElementTree

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ftc_core.recording.codec import deserialize
from ftc_core.recording.reader import BagReader


def layout_panels(layout: Path) -> list[tuple[str, list[tuple[str, str]]]]:
    """[(panel title, [(curve name, colour)])] in the layout's order."""
    root = ElementTree.parse(layout).getroot()
    return [(area.get("name", ""), [(c.get("name"), c.get("color") or None) for c in area.iter("curve")])
            for area in root.iter("DockArea")]


def _samples(msg, topic: str):
    """(series name, value) pairs of one decoded message, numeric values only."""
    if hasattr(msg, "status"):                           # DiagnosticArray
        for status in msg.status:
            base = f"{topic}/{status.hardware_id}/{status.name}" if status.hardware_id else f"{topic}/{status.name}"
            yield f"{base}/level", float(status.level)
    elif hasattr(msg, "name") and hasattr(msg, "effort"):  # JointState
        for field in ("position", "velocity", "effort"):
            for name, value in zip(msg.name, getattr(msg, field)):
                yield f"{topic}/{name}/{field}", value
    elif hasattr(msg, "data") and isinstance(msg.data, (bool, int, float)):
        yield f"{topic}/data", float(msg.data)


def series_from_bag(bag: Path, wanted: set[str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{series name: (t [s], values)} for the wanted series found in the bag."""
    reader = BagReader(bag)
    topics = [t for t in reader.topics if any(w.startswith(t + "/") for w in wanted)]
    found: dict[str, tuple[list, list]] = {}
    for topic, log_time, data in reader.messages(topics):
        for name, value in _samples(deserialize(reader.topics[topic][0], data), topic):
            if name in wanted:
                ts, vs = found.setdefault(name, ([], []))
                ts.append(log_time * 1e-9)
                vs.append(value)
    return {name: (np.asarray(ts), np.asarray(vs, dtype=float)) for name, (ts, vs) in found.items()}


def draw(bag: Path, layout: Path, out: Path) -> Path:
    panels = layout_panels(layout)
    series = series_from_bag(bag, {name for _, curves in panels for name, _ in curves})
    fig = Figure(figsize=(9.0, 2.0 * len(panels)), constrained_layout=True)
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    end = max((t[-1] for t, _ in series.values()), default=0.0)
    for ax, (title, curves) in zip(axes, panels):
        for name, colour in curves:
            if name in series:
                t, v = series[name]      # a latched flag is held until the next sample, or the end
                ax.step(np.append(t, end), np.append(v, v[-1]), where="post", color=colour, lw=1.0, label=name)
        if "level" in title:
            ax.set_ylim(-0.2, 3.2)
            ax.set_yticks([0, 1, 2, 3], ["OK", "WARN", "ERROR", "STALE"])
        ax.set_title(title, fontsize=9, loc="left")
        ax.legend(fontsize=7, loc="upper right")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t [s] (simulated)")
    fig.savefig(out, dpi=110)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ftc_core.analysis.layout_figure", description=__doc__.split("\n\n")[0])
    ap.add_argument("bag", type=Path)
    ap.add_argument("layout", type=Path)
    ap.add_argument("out", type=Path)
    args = ap.parse_args(argv)
    try:
        print(draw(args.bag, args.layout, args.out))
    except (OSError, ValueError, ElementTree.ParseError) as exc:
        print(f"layout_figure: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
