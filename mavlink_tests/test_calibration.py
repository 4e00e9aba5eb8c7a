"""MAV_CMD_PREFLIGHT_CALIBRATION on our autopilot and on real PX4 v1.15.4, by one pymavlink
client doing what MAVSDK's `calibration` example does: gyro, then at once the accelerometer,
then the level horizon. Both must answer the same (COMMAND_ACK results) and say the same
"[cal]" lines in the same order (PX4: src/modules/commander/Commander.cpp, gyro_calibration.cpp,
accelerometer_calibration.cpp, level_calibration.cpp; measured on PX4 v1.15.4 SITL: the gyro
takes 1.06 s, an accelerometer request at once after it is TEMPORARILY_REJECTED, a later one
runs and fails after 26 s with "timeout: no motion" since nobody turns the vehicle over).

The busy window after a procedure's last line is PX4's mechanism, not a race: the worker
sleeps 600 ms after it (gyro_calibration.cpp, accelerometer_calibration.cpp,
level_calibration.cpp: px4_usleep(600000), "give this message enough time to propagate"),
worker_thread.cpp marks it finished only when it returns, and Commander.cpp's next loop pass
(checkWorkerThread, every 10 ms) makes it idle. Both autopilots must reject for about that
long after "calibration done: gyro" and accept after it (sim time: the ATTITUDE stamps).
PX4 v1.15.4 measured 580-592 ms from the client's receipt of the line to the first ACCEPTED
(tools/calibration_busy.py, 6 runs at load 9.6; 588-628 ms in 5 runs at load 17 with two busy
loops beside).

PX4's gyro calibration compares the mean of its 250 samples with the median of the last 9
and retries the whole run when they differ by more than 0.6 deg/s ("motion, retrying..",
without the "[cal]" prefix: gyro_calibration.cpp, do_gyro_calibration). On our noisy gyro it
did so once in the suite at load 15 (which samples PX4 reads depends on its scheduling). Ours
replays PX4's nominal run and never retries: a PX4 retry is taken out of its lines before
they are compared, and printed.
"""

from __future__ import annotations

import re
import time
from concurrent.futures import ThreadPoolExecutor

from pymavlink import mavutil  # noqa: E402  (after the project's imports, as elsewhere)
from real_px4 import OurSitl, Px4Sitl, px4_instance

from octo_sitl.autopilot.interface import CommandResult

GYRO, ACCEL, LEVEL = (1, 0, 0, 0, 0, 0, 0), (0, 0, 0, 0, 1, 0, 0), (0, 0, 0, 0, 2, 0, 0)
TIMEOUT = 90.0  # wall s for one step, generous for a loaded machine
# s of sim time from "calibration done: gyro" to the first ACCEPTED: PX4's 600 ms sleep and
# commander pass, less the line's way to the client, plus the client's last round trip
BUSY_S = (0.5, 1.0)
MOTION_RETRY = "motion, retrying"  # PX4 gyro_calibration.cpp


def without_motion_retries(lines: list[str]) -> tuple[list[str], int]:
    """`lines` without PX4's gyro motion retries (each retried attempt's progress run and its
    "motion, retrying.." line), and how many there were; a progress line repeated at once is
    kept once (PX4's gyro loop says its progress on every pass that lands on a multiple of
    10 %, so a pass with few new samples repeats it: "<40>" twice, seen once)."""
    out: list[str] = []
    retries = 0
    for text in lines:
        if out and text == out[-1] and text.startswith("[cal] progress <"):
            continue
        if text.startswith(MOTION_RETRY):
            retries += 1
            starts = [i for i, t in enumerate(out) if t == "[cal] progress <0>"]
            del out[starts[-1] if starts else len(out):]
        else:
            out.append(text)
    return out, retries


class Client:
    """A ground station on the API link: heartbeats, commands, the "[cal]" lines it saw."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=245,
                                               source_component=190)
        assert self.conn.wait_heartbeat(timeout=240) is not None  # a cold start on a loaded machine
        self.cal: list[str] = []
        self._beat = 0.0
        self.sim_s = 0.0  # the autopilot's sim time, s: the last ATTITUDE stamp
        self.gyro_done_s: float | None = None  # sim s when "calibration done: gyro" came

    def _pump(self, timeout: float = 0.2):
        if time.monotonic() - self._beat > 1.0:
            self.conn.mav.heartbeat_send(6, 8, 0, 0, 0)
            self._beat = time.monotonic()
        m = self.conn.recv_match(type=["COMMAND_ACK", "STATUSTEXT", "ATTITUDE"], blocking=True,
                                 timeout=timeout)
        if m is not None and m.get_type() == "ATTITUDE":
            self.sim_s = m.time_boot_ms * 1e-3
        if m is not None and m.get_type() == "STATUSTEXT" and (
                m.text.startswith("[cal]") or m.text.startswith(MOTION_RETRY)):
            self.cal.append(m.text)
            if m.text.startswith("[cal] calibration done: gyro"):
                self.gyro_done_s = self.sim_s
        return m

    def command(self, params: tuple) -> int:
        self.conn.mav.command_long_send(self.conn.target_system, 1, 241, 0, *params)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            m = self._pump()
            if m is not None and m.get_type() == "COMMAND_ACK" and m.command == 241:
                return int(m.result)
        raise AssertionError("no COMMAND_ACK for PREFLIGHT_CALIBRATION")

    def until_text(self, start: str) -> None:
        deadline = time.monotonic() + TIMEOUT
        while not any(t.startswith(start) for t in self.cal):
            assert time.monotonic() < deadline, f"no {start!r}; saw {self.cal[-5:]}"
            self._pump()

    def until_accepted(self, params: tuple) -> None:
        deadline = time.monotonic() + TIMEOUT
        while self.command(params) != CommandResult.ACCEPTED:
            assert time.monotonic() < deadline, "calibration never accepted again"


def calibration_flow(port: int) -> tuple[list[int], list[str], float]:
    """(the gyro's and the at-once accelerometer's answers, the "[cal]" lines, sim s from
    "calibration done: gyro" to the accelerometer's ACCEPTED)."""
    c = Client(port)
    try:
        answers = [c.command(GYRO)]
        c.until_text("[cal] calibration done: gyro")
        answers.append(c.command(ACCEL))  # at once, as MAVSDK's example does
        c.until_accepted(ACCEL)
        busy = c.sim_s - c.gyro_done_s
        c.until_text("[cal] calibration failed: accel")
        c.until_accepted(LEVEL)
        c.until_text("[cal] calibration done: level")
        lines = [re.sub(r"\[-?[\d.]+ -?[\d.]+ -?[\d.]+\]", "[...]", t) for t in c.cal]
        return answers, lines, busy
    finally:
        c.conn.close()


def test_calibration_matches_px4(px4_build, tmp_path):
    """PX4 and ours side by side (both real time: the accelerometer's 26 s timeout once)."""
    with px4_instance() as n, Px4Sitl(px4_build, tmp_path / "px4", n) as px4_sitl, \
            px4_instance() as m, OurSitl(tmp_path / "ours", m) as our_sitl, \
            ThreadPoolExecutor(max_workers=1) as pool:
        ours_run = pool.submit(calibration_flow, our_sitl.api_port)
        px4_sitl.wait_console("Ready for takeoff", timeout=120)
        px4 = calibration_flow(px4_sitl.api_port)
        ours = ours_run.result(timeout=4 * TIMEOUT)
    print("PX4:", px4, "\nours:", ours)
    print(f"busy after 'calibration done: gyro': PX4 {px4[2] * 1e3:.0f} ms, ours "
          f"{ours[2] * 1e3:.0f} ms of sim time")
    assert px4[0] == [CommandResult.ACCEPTED, CommandResult.TEMPORARILY_REJECTED], px4[0]
    assert ours[0] == px4[0]
    for who, busy in (("PX4", px4[2]), ("ours", ours[2])):
        assert BUSY_S[0] <= busy <= BUSY_S[1], f"{who}: busy {busy:.3f} s after the gyro"
    px4_lines, retries = without_motion_retries(px4[1])
    if retries:
        print(f"PX4 retried its gyro calibration {retries} time(s) on motion")
    assert MOTION_RETRY not in " ".join(ours[1])
    assert without_motion_retries(ours[1])[0] == px4_lines


def test_a_px4_motion_retry_is_taken_out_whole():
    first = ["[cal] calibration started: 2 gyro"] + [f"[cal] progress <{k}>" for k in (0, 50)]
    done = [f"[cal] progress <{k}>" for k in (0, 50, 100)] + ["[cal] calibration done: gyro"]
    lines = first + ["[cal] progress <100>", "motion, retrying.."] + done
    assert without_motion_retries(lines) == (first[:1] + done, 1)
    assert without_motion_retries(first[:1] + done) == (first[:1] + done, 0)
    repeated = first[:1] + done[:1] + done[:1] + done[1:]
    assert without_motion_retries(repeated) == (first[:1] + done, 0)
