"""Download ULog files from an autopilot over MAVLink's log protocol with plain pymavlink:
LOG_REQUEST_LIST -> LOG_ENTRY, then LOG_REQUEST_DATA -> LOG_DATA (90-byte chunks, re-requesting
any gap), LOG_REQUEST_END. The same script talks to real PX4 and to our autopilot.

    python mavlink_tests/log_download.py udpin:127.0.0.1:14541 --id 0 --out log.ulg [--max N]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

CHUNK = 90  # bytes, LOG_DATA.data


@dataclass
class LogEntry:
    id: int
    size: int  # bytes
    time_utc: int  # s


def byte_mismatch(got: bytes, want: bytes) -> str:
    """'' when `got` equals `want`; else one line: both sizes and the first differing offset
    (a test's message, instead of pytest's dump of two megabyte strings)."""
    if got == want:
        return ""
    n = min(len(got), len(want))
    first = next((i for i in range(n) if got[i] != want[i]), n)
    return (f"{len(got)} bytes against {len(want)} expected; first difference at byte {first} "
            f"(got {got[first:first + 8].hex() or 'end'}, expected "
            f"{want[first:first + 8].hex() or 'end'})")


def connect(url: str, timeout: float = 60.0):
    """A pymavlink connection that has seen the autopilot's heartbeat (component 1)."""
    conn = mavutil.mavlink_connection(url, source_system=246, source_component=190)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
        if m is not None and m.get_srcComponent() == 1 and m.type != 6:  # not a GCS
            conn.target_system, conn.target_component = m.get_srcSystem(), 1
            return conn
    conn.close()
    raise TimeoutError(f"no autopilot heartbeat on {url} within {timeout} s")


def list_logs(conn, timeout: float = 10.0) -> list[LogEntry]:
    """Every log the autopilot lists (LOG_REQUEST_LIST 0..0xffff)."""
    conn.mav.log_request_list_send(conn.target_system, conn.target_component, 0, 0xFFFF)
    entries: dict[int, LogEntry] = {}
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = conn.recv_match(type="LOG_ENTRY", blocking=True, timeout=0.5)
        if m is None:
            continue
        if m.num_logs == 0:
            return []
        entries[m.id] = LogEntry(m.id, m.size, m.time_utc)
        if len(entries) >= m.num_logs or m.id == m.last_log_num:
            break
    return [entries[k] for k in sorted(entries)]


def download(conn, entry: LogEntry, max_bytes: int | None = None,
             timeout: float = 300.0) -> bytes:
    """The first `max_bytes` (default: all) bytes of the log `entry`: one request for the
    rest of the file, then one per gap still missing after 0.3 s of silence."""
    size = entry.size if max_bytes is None else min(entry.size, max_bytes)
    buf = bytearray(size)
    have = bytearray(-(-size // CHUNK))  # 1 per received 90-byte chunk
    deadline = time.monotonic() + timeout
    missing = 0
    while missing >= 0:
        if time.monotonic() > deadline:
            raise TimeoutError(f"log {entry.id}: {have.count(1)} of {len(have)} chunks "
                               f"in {timeout} s")
        gap_end = have.find(1, missing)
        count = (size if gap_end < 0 else gap_end * CHUNK) - missing * CHUNK
        conn.mav.log_request_data_send(conn.target_system, conn.target_component, entry.id,
                                       missing * CHUNK, count)
        while True:
            m = conn.recv_match(type="LOG_DATA", blocking=True, timeout=0.3)
            if m is None:
                break  # silence: ask again for the first gap
            if m.id != entry.id or m.count == 0 or m.ofs % CHUNK or m.ofs >= size:
                continue
            n = min(m.count, size - m.ofs)
            buf[m.ofs:m.ofs + n] = bytes(m.data[:n])
            have[m.ofs // CHUNK] = 1
            if m.ofs + n >= size and have.find(0) < 0:
                break
        missing = have.find(0)
    conn.mav.log_request_end_send(conn.target_system, conn.target_component)
    return bytes(buf)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("url", help="pymavlink connection, e.g. udpin:127.0.0.1:14541")
    ap.add_argument("--id", type=int, default=None, help="log id (default: the last listed)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--max", type=int, default=None, help="bytes to fetch (default: all)")
    a = ap.parse_args(argv)
    conn = connect(a.url)
    try:
        logs = list_logs(conn)
        if not logs:
            print("no logs", file=sys.stderr)
            return 1
        entry = logs[-1] if a.id is None else next(e for e in logs if e.id == a.id)
        t0 = time.monotonic()
        data = download(conn, entry, a.max)
        dt = time.monotonic() - t0
        with open(a.out, "wb") as f:
            f.write(data)
        print(f"log {entry.id}: {len(data)} bytes in {dt:.1f} s "
              f"({len(data) / max(dt, 1e-9) / 1e3:.0f} kB/s)")
    finally:
        conn.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
