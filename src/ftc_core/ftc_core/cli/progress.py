"""A progress bar for the console tools' long loops (reading bags, sweeps, simulation batches)."""

from __future__ import annotations

import sys
import time


class ProgressBar:
    """A one-line progress bar on stderr, only on a terminal: ``bar(done, total)`` shows done/total (in
    ``unit``), the elapsed time and the ETA from the rate so far; at most 10 redraws a second."""

    def __init__(self, label: str, enabled: bool = True, stream=None, unit: str = ""):
        self.label = label
        self.unit = unit
        self.stream = stream or sys.stderr
        self.enabled = enabled and self.stream.isatty()
        self.started = time.monotonic()
        self.drawn = -1.0
        self.shown = False

    def __call__(self, done: float, total: float) -> None:
        if not self.enabled or total <= 0:
            return
        now = time.monotonic()
        if now - self.drawn < 0.1 and done < total:
            return
        self.drawn = now
        width = 30
        filled = int(width * min(done / total, 1.0))
        elapsed = now - self.started
        eta = f"ETA {elapsed * (total - done) / done:6.1f} s" if 0 < done < total else " " * 12
        unit = f" {self.unit}" if self.unit else ""
        print(f"\r  {self.label} [{'#' * filled}{'.' * (width - filled)}] {int(done)}/{int(total)}{unit} "
              f"{elapsed:6.1f} s {eta}", end="", file=self.stream, flush=True)
        self.shown = True

    def done(self) -> None:
        if self.shown:
            print(file=self.stream, flush=True)
            self.shown = False
