"""ULog files: the writer (octo_sitl/ulog.py, PX4 dev guide "ULog File Format") read back by
pyulog field by field, and the log.ulg of `fly` and `stack` (octo_sitl/flight_ulog.py) equal
to their log.csv where both hold a value, in PX4 v1.15's topics and formats (msg/
VehicleLocalPosition.msg, VehicleAttitude.msg, TrajectorySetpoint.msg, ...; the formats as
src/modules/logger writes them, octo_sitl/ulog_topics.py).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from octo_sitl.flight_ulog import euler_to_quaternion
from octo_sitl.log import FlightLog
from octo_sitl.ulog import SYNC_MAGIC, ULogWriter, format_dtype
from octo_sitl.ulog_topics import FORMATS

pyulog = pytest.importorskip("pyulog")
CLI = [str(Path(sys.executable).parent / "octo-sitl")]

ALL_TYPES = ("uint64_t timestamp;double d;int64_t i64;float f;int32_t i32;uint32_t u32;"
             "int16_t i16;uint16_t u16;int8_t i8;uint8_t u8;bool b;char c;float[3] v;"
             "uint8_t[3] _padding0;")


def fmt_text(f) -> str:
    return "".join(f"{t}[{k}] {n};" if k else f"{t} {n};" for t, k, n in f.fields)


def test_writer_round_trip_through_pyulog(tmp_path):
    """Every basic type, arrays, trailing padding (not written in 'D' messages: PX4's logger
    writes o_size_no_padding bytes, pyulog strips it), info of each kind, parameters (int32
    and float), a parameter change, logged messages with their levels, sync messages; the
    data section in timestamp order across topics."""
    path = tmp_path / "t.ulg"
    w = ULogWriter(path, 1_000, info={"sys_name": "PX4", "ver_sw_release": ("uint32_t", 7),
                                      "time_ref_utc": -5, "x_float": 0.5},
                   multi_info={"boot_console_output": ["part one, ", "part two"]},
                   params={"SDLOG_MODE": 0, "MPC_XY_P": 0.95})
    a = w.topic("all_types", ALL_TYPES)
    n = 500
    r = a.empty(n)
    r["timestamp"] = 1_000 + np.arange(n) * 4_000
    r["d"] = np.linspace(-1e300, 1e300, n)
    r["i64"] = np.arange(n) - 2**62
    r["f"] = np.linspace(-3, 3, n)
    r["i32"] = -np.arange(n) * 1000
    r["u32"] = 2**32 - 1 - np.arange(n)
    r["i16"] = -32768 + np.arange(n)
    r["u16"] = 65535 - np.arange(n)
    r["i8"] = (np.arange(n) % 256) - 128
    r["u8"] = np.arange(n) % 256
    r["b"] = np.arange(n) % 2
    r["c"] = b"x"
    r["v"] = np.arange(3 * n).reshape(n, 3)
    a.append(r[:200])
    a.append(r[200:])
    b = w.topic("second", "uint64_t timestamp;float x;").bind("timestamp", "x")
    for k in range(100):
        b.add((2_000 + k * 20_000, k * 0.25))
    w.log(3_000, 6, "Armed by external command")
    w.log(1_500, 4, "earlier warning")
    w.param_changed(500_000, "MPC_XY_P", 1.25)
    size = w.close()
    raw = path.read_bytes()
    assert size == len(raw) and raw[:7] == b"ULog\x01\x12\x35" and raw[7] == 1
    assert raw.count(SYNC_MAGIC) == 2  # at 0.001 s and 1.001 s (data ends at 1.997 s)

    u = pyulog.ULog(str(path))
    assert not u.file_corruption
    assert u.start_timestamp == 1_000
    assert u.msg_info_dict["sys_name"] == "PX4"
    assert u.msg_info_dict["ver_sw_release"] == 7
    assert u.msg_info_dict["time_ref_utc"] == -5
    assert u.msg_info_dict["x_float"] == 0.5
    assert u.msg_info_multiple_dict["boot_console_output"] == [["part one, ", "part two"]]
    assert u.initial_parameters["SDLOG_MODE"] == 0
    assert isinstance(u.initial_parameters["SDLOG_MODE"], int)
    assert u.initial_parameters["MPC_XY_P"] == pytest.approx(0.95, abs=1e-7)
    # a 'P' message carries no time: a reader dates it by the data message before it (the
    # last all_types sample at or before 0.5 s)
    assert u.changed_parameters == [(497_000, "MPC_XY_P", 1.25)]
    assert [(m.timestamp, m.log_level_str(), m.message) for m in u.logged_messages] == [
        (1_500, "WARNING", "earlier warning"), (3_000, "INFO", "Armed by external command")]
    assert fmt_text(u.message_formats["all_types"]) == ALL_TYPES
    d = u.get_dataset("all_types").data
    for name in ("timestamp", "d", "i64", "f", "i32", "u32", "i16", "u16", "i8", "u8", "b"):
        np.testing.assert_array_equal(d[name], r[name], err_msg=name)
    for k in range(3):
        np.testing.assert_array_equal(d[f"v[{k}]"], r["v"][:, k])
    assert set(d["c"]) == {ord("x")}
    d2 = u.get_dataset("second").data
    np.testing.assert_array_equal(d2["timestamp"], 2_000 + np.arange(100) * 20_000)
    np.testing.assert_array_equal(d2["x"], np.arange(100) * 0.25)


def test_writer_refuses_bad_formats(tmp_path):
    """A format with a type ULog has not, a topic without a leading timestamp, a topic declared
    twice with different formats: ValueError, no file."""
    w = ULogWriter(tmp_path / "x.ulg")
    with pytest.raises(ValueError, match="bad ULog field"):
        w.topic("t", "uint64_t timestamp;float16 x;")
    with pytest.raises(ValueError, match="timestamp"):
        w.topic("t", "float x;uint64_t timestamp;")
    w.topic("t", "uint64_t timestamp;float x;")
    with pytest.raises(ValueError, match="two formats"):
        w.topic("t", "uint64_t timestamp;double x;")
    assert not (tmp_path / "x.ulg").exists()


def test_px4_formats_are_8_byte_aligned():
    """PX4's generator pads every message to 8 bytes (its formats end in _paddingN)."""
    for name, fmt in FORMATS.items():
        assert format_dtype(fmt).itemsize % 8 == 0, name
        assert fmt.startswith("uint64_t timestamp;"), name


def check_state_topics(u, log: FlightLog, suffixes: tuple[str, ...], t_us: np.ndarray) -> None:
    """The ULog's state topics equal the log's columns (float32) at every row."""
    for sfx in suffixes:
        lp = u.get_dataset("vehicle_local_position" + sfx).data
        np.testing.assert_array_equal(lp["timestamp"], t_us)
        for c in ("x", "y", "z", "vx", "vy", "vz"):
            np.testing.assert_array_equal(lp[c], log[c].astype(np.float32), err_msg=c)
        np.testing.assert_array_equal(lp["heading"], log["psi"].astype(np.float32))
        att = u.get_dataset("vehicle_attitude" + sfx).data
        q = euler_to_quaternion(log["phi"], log["theta"], log["psi"]).astype(np.float32)
        for k in range(4):
            np.testing.assert_array_equal(att[f"q[{k}]"], q[:, k])
        av = u.get_dataset("vehicle_angular_velocity" + sfx).data
        for k, c in enumerate("pqr"):
            np.testing.assert_array_equal(av[f"xyz[{k}]"], log[c].astype(np.float32))


def test_fly_writes_log_ulg_equal_to_log_csv(tmp_path):
    """`octo-sitl fly` (2 s of the paper's scenario at 1 kHz): log.ulg beside log.csv; truth as
    the *_groundtruth topics and, since `fly` controls on the true state, as
    vehicle_local_position / vehicle_attitude / vehicle_angular_velocity; the references as
    trajectory_setpoint, vehicle_local_position_setpoint and vehicle_attitude_setpoint
    (roll_body = phi_ref, ...): each equal to log.csv's value (as float32) at every row."""
    out = tmp_path / "fly"
    res = subprocess.run([*CLI, "fly", "--out", str(out), "--no-figures", "--duration", "2",
                          "--control-rate", "1000"], capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr
    log = FlightLog.read_csv(out / "log.csv")
    u = pyulog.ULog(str(out / "log.ulg"))
    assert not u.file_corruption
    t_us = np.round(log["t"] * 1e6).astype(np.uint64)
    check_state_topics(u, log, ("_groundtruth", ""), t_us)
    ts = u.get_dataset("trajectory_setpoint").data
    for k, c in enumerate(("x_ref", "y_ref", "z_ref")):
        np.testing.assert_array_equal(ts[f"position[{k}]"], log[c].astype(np.float32))
    for k, c in enumerate(("vx_ref", "vy_ref", "vz_ref")):
        np.testing.assert_array_equal(ts[f"velocity[{k}]"], log[c].astype(np.float32))
    np.testing.assert_array_equal(ts["yaw"], log["psi_ref"].astype(np.float32))
    sp = u.get_dataset("vehicle_attitude_setpoint").data
    for f, c in (("roll_body", "phi_ref"), ("pitch_body", "theta_ref"), ("yaw_body", "psi_ref")):
        np.testing.assert_array_equal(sp[f], log[c].astype(np.float32), err_msg=f)
    for name in {d.name for d in u.data_list}:
        assert fmt_text(u.message_formats[name]) == FORMATS[name]
    assert u.msg_info_dict["ver_hw"] == "OCTO_SITL_FLY"
    run = json.loads((out / "metrics.json").read_text())["run"]
    print(f"\nfly: {len(log)} rows, log.ulg {(out / 'log.ulg').stat().st_size} bytes written "
          f"in {run['ulog_write_s']:.3f} s")


def test_stack_writes_a_ulog_per_process_and_the_merged_truth(tmp_path):
    """`octo-sitl stack` (5 s of the paper's scenario): the plant's log.ulg (truth as
    *_groundtruth on the HIL clock, the controls as actuator_motors) equals plant/log.csv; the
    autopilot's ULog (boot to disarming, SDLOG_MODE 1 as PX4 SITL) is under autopilot/log/;
    the merged truth log.ulg equals the top-level log.csv (groundtruth topics only: the state is the
    plant's truth there)."""
    out = tmp_path / "stack"
    t0 = time.monotonic()
    res = subprocess.run([*CLI, "stack", "--out", str(out), "--no-figures", "--no-noise",
                          "--duration", "5"], capture_output=True, text=True, timeout=900)
    wall = time.monotonic() - t0
    assert res.returncode == 0, res.stdout + res.stderr
    plant = FlightLog.read_csv(out / "plant" / "log.csv")
    u = pyulog.ULog(str(out / "plant" / "log.ulg"))
    assert not u.file_corruption
    names = {d.name for d in u.data_list}
    assert "vehicle_local_position" not in names  # truth only
    t_us = plant["time_usec"].astype(np.uint64)
    check_state_topics(u, plant, ("_groundtruth",), t_us)
    m = u.get_dataset("actuator_motors").data
    for k in range(8):
        np.testing.assert_array_equal(m[f"control[{k}]"], plant[f"c{k + 1}"].astype(np.float32))

    ap_logs = sorted((out / "autopilot" / "log").glob("*/*.ulg"))
    assert len(ap_logs) == 1
    ua = pyulog.ULog(str(ap_logs[0]))
    assert not ua.file_corruption
    status = ua.get_dataset("vehicle_status").data
    # SDLOG_MODE 1, PX4 SITL's default: from boot (disarmed) through the flight to the disarm
    assert status["arming_state"][0] == 1 and 2 in status["arming_state"]
    assert status["arming_state"][-1] == 1
    nav = list(status["nav_state"])
    assert 14 in nav and 18 in nav[nav.index(14):]  # OFFBOARD, then LAND (then the mode
    #                                                 after the disarm, as PX4's onDisarm)

    top = FlightLog.read_csv(out / "log.csv")
    ut = pyulog.ULog(str(out / "log.ulg"))
    assert "vehicle_local_position" not in {d.name for d in ut.data_list}
    check_state_topics(ut, top, ("_groundtruth",), np.round(top["t"] * 1e6).astype(np.uint64))
    print(f"\nstack: {wall:.1f} s wall; " + "; ".join(
        ln for ln in (out / "plant" / "events.log").read_text().splitlines() if "ulog:" in ln)
        + "; " + "; ".join(ln for ln in (out / "autopilot" / "events.log").read_text()
                           .splitlines() if "ULog" in ln))


def test_rows_added_one_by_one_past_the_packing_threshold(tmp_path):
    """`Topic.add` packs its tuples into numpy every PENDING_ROWS rows: 2.5 x that many rows
    of two topics come back whole and in order."""
    from octo_sitl.ulog import PENDING_ROWS
    w = ULogWriter(tmp_path / "n.ulg")
    a = w.topic("a", "uint64_t timestamp;float[2] v;uint8_t k;").bind("timestamp", "v", "k")
    b = w.topic("b", "uint64_t timestamp;double x;").bind("timestamp", "x")
    n = PENDING_ROWS * 5 // 2
    for i in range(n):
        a.add((4000 * i, i, -i, i % 200))
        if i % 2:
            b.add((4000 * i + 1, i * 1e-3))
    w.close()
    u = pyulog.ULog(str(tmp_path / "n.ulg"))
    da, db = u.get_dataset("a").data, u.get_dataset("b").data
    i = np.arange(n)
    np.testing.assert_array_equal(da["timestamp"], 4000 * i)
    np.testing.assert_array_equal(da["v[0]"], i.astype(np.float32))
    np.testing.assert_array_equal(da["v[1]"], -i.astype(np.float32))
    np.testing.assert_array_equal(da["k"], i % 200)
    np.testing.assert_array_equal(db["timestamp"], 4000 * i[1::2] + 1)
    np.testing.assert_array_equal(db["x"], i[1::2] * 1e-3)
