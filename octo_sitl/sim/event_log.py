"""The plant's event log: one line per noteworthy event (wall-clock stamp, sim time in s, kind,
text) to events.log and/or stderr, and kept in memory so tests can wait on events."""

from __future__ import annotations

import sys
import threading
import time
from collections import deque
from datetime import datetime
from pathlib import Path
from typing import TextIO


class EventLog:
    """Timestamped events to a file and/or a stream; kept in memory for tests (`records`)."""

    def __init__(self, path: Path | None = None, echo: TextIO | None = sys.stderr,
                 keep: int = 10000) -> None:
        self._file = open(path, "a", buffering=1) if path is not None else None  # noqa: SIM115
        self._echo = echo
        self.records: deque[tuple[str, str, float | None]] = deque(maxlen=keep)
        self._cond = threading.Condition()

    def emit(self, kind: str, text: str, sim_time: float | None = None) -> None:
        """Record one event of `kind` at sim time `sim_time` (s)."""
        stamp = datetime.now().isoformat(timespec="milliseconds")
        sim = f" sim={sim_time:.3f}s" if sim_time is not None else ""
        line = f"{stamp}{sim} {kind}: {text}"
        with self._cond:
            self.records.append((kind, text, sim_time))
            self._cond.notify_all()
        if self._file is not None:
            self._file.write(line + "\n")
        if self._echo is not None:
            print(line, file=self._echo, flush=True)

    def count(self, kind: str) -> int:
        """Number of recorded events of `kind`."""
        with self._cond:
            return sum(1 for k, _, _ in self.records if k == kind)

    def wait_for(self, kind: str, timeout: float, count: int = 1) -> bool:
        """Block until `count` events of `kind` were recorded (False after `timeout` s)."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while sum(1 for k, _, _ in self.records if k == kind) < count:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            return True

    def close(self) -> None:
        """Close the file."""
        if self._file is not None:
            self._file.close()
            self._file = None
