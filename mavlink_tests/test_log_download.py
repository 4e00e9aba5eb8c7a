"""ULog logging and log download over MAVLink, on our autopilot and on real PX4 v1.15.4.

Our autopilot logs as PX4's logger does (src/modules/logger/logger.cpp: a file per arming with
SDLOG_MODE 0, under log/<date>/; logged_topics.cpp: the topics and intervals) and serves the
files as PX4's src/modules/mavlink/mavlink_log_handler.cpp does (LOG_REQUEST_LIST -> LOG_ENTRY,
LOG_REQUEST_DATA -> 90-byte LOG_DATA, LOG_REQUEST_END, LOG_ERASE). One flight (plant +
autopilot on PX4's ports, `real_px4.OurSitl`: arm, take off, hover, land, auto-disarm), then
the same log downloaded by a pymavlink script (log_download.py), by MAVProxy (`log list`,
`log download N FILE`) and by MAVSDK's log_files plugin: each byte-identical to the file on
disk. The same pymavlink script, MAVProxy and MAVSDK download real PX4's log
(`real_px4.Px4Sitl`; PX4 logging our topics at 1 Hz, so that the log is ~100 kB rather than
the default profile's 1.3 MB of this flight).
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import log_download as ld
import numpy as np
import pytest
from real_px4 import OurSitl, Px4Sitl, px4_instance
from test_real_px4_flight import Vehicle
from test_stack import free_port

from octo_sitl.ulog_topics import FORMATS

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

pyulog = pytest.importorskip("pyulog")
MAVPROXY = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent))
TIMEOUT = 180.0  # s wall, generous for a loaded machine
TAKEOFF_ALT = 2.5  # m

# The topics our autopilot logs (a subset of PX4's default set, same names and formats).
AUTOPILOT_TOPICS = {
    "vehicle_attitude", "vehicle_local_position", "vehicle_global_position",
    "vehicle_attitude_setpoint", "vehicle_rates_setpoint", "vehicle_local_position_setpoint",
    "trajectory_setpoint", "actuator_motors", "actuator_outputs", "sensor_combined",
    "vehicle_gps_position", "vehicle_status", "vehicle_land_detected", "battery_status",
    "failsafe_flags", "vehicle_angular_velocity", "home_position", "vehicle_control_mode",
    "actuator_armed", "vehicle_attitude_groundtruth", "vehicle_local_position_groundtruth",
    "vehicle_global_position_groundtruth", "vehicle_angular_velocity_groundtruth",
}


def arm_and_fly(v: Vehicle, *, hover_s: float = 3.0) -> None:
    """Arm, take off to TAKEOFF_ALT, hover, land; returns once disarmed (auto-disarm)."""
    assert v.conn.wait_heartbeat(timeout=TIMEOUT) is not None
    v.wait(lambda: v.t > 1.0, "telemetry", TIMEOUT)
    last = -10.0

    def armed() -> bool:
        nonlocal last
        if not v.armed and v.t - last > 1.0:
            v.command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            last = v.t
        return v.armed

    v.wait(armed, "arming", TIMEOUT)
    v.command(mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan,
              math.nan)
    v.wait(lambda: v.altitude > TAKEOFF_ALT - 0.2, "the take-off", TIMEOUT)
    t1 = v.t + hover_s
    v.wait(lambda: v.t >= t1, "the hover", TIMEOUT)
    v.command(mavutil.mavlink.MAV_CMD_NAV_LAND)
    v.wait(lambda: not v.armed, "landing and auto-disarm", TIMEOUT)


def read_csv(path: Path) -> dict[str, np.ndarray]:
    with open(path) as f:
        head = f.readline().strip().split(",")
    a = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {h: a[:, i] for i, h in enumerate(head)}


def mavproxy_download(port: int, out: Path, workdir: Path, modules: str | None = None,
                      target_system: int | None = None) -> tuple[str, list[str]]:
    """MAVProxy on a link: `log list`, then `log download N OUT` of the last log listed;
    returns its "Finished downloading" line and everything it printed. `modules`: MAVProxy's
    --default-modules (None: its default set, which fetches the parameters, the mission, the
    fence and the rally points; "log": the log module only). `target_system`: MAVProxy's
    --target-system (None: its default, 0, until it has heard the vehicle)."""
    extra = [] if modules is None else [f"--default-modules={modules}"]
    if target_system is not None:
        extra.append(f"--target-system={target_system}")
    mp = subprocess.Popen([MAVPROXY, f"--master=udpin:127.0.0.1:{port}",
                           f"--state-basedir={workdir}", *extra],
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                          stdin=subprocess.PIPE, text=True, cwd=workdir, start_new_session=True)
    lines: list[str] = []
    done = threading.Event()
    t_start = time.monotonic()

    def read() -> None:
        assert mp.stdout is not None
        for line in mp.stdout:
            lines.append(line.rstrip())
        done.set()
    reader = threading.Thread(target=read, daemon=True)
    reader.start()

    def wait_for(pred, what: str) -> str:
        deadline = time.monotonic() + TIMEOUT
        while time.monotonic() < deadline and not done.is_set():
            for ln in list(lines):
                if pred(ln):
                    return ln
            time.sleep(0.2)
        raise AssertionError(f"MAVProxy: no {what}: " + "\n".join(lines[-20:]))

    def say(command: str) -> None:
        assert mp.stdin is not None
        mp.stdin.write(command + "\n")
        mp.stdin.flush()

    try:
        if modules is None:
            wait_for(lambda ln: "Received" in ln and "parameters" in ln or "online system" in ln
                     or ln.startswith("AP: "), "connection")
            say("log list")
        else:  # no module announces the vehicle: ask until the autopilot answers
            deadline = time.monotonic() + TIMEOUT
            while not any(ln.startswith("Log ") and "numLogs" in ln for ln in lines):
                assert time.monotonic() < deadline and not done.is_set(), \
                    "MAVProxy: no LOG_ENTRY: " + "\n".join(lines[-20:])
                say("log list")
                time.sleep(1.0)
        entry = wait_for(lambda ln: ln.startswith("Log ") and "numLogs" in ln, "LOG_ENTRY")
        lines.append(f"(LOG_ENTRY {time.monotonic() - t_start:.1f} s after MAVProxy started)")
        last = int(entry.split()[5])  # "Log <id>  numLogs <n> lastLog <last> size <bytes>"
        wait_for(lambda ln: ln.startswith(f"Log {last} "), f"LOG_ENTRY of log {last}")
        say(f"log download {last} {out}")
        finished = wait_for(lambda ln: ln.startswith("Finished downloading"), "download")
    finally:
        # SIGTERM only asks its loop to stop, which waits on the console (stdin) for ever: a
        # second SIGTERM forces the exit ('Clean shutdown impossible, forcing an exit')
        for _ in range(2):
            mp.terminate()
            try:
                mp.wait(timeout=3)
                break
            except subprocess.TimeoutExpired:
                pass
        else:
            mp.kill()
            mp.wait(timeout=30)
    return finished, lines


def mavsdk_download(api_port: int, out: Path) -> tuple[list, float]:
    """MAVSDK (4.x native binding) log_files: get_entries, download_log_file of the last
    entry to `out`; returns the entries and the wall time of the download."""
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.log_files import LogFiles, LogFilesResult
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    m = Mavsdk(cfg)
    try:
        assert m.add_any_connection(f"udpin://127.0.0.1:{api_port}").name == "SUCCESS"
        system = m.first_autopilot(60.0)
        assert system is not None, "MAVSDK found no autopilot"
        lf = LogFiles(system)
        entries = lf.get_entries()
        assert entries
        result: list = []
        finished = threading.Event()

        def progress(res, data, _ud) -> None:
            if res != LogFilesResult.NEXT:
                result.append(res)
                finished.set()
        t0 = time.monotonic()
        lf.download_log_file_async(entries[-1], str(out), progress)
        assert finished.wait(TIMEOUT), "MAVSDK's download did not finish"
        dt = time.monotonic() - t0
        assert result == [LogFilesResult.SUCCESS], result
        return entries, dt
    finally:
        m.destroy()
        cfg.destroy()


def test_our_autopilot_logs_and_serves_its_ulog(tmp_path):
    """One flight on our autopilot, SDLOG_MODE 0 (set in its parameter file; PX4 SITL's
    startup sets 1, the board default is 0): one ULog file from arming to
    disarming under autopilot/log/<date>/, with PX4's topics and formats (pyulog reads it
    without corruption), the parameters, the operator messages; vehicle_local_position equals
    estimate.csv (float32) where both have a sample. Downloaded by pymavlink, MAVProxy and
    MAVSDK: byte-identical to the file."""
    gcs_port = free_port()
    run = tmp_path / "ours"
    run.mkdir()
    (run / "params.json").write_text('{"SDLOG_MODE": 0}')
    with px4_instance() as n, OurSitl(run, n, plant_args=["--speed", "2"],
                                      autopilot_args=["--gcs-port", str(gcs_port)]) as sitl:
        v = Vehicle(sitl.api_port)
        try:
            arm_and_fly(v)
            v.conn.target_system, v.conn.target_component = 1, 1
            t_end = v.t + 0.5
            v.wait(lambda: v.t >= t_end, "the log to be written")
            logs = ld.list_logs(v.conn)
            assert len(logs) == 1, logs
            t0 = time.monotonic()
            data = ld.download(v.conn, logs[0])
            dt_pymavlink = time.monotonic() - t0
        finally:
            v.close()
        files = sorted((run / "autopilot" / "log").glob("*/*.ulg"))
        assert len(files) == 1
        disk = files[0].read_bytes()
        assert logs[0].size == len(disk)
        assert not (diff := ld.byte_mismatch(data, disk)), diff
        latest = (run / "autopilot" / "log.ulg").read_bytes()
        assert not (diff := ld.byte_mismatch(latest, disk)), diff
        print(f"\npymavlink: {len(disk)} bytes in {dt_pymavlink:.2f} s "
              f"({len(disk) / dt_pymavlink / 1e3:.0f} kB/s)")

        if MAVPROXY is not None:
            out = tmp_path / "mavproxy.ulg"
            finished, _ = mavproxy_download(gcs_port, out, tmp_path)
            print(finished)
            assert not (diff := ld.byte_mismatch(out.read_bytes(), disk)), diff

        out = tmp_path / "mavsdk.ulg"
        entries, dt = mavsdk_download(sitl.api_port, out)
        assert [e.size_bytes for e in entries] == [len(disk)]
        assert not (diff := ld.byte_mismatch(out.read_bytes(), disk)), diff
        print(f"MAVSDK: {len(disk)} bytes in {dt:.2f} s")
        assert sitl.stop() == [0, 0], sitl.tail()

    u = pyulog.ULog(str(files[0]))
    assert not u.file_corruption
    names = {d.name for d in u.data_list}
    assert names == AUTOPILOT_TOPICS
    for name in names:  # PX4's formats, field by field
        f = u.message_formats[name]
        text = "".join(f"{t}[{k}] {nm};" if k else f"{t} {nm};" for t, k, nm in f.fields)
        assert text == FORMATS[name], name
    assert u.msg_info_dict["sys_name"] == "PX4"
    assert u.initial_parameters["SDLOG_MODE"] == 0
    assert "MPC_XY_P" in u.initial_parameters or len(u.initial_parameters) > 50
    texts = [m.message for m in u.logged_messages]
    assert any("Armed" in t or "armed" in t for t in texts), texts
    assert any("Disarmed" in t for t in texts), texts
    status = u.get_dataset("vehicle_status").data
    assert status["arming_state"][0] == 2 and status["arming_state"][-1] == 1  # armed..disarmed
    lpos = u.get_dataset("vehicle_local_position").data
    assert np.all(np.diff(lpos["timestamp"].astype(np.int64)) == 4000)  # every 4 ms step
    assert -lpos["z"].min() > TAKEOFF_ALT - 0.3
    est = read_csv(run / "autopilot" / "estimate.csv")
    t_us = np.round(est["t"] * 1e6).astype(np.int64)
    idx = {int(t): i for i, t in enumerate(lpos["timestamp"].astype(np.int64))}
    both = [(i, idx[t]) for i, t in enumerate(t_us) if t in idx]
    assert len(both) > 100
    ie, iu = np.array(both).T
    for col in ("x", "y", "z", "vx", "vy", "vz"):
        np.testing.assert_allclose(lpos[col][iu], est[col][ie].astype(np.float32),
                                   rtol=1e-6, atol=1e-6, err_msg=col)


def test_a_fresh_vehicle_serves_the_log_being_written(tmp_path):
    """SDLOG_MODE 1, PX4 SITL's default (ROMFS init.d-posix/rcS): logging starts at boot, and
    the log being written is listed and downloadable before any arming, as PX4 lists its
    open file (MAVSDK's logfile_download example on a fresh vehicle finds one log). The
    download is a whole ULog of what was logged so far, of the listed size."""
    with px4_instance() as n, OurSitl(tmp_path / "ours", n) as sitl:
        v = Vehicle(sitl.api_port)
        try:
            v.conn.target_system, v.conn.target_component = 1, 1
            t_end = v.t + 2.0
            v.wait(lambda: v.t >= t_end, "2 s of sim time")
            logs = ld.list_logs(v.conn)
            assert len(logs) == 1, logs
            data = ld.download(v.conn, logs[0])
        finally:
            v.close()
        assert sitl.stop() == [0, 0], sitl.tail()
    assert len(data) == logs[0].size > 1000
    out = tmp_path / "snapshot.ulg"
    out.write_bytes(data)
    u = pyulog.ULog(str(out))
    assert not u.file_corruption
    assert u.initial_parameters["SDLOG_MODE"] == 1
    status = u.get_dataset("vehicle_status").data
    assert status["arming_state"][0] == 1  # disarmed: logged from boot
    files = sorted((tmp_path / "ours" / "autopilot" / "log").glob("*/*.ulg"))
    assert len(files) == 1  # written at the end, the same session
    assert files[0].read_bytes()[:64] == data[:64]  # its header and formats


def small_log_build(build: Path, dest: Path, interval_ms: int = 1000) -> Path:
    """`build` with etc/logging/logger_topics.txt added (symlinks to everything else): PX4's
    logger then logs the listed topics at `interval_ms` instead of its profile's ~80 topics
    (src/modules/logger/logged_topics.cpp, initialize_logged_topics: a non-empty
    ./etc/logging/logger_topics.txt, "<topic> <interval ms>" per line, replaces the profile;
    PX4's working directory rootfs/ links etc/ to the run's overlay of the build's etc/).
    A log of our topics small enough to download three times in seconds."""
    (dest / "etc" / "logging").mkdir(parents=True)
    (dest / "bin").symlink_to(build / "bin")
    for entry in (build / "etc").iterdir():
        (dest / "etc" / entry.name).symlink_to(entry)
    (dest / "etc" / "logging" / "logger_topics.txt").write_text(
        "".join(f"{name} {interval_ms}\n" for name in sorted(AUTOPILOT_TOPICS)))
    return dest


def test_px4_log_download_by_pymavlink_mavproxy_and_mavsdk(px4_build, tmp_path):
    """Real PX4 v1.15.4 (`octo-sitl px4`, logging our topics only, at 1 Hz: small_log_build):
    arm, disarm; then on its API link the pymavlink script of the test above lists PX4's log
    and downloads it, MAVProxy (`log list`, `log download N FILE`; its log module only: with
    its default modules it also fetches PX4's ~900 parameters, and got 0.95 of the 1.15 MB
    default-profile log in 180 s in the one run tried) and MAVSDK's log_files download it:
    each identical to the file in PX4's rootfs/log/. PX4's formats of the topics we log are
    octo_sitl/ulog_topics.py's, field by field."""
    run = tmp_path / "px4"
    build = small_log_build(px4_build, tmp_path / "build")
    with px4_instance() as n, Px4Sitl(build, run, n, args=["--speed", "2"]) as sitl:
        v = Vehicle(sitl.api_port)
        try:
            assert v.conn.wait_heartbeat(timeout=TIMEOUT) is not None, sitl.tail()
            sitl.wait_console("Ready for takeoff", timeout=TIMEOUT)
            v.wait(lambda: v.t > 0.0, "telemetry")
            v.arm()
            t1 = v.t + 2.0
            v.wait(lambda: v.t > t1, "2 s armed")
            v.command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)
            v.wait(lambda: not v.armed, "disarming")
            t1 = v.t + 1.0
            v.wait(lambda: v.t > t1, "the log to be closed")
            v.conn.target_system, v.conn.target_component = n + 1, 1
            logs = ld.list_logs(v.conn)
            assert logs, "PX4 listed no log"
            t0 = time.monotonic()
            data = ld.download(v.conn, logs[-1])
            dt = time.monotonic() - t0
        finally:
            v.close()
        files = sorted((run / "rootfs" / "log").glob("*/*.ulg"))
        assert files, "PX4 wrote no log"
        disk = files[-1].read_bytes()
        assert logs[-1].size == len(disk)
        assert not (diff := ld.byte_mismatch(data, disk)), diff
        print(f"\nPX4, pymavlink: {len(data)} bytes in {dt:.1f} s "
              f"({len(data) / dt / 1e3:.0f} kB/s)")
        assert "logging 23 topics from logger_topics.txt" in sitl.console()
        if MAVPROXY is not None:
            out = tmp_path / "mavproxy.ulg"
            t0 = time.monotonic()
            finished, said = mavproxy_download(sitl.api_port, out, tmp_path, modules="log",
                                               target_system=n + 1)
            print(f"PX4, MAVProxy: {finished} ({time.monotonic() - t0:.1f} s in all; "
                  f"{next(ln for ln in said if ln.startswith('(LOG_ENTRY'))})")
            assert not (diff := ld.byte_mismatch(out.read_bytes(), disk)), diff
        out = tmp_path / "mavsdk.ulg"
        entries, dt = mavsdk_download(sitl.api_port, out)
        assert [e.size_bytes for e in entries][-1] == len(disk)
        assert not (diff := ld.byte_mismatch(out.read_bytes(), disk)), diff
        print(f"PX4, MAVSDK: {len(disk)} bytes in {dt:.1f} s")
        assert sitl.stop() == 0, sitl.tail()
    u = pyulog.ULog(str(files[-1]))
    for name in AUTOPILOT_TOPICS:
        f = u.message_formats[name]
        text = "".join(f"{t}[{k}] {nm};" if k else f"{t} {nm};" for t, k, nm in f.fields)
        assert text == FORMATS[name], name
