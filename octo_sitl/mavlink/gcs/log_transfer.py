"""MAVLink's log protocol, as PX4 v1.15 serves its ULog files
(src/modules/mavlink/mavlink_log_handler.cpp):

- LOG_REQUEST_LIST(start, end) -> one LOG_ENTRY per log in [start, end] (clamped): id (0-based,
  in the order of the log folders and files), num_logs, last_log_num (the last id of the
  range), time_utc (the file's modification time, s), size (bytes). With no logs: one
  LOG_ENTRY with num_logs 0. A list request ends a data transfer in progress.
- LOG_REQUEST_DATA(id, ofs, count) -> LOG_DATA chunks of up to 90 bytes from `ofs`, `count`
  bytes at most (clamped to the file's end); an offset at or past the end gets one LOG_DATA
  with count 0. An unknown id, or a data request before any list request, is ignored (PX4).
  A new request replaces the one in progress.
- LOG_REQUEST_END: stop and forget the listing. LOG_ERASE: delete every log.

The logs are the `*.ulg` files under `root` (the autopilot's run folder's log/, one folder per
day as PX4's logger makes them), and the log being written, as PX4 lists its open file: our
logger writes its file when the session ends, so `current()` (set by the runner) gives the
session's path and its bytes so far, taken when a list request comes (at most every
SNAPSHOT_S of wall time: a flood of list requests costs one snapshot). The transfer sends
at most `CHUNKS_PER_TICK` LOG_DATA per service() (per lockstep step), so it never holds up
the loop: 16 x 90 bytes per 4 ms step is 360 kB/s at real-time speed.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from octo_sitl.mavlink.gcs.core import Dispatch
from octo_sitl.mavlink.gcs.ids import mavlink
from octo_sitl.mavlink.gcs.transport import Link

CHUNK = 90  # bytes, LOG_DATA.data (MAVLINK_MSG_LOG_DATA_FIELD_DATA_LEN)
CHUNKS_PER_TICK = 16
ENTRIES_PER_TICK = 16
SNAPSHOT_S = 2.0  # wall s a snapshot of the log being written is reused


@dataclass
class _Listing:
    link: Link
    files: list[Path]
    next: int
    last: int


@dataclass
class _Transfer:
    link: Link
    id: int
    data: bytes
    offset: int
    remaining: int  # bytes still to send


def find_logs(root: Path | None) -> list[Path]:
    """The ULog files under `root` (folder by folder, file by file, in name order)."""
    if root is None or not root.is_dir():
        return []
    return sorted(p for p in root.glob("*/*.ulg") if p.is_file())


class LogTransfer:
    """LOG_REQUEST_LIST / LOG_REQUEST_DATA / LOG_REQUEST_END / LOG_ERASE on either link."""

    def __init__(self, ep: Dispatch, root: Path | None = None) -> None:
        self.ep = ep
        self.root = root  # the folder of the day folders (None: no logs)
        # the log being written: (path, bytes so far) or None (set by the runner)
        self.current: Callable[[], tuple[Path, bytes] | None] | None = None
        self._snapshot: tuple[float, Path, bytes] | None = None  # (wall, path, bytes)
        self._files: list[Path] | None = None  # the listing of the last list request
        self._listing: _Listing | None = None
        self._transfer: _Transfer | None = None
        self._open: tuple[int, bytes] | None = None  # (id, bytes) of the file last read
        self.bytes_sent = 0
        ep.on(mavlink.MAVLINK_MSG_ID_LOG_REQUEST_LIST, self._on_list)
        ep.on(mavlink.MAVLINK_MSG_ID_LOG_REQUEST_DATA, self._on_data)
        ep.on(mavlink.MAVLINK_MSG_ID_LOG_REQUEST_END, self._on_end)
        ep.on(mavlink.MAVLINK_MSG_ID_LOG_ERASE, self._on_erase)
        ep.ticks.append(self.tick)

    @property
    def busy(self) -> bool:
        return self._listing is not None or self._transfer is not None

    # -- requests

    def _on_list(self, lk: Link, m: mavlink.MAVLink_message) -> None:
        if not self.ep.for_us(lk, m):
            return
        self._transfer = self._open = None
        files = self._files = find_logs(self.root)
        snap = self._current_snapshot()
        if snap is not None and snap[0] not in files:
            files.append(snap[0])
        n = len(files)
        start, end = int(m.start), int(m.end)
        if n == 0:
            self._listing = None
            lk.emit(mavlink.MAVLink_log_entry_message(0, 0, 0, 0, 0))
            return
        first = min(start, n - 1)
        last = min(end, n - 1)
        if last < first:
            last = first
        self._listing = _Listing(lk, files, first, last)  # sent by tick(), this service()

    def _on_data(self, lk: Link, m: mavlink.MAVLink_message) -> None:
        if not self.ep.for_us(lk, m):
            return
        files = self._files
        if files is None or not 0 <= m.id < len(files):
            lk.stats.invalid += 1
            return
        self._listing = None
        if self._open is None or self._open[0] != m.id:
            snap = self._snapshot
            if snap is not None and snap[1] == files[m.id] and not files[m.id].is_file():
                self._open = (int(m.id), snap[2])
            else:
                try:
                    self._open = (int(m.id), files[m.id].read_bytes())
                except OSError:
                    lk.stats.invalid += 1
                    return
        data = self._open[1]
        ofs, count = int(m.ofs), int(m.count)
        remaining = max(0, min(count, len(data) - ofs))
        self._transfer = _Transfer(lk, int(m.id), data, ofs, remaining)  # sent by tick()

    def _current_snapshot(self) -> tuple[Path, bytes] | None:
        """The log being written and its bytes so far (a snapshot younger than SNAPSHOT_S
        is reused), or None."""
        if self.current is None:
            return None
        now = time.monotonic()
        snap = self._snapshot
        if snap is None or now - snap[0] > SNAPSHOT_S:
            got = self.current()
            if got is None:
                self._snapshot = None
                return None
            snap = self._snapshot = (now, got[0], got[1])
        return snap[1], snap[2]

    def _on_end(self, lk: Link, m: mavlink.MAVLink_message) -> None:
        if not self.ep.for_us(lk, m):
            return
        self._listing = self._transfer = None
        self._files = self._open = None

    def _on_erase(self, lk: Link, m: mavlink.MAVLink_message) -> None:
        if not self.ep.for_us(lk, m):
            return
        self._listing = self._transfer = None
        self._files = self._open = None
        for p in find_logs(self.root):
            try:
                p.unlink()
            except OSError:
                continue
            try:
                os.rmdir(p.parent)  # the day folder, once empty
            except OSError:
                pass

    # -- sending, bounded per service()

    def tick(self) -> None:
        if self._listing is not None:
            self._send_entries()
        if self._transfer is not None:
            self._send_data()

    def _send_entries(self) -> None:
        ls = self._listing
        assert ls is not None
        n = len(ls.files)
        snap = self._snapshot
        for _ in range(ENTRIES_PER_TICK):
            p = ls.files[ls.next]
            try:
                st = p.stat()
                size, mtime = st.st_size, int(st.st_mtime)
            except OSError:  # the log being written: its snapshot, stamped now
                size, mtime = (len(snap[2]), int(time.time())) if snap and snap[1] == p \
                    else (0, 0)
            ls.link.emit(mavlink.MAVLink_log_entry_message(
                ls.next, n, ls.last, mtime & 0xFFFFFFFF, size & 0xFFFFFFFF))
            if ls.next >= ls.last:
                self._listing = None
                return
            ls.next += 1

    def _send_data(self) -> None:
        t = self._transfer
        assert t is not None
        for _ in range(CHUNKS_PER_TICK):
            chunk = t.data[t.offset:t.offset + min(CHUNK, t.remaining)]
            t.link.emit(mavlink.MAVLink_log_data_message(
                t.id, t.offset & 0xFFFFFFFF, len(chunk), chunk.ljust(CHUNK, b"\0")))
            self.bytes_sent += len(chunk)
            t.offset += len(chunk)
            t.remaining -= len(chunk)
            if len(chunk) < CHUNK or t.remaining <= 0:
                self._transfer = None
                return
