"""A one-line progress display on a terminal; silent when the stream is not a TTY."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """Shows `label  12.5/30.0 s sim  [#####.....]  4.1x real time` once a run has taken
    longer than `delay` seconds of wall time, on a TTY only."""

    def __init__(self, label: str, stream: TextIO | None = None, delay: float = 2.0,
                 enabled: bool | None = None) -> None:
        self.label = label
        self.stream = stream or sys.stderr
        self.delay = delay
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.start = time.perf_counter()
        self.shown = False

    def __call__(self, t: float, duration: float) -> None:
        if not self.enabled:
            return
        elapsed = time.perf_counter() - self.start
        if elapsed < self.delay:
            return
        width = 30
        frac = min(1.0, t / duration) if duration > 0 else 1.0
        bar = "#" * int(frac * width) + "." * (width - int(frac * width))
        speed = t / elapsed if elapsed > 0 else 0.0
        self.stream.write(f"\r{self.label}  {t:6.2f}/{duration:.2f} s sim  [{bar}]  "
                          f"{speed:5.1f}x real time")
        self.stream.flush()
        self.shown = True

    def close(self) -> None:
        """End the progress line (if one was shown)."""
        if self.shown:
            self.stream.write("\n")
            self.stream.flush()
            self.shown = False
