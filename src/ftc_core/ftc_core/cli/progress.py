"""A progress bar for the console tools' long loops (reading bags, sweeps, simulation batches)."""

from __future__ import annotations

import sys
import time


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
