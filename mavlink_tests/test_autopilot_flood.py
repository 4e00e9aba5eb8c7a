"""Floods never freeze the lockstep loop: `octo-sitl plant` (real time) + `octo-sitl autopilot`
as processes, a ground station listening on the GCS port, and a flooder sending a mix of
65 kB datagrams of 0xFE, FTP ListDirectory / CalcFileCRC32 on the component metadata and
PARAM_SET at the rates of issue 20. Sim time must keep >= 90 % of its quiet speed measured in
the same test and the telemetry (ATTITUDE, sim-time stamped) must never pause more than 0.1 s
of sim time; the parameter saved last must be in the file after a normal stop.

Speed is judged by work, not wall time, so that a loaded machine does not decide it: the
autopilot process's CPU seconds per sim second (/proc/PID/stat) in the flood must be at most
the quiet figure / 0.9, or at most 0.9 (the autopilot then keeps real time on one core with
10 % to spare, so the real-time plant keeps its quiet speed). The wall-clock speeds are
printed too (on a quiet machine: 1.00 quiet, 0.98 in the flood).

In PX4 MAVLink input is parsed in its own thread and never stalls the controllers; ours runs in
the lockstep loop, so its input work per step is bounded instead (docs/autopilot.md). PX4
saves parameters deferred and rate-limited (src/lib/parameters/parameters.cpp
param_autosave: 300 ms after a change, at most every 2 s), and builds its metadata files
once.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import struct
import subprocess
import threading
import time
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402
from test_stack import free_port, processes  # noqa: E402

from octo_sitl.mavlink.gcs import ftp as F  # noqa: E402

WALL = 120.0


class Listener:
    """The GCS: records (wall s, sim ms) of every ATTITUDE and the STATUSTEXTs."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.2)
        self.mav = mavlink.MAVLink(None)
        self.mav.robust_parsing = True
        self.attitude: list[tuple[float, int]] = []
        self.texts: list[str] = []
        self.takeoff_alt: list[tuple[float, float]] = []  # (wall s, MIS_TAKEOFF_ALT echoed)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            now = time.monotonic()
            for m in self.mav.parse_buffer(data) or []:
                kind = m.get_type()
                if kind == "ATTITUDE":
                    self.attitude.append((now, m.time_boot_ms))
                elif kind == "STATUSTEXT":
                    self.texts.append(m.text)
                elif kind == "PARAM_VALUE" and m.param_id == "MIS_TAKEOFF_ALT":
                    self.takeoff_alt.append((now, m.param_value))

    def sim_ms(self) -> int:
        return self.attitude[-1][1] if self.attitude else -1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.sock.close()


def _rate(samples: list[tuple[float, int]], t0: float, t1: float) -> float:
    """Sim s per wall s of the ATTITUDE samples received in [t0, t1] wall."""
    inside = [s for s in samples if t0 <= s[0] <= t1]
    assert len(inside) >= 10, f"only {len(inside)} ATTITUDE in the window"
    (wa, sa), (wb, sb) = inside[0], inside[-1]
    return (sb - sa) * 1e-3 / (wb - wa)


def _cpu_s(pid: int) -> float:
    """CPU seconds (user + system) the process has used."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _sim_s(samples: list[tuple[float, int]], t0: float, t1: float) -> float:
    """Sim seconds the ATTITUDE stamps advanced over [t0, t1] wall."""
    inside = [s for s in samples if t0 <= s[0] <= t1]
    assert len(inside) >= 10, f"only {len(inside)} ATTITUDE in the window"
    return (inside[-1][1] - inside[0][1]) * 1e-3


def _ftp(mav: mavlink.MAVLink, seq: int, opcode: int, path: bytes) -> bytes:
    payload = struct.pack("<HBBBBBxI", seq, 0, opcode, len(path), 0, 0, 0) + path
    return mav.file_transfer_protocol_encode(0, 1, 1, list(payload.ljust(251, b"\0"))).pack(mav)


def _flood(sock: socket.socket, dest: tuple[str, int], seconds: float) -> dict[str, int]:
    """Issue 20's rates, interleaved over `seconds`: 64 datagrams of 65 kB of 0xFE, 1,000 FTP
    requests (ListDirectory / CalcFileCRC32 on the metadata), 10,000 PARAM_SET. Returns the
    counts sent and the last MIS_TAKEOFF_ALT value set."""
    mav = mavlink.MAVLink(None, srcSystem=200, srcComponent=190)
    junk = b"\xfe" * 65_000
    sent = {"junk": 0, "ftp": 0, "param_set": 0}
    ticks = 500
    start = time.monotonic()
    value = 0.0
    for k in range(ticks):
        if k % 7 == 0 and sent["junk"] < 64:
            sock.sendto(junk, dest)
            sent["junk"] += 1
        for j in range(2):
            if j == 0:
                frame = _ftp(mav, 2 * k, F.OP_LIST, b"etc/extras")
            else:
                frame = _ftp(mav, 2 * k + 1, F.OP_CRC32, b"etc/extras/parameters.json.xz")
            sock.sendto(frame, dest)
            sent["ftp"] += 1
        for j in range(20):
            value = 2.0 + ((k * 20 + j) % 1000) * 1e-3
            sock.sendto(mav.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", value, 9).pack(mav),
                        dest)
            sent["param_set"] += 1
        # pace: tick k ends at start + (k + 1) * seconds / ticks
        left = start + (k + 1) * seconds / ticks - time.monotonic()
        if left > 0:
            time.sleep(left)
    sent["last_value"] = value
    return sent


def test_flood_mix_keeps_sim_speed_and_telemetry_and_saves_params_at_exit(tmp_path):
    plant_port, gcs, gcs_local = free_port(socket.SOCK_STREAM), free_port(), free_port()
    listener = Listener(gcs)
    params = tmp_path / "params.json"
    try:
        with processes() as start:
            start("plant", "--port", str(plant_port), "--speed", "1", "--no-log", "--quiet",
                  "--once", "--log-dir", str(tmp_path / "plant"),
                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            ap = start("autopilot", "--plant-port", str(plant_port), "--gcs-port", str(gcs),
                       "--gcs-local-port", str(gcs_local), "--api-port", str(free_port()),
                       "--api-local-port", str(free_port()), "--params", str(params),
                       "--log-dir", str(tmp_path / "ap"), "--quiet",
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            deadline = time.monotonic() + WALL
            while listener.sim_ms() < 3000:  # booted, streaming, a few s of sim time
                assert time.monotonic() < deadline and ap.poll() is None, "no telemetry"
                time.sleep(0.05)
            q0, cq0 = time.monotonic(), _cpu_s(ap.pid)
            time.sleep(4.0)  # the quiet window, in this test (its length: wall clock)
            q1, cq1 = time.monotonic(), _cpu_s(ap.pid)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as fl:
                fl.bind(("127.0.0.1", 0))
                f0, cf0 = time.monotonic(), _cpu_s(ap.pid)
                sent = _flood(fl, ("127.0.0.1", gcs_local), 5.0)
                f1, cf1 = time.monotonic(), _cpu_s(ap.pid)
            time.sleep(0.5)  # the last samples of the flood window arrive
            quiet, flood = _rate(listener.attitude, q0, q1), _rate(listener.attitude, f0, f1)
            cpu_quiet = (cq1 - cq0) / _sim_s(listener.attitude, q0, q1)
            cpu_flood = (cf1 - cf0) / _sim_s(listener.attitude, f0, f1)
            window = [s for s in listener.attitude if q0 <= s[0] <= f1 + 0.5]
            gap_ms = max(b[1] - a[1] for a, b in zip(window, window[1:], strict=False))
            print(f"autopilot CPU s per sim s: quiet {cpu_quiet:.3f}, flood {cpu_flood:.3f}; "
                  f"wall-clock sim speed quiet {quiet:.3f}, flood {flood:.3f} "
                  f"({flood / quiet:.1%}); largest ATTITUDE gap {gap_ms} ms sim; sent {sent}")
            assert sent["junk"] == 64 and sent["ftp"] == 1000 and sent["param_set"] == 10_000
            assert cpu_flood <= max(cpu_quiet / 0.9, 0.9), (cpu_quiet, cpu_flood)
            assert gap_ms <= 100, gap_ms
            while time.monotonic() - listener.takeoff_alt[-1][0] < 1.0:  # the backlog done
                assert time.monotonic() < deadline
                time.sleep(0.1)
            applied = listener.takeoff_alt[-1][1]  # the value the autopilot has (echoed)
            ap.send_signal(signal.SIGINT)
            assert ap.wait(30) == 0
        # the value applied last is saved: deferred saves lose nothing at a normal exit (a
        # PARAM_SET the kernel dropped from a full socket buffer was never applied)
        assert json.loads(params.read_text())["MIS_TAKEOFF_ALT"] == pytest.approx(applied,
                                                                                abs=1e-6)
        print(f"last value sent {sent['last_value']:.3f}, applied and saved {applied:.3f}")
        events = (tmp_path / "ap" / "events.log").read_text()
        assert "MAVLink input over budget" in events  # the cut 0xFE datagrams, reported
        assert any("MAVLink input over budget" in t for t in listener.texts)
    finally:
        listener.close()
