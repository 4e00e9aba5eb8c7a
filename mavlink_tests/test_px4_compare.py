"""The same MAVLink requests against our autopilot and the real PX4 v1.15.4 SITL (both on our
plant, real processes, the API link): the mission protocol's answers to an unknown mission type,
the frames of a downloaded mission (a GLOBAL_RELATIVE_ALT item comes back as frame 6 in
MISSION_ITEM_INT; src/modules/mavlink/mavlink_mission.cpp), the HIGHRES_IMU stream's rates and
fields (streams/HIGHRES_IMU.hpp), POSCTL and arming without manual input (commander), MAVSDK's
geofence example's upload (navigator/geofence.cpp) and MAVLink FTP's answer for a file that does
not exist (src/modules/mavlink/mavlink_ftp.cpp) must be the same. Where we deliberately differ,
the test says so: PX4 v1.15.4 accepts a waypoint at latitude 95 deg, we refuse it
(MAV_MISSION_INVALID_PARAM5_X).

Needs the PX4 build of ../shared/px4 (real_px4.py); skips without it unless
OCTO_SITL_REQUIRE_PX4=1.
"""

from __future__ import annotations

import math
import os
import struct
import subprocess
import time

from real_px4 import Px4Sitl, px4_instance
from test_stack import free_port, processes

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

TIMEOUT = 120.0


def _reply(conn, kinds: tuple[str, ...], sysid: int, timeout: float = 10.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = conn.recv_match(type=list(kinds), blocking=True, timeout=1.0)
        if m is not None and m.get_srcSystem() == sysid:
            return m
    return None


def _answers(conn, sysid: int) -> dict:
    """What the autopilot answers to the requests both must answer alike."""
    out: dict = {}
    mav = conn.mav
    for _ in range(5):  # the link works both ways (the empty mission's count comes back)
        mav.mission_request_list_send(sysid, 1, 0)
        if _reply(conn, ("MISSION_COUNT",), sysid, timeout=3.0) is not None:
            break
    mav.mission_request_list_send(sysid, 1, 7)  # mission type 7: unknown
    m = _reply(conn, ("MISSION_COUNT", "MISSION_ACK"), sysid)
    out["request_list_7"] = None if m is None else (m.get_type(), getattr(m, "count", None))
    mav.mission_request_int_send(sysid, 1, 0, 7)
    m = _reply(conn, ("MISSION_ACK", "MISSION_ITEM_INT"), sysid)
    out["request_int_7"] = None if m is None else (m.get_type(), getattr(m, "type", None))
    mav.mission_count_send(sysid, 1, 2, 7)
    m = _reply(conn, ("MISSION_ACK", "MISSION_REQUEST_INT", "MISSION_REQUEST"), sysid)
    out["count_7"] = None if m is None else (m.get_type(), getattr(m, "type", None))
    path = b"@PARAM/param.pck"
    payload = struct.pack("<HBBBBBxI", 3, 0, 4, len(path), 0, 0, 0) + path  # OpenFileRO
    mav.file_transfer_protocol_send(0, sysid, 1, list(payload.ljust(251, b"\0")))
    m = _reply(conn, ("FILE_TRANSFER_PROTOCOL",), sysid)
    out["ftp_open_missing"] = None if m is None else (bytes(m.payload)[3], bytes(m.payload)[12])
    return out


FRAME_ITEMS = (  # seq, frame, command, current, autocontinue, params 1-4, x, y, z, type
    (0, 3, 16, 0, 1, 0, 0, 0, math.nan, 473977420, 85455940, 10.0, 0),  # GLOBAL_RELATIVE_ALT
    (1, 0, 16, 0, 1, 0, 0, 0, math.nan, 473978420, 85455940, 498.0, 0),  # GLOBAL (AMSL)
    (2, 2, 20, 0, 1, 0, 0, 0, 0, 0, 0, 0.0, 0),  # MISSION: RETURN_TO_LAUNCH
)


def _frames_read_back(conn, sysid: int) -> dict:
    """Upload FRAME_ITEMS (MISSION_ITEM_INT), read them back with MISSION_REQUEST_INT and with
    MISSION_REQUEST: the frames each download carries."""
    conn.mav.mission_ack_send(sysid, 1, 0, 0)  # no download left open
    conn.mav.mission_count_send(sysid, 1, len(FRAME_ITEMS), 0)
    for _ in FRAME_ITEMS:
        req = _reply(conn, ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"), sysid)
        assert req is not None and req.get_type() != "MISSION_ACK", req
        conn.mav.mission_item_int_send(sysid, 1, *FRAME_ITEMS[req.seq])
    ack = _reply(conn, ("MISSION_ACK",), sysid)
    out: dict = {"ack": None if ack is None else ack.type}
    for kind, request in (("MISSION_ITEM_INT", conn.mav.mission_request_int_send),
                          ("MISSION_ITEM", conn.mav.mission_request_send)):
        conn.mav.mission_request_list_send(sysid, 1, 0)
        count = _reply(conn, ("MISSION_COUNT",), sysid)
        frames = []
        for seq in range(0 if count is None else count.count):
            request(sysid, 1, seq, 0)
            m = _reply(conn, (kind,), sysid)
            frames.append(None if m is None else m.frame)
        conn.mav.mission_ack_send(sysid, 1, 0, 0)
        out[kind] = frames
    return out


def _imu_rate(conn, sysid: int, seconds: float = 2.0) -> tuple[float, object]:
    """HIGHRES_IMU per second of sim time (its time_usec) over `seconds` of wall time, and
    the last one."""
    stamps, last = [], None
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        m = conn.recv_match(type="HIGHRES_IMU", blocking=True, timeout=0.2)
        if m is not None and m.get_srcSystem() == sysid:
            stamps.append(m.time_usec)
            last = m
    if len(stamps) < 3:
        return 0.0, last
    return (len(stamps) - 1) / ((stamps[-1] - stamps[0]) * 1e-6), last


def _highres_imu(conn, sysid: int) -> dict:
    """The HIGHRES_IMU stream on the API link: default, SET_MESSAGE_INTERVAL 5000 us, -1, 0;
    REQUEST_MESSAGE's answer; one message's fields."""
    out: dict = {}
    out["default_hz"], m = _imu_rate(conn, sysid)
    out["fields"] = None if m is None else m.to_dict()
    for interval in (5000, -1, 0):
        conn.mav.command_long_send(sysid, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                   105, interval, 0, 0, 0, 0, 0)
        ack = _reply(conn, ("COMMAND_ACK",), sysid)
        _imu_rate(conn, sysid, 0.3)  # the change takes effect
        out[f"hz_at_{interval}"] = (None if ack is None else ack.result,
                                    _imu_rate(conn, sysid)[0])
    conn.mav.command_long_send(sysid, 1, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 105, 0,
                               0, 0, 0, 0, 0)
    ack = _reply(conn, ("COMMAND_ACK",), sysid)
    out["request"] = None if ack is None else ack.result
    return out


def _check_highres_imu(h: dict, request: tuple[int, ...]) -> None:
    """PX4 v1.15.4's HIGHRES_IMU (streams/HIGHRES_IMU.hpp, mavlink_main.cpp: 50 Hz on an
    onboard link; at most the vehicle_imu rate, 125 Hz on a 250 Hz sensor)."""
    assert 40.0 < h["default_hz"] < 55.0, h
    assert h["hz_at_5000"][0] == 0 and 110.0 < h["hz_at_5000"][1] < 130.0, h
    assert h["hz_at_-1"] == (0, 0.0), h
    assert h["hz_at_0"][0] == 0 and 40.0 < h["hz_at_0"][1] < 55.0, h
    assert h["request"] in request, h
    f = h["fields"]
    assert abs(f["zacc"] + 9.8) < 0.6 and abs(f["xgyro"]) < 0.05, f  # at rest, FRD
    assert 0.2 < math.hypot(f["xmag"], f["ymag"], f["zmag"]) < 0.7, f  # gauss
    assert 90_000 < f["abs_pressure"] < 101_325, f  # Pa (not the definition's hPa)
    assert 400 < f["pressure_alt"] < 600 and -20 < f["temperature"] < 40, f
    assert f["fields_updated"] & 0x3F == 0x3F, f


def _posctl_without_manual_input(conn, sysid: int) -> dict:
    """On the ground, disarmed, no manual input ever sent: DO_SET_MODE POSCTL, then arming,
    then back to Hold (AUTO.LOITER)."""
    out: dict = {}
    cmd = mavutil.mavlink
    for name, args in (("posctl", (cmd.MAV_CMD_DO_SET_MODE, 1, 3, 0)),
                       ("arm", (cmd.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0, 0)),
                       ("hold", (cmd.MAV_CMD_DO_SET_MODE, 1, 4, 3))):
        conn.mav.command_long_send(sysid, 1, args[0], 0, *args[1:], 0, 0, 0, 0)
        deadline = time.monotonic() + 10.0
        ack = None
        while ack is None and time.monotonic() < deadline:
            m = _reply(conn, ("COMMAND_ACK",), sysid, 2.0)
            if m is not None and m.command == args[0]:
                ack = m
        out[name] = None if ack is None else ack.result
    return out


def _mavsdk_example_fence(conn, sysid: int) -> dict:
    """MAVSDK's geofence example's upload (an inclusion square +-1e-4 deg around home and an
    inclusion circle of radius 0 at 0, 0), read back; then arming (and a disarm)."""
    hp = None
    for _ in range(5):
        conn.mav.command_long_send(sysid, 1, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 242,
                                   0, 0, 0, 0, 0, 0)
        hp = _reply(conn, ("HOME_POSITION",), sysid, 3.0)
        if hp is not None:
            break
    assert hp is not None, "no HOME_POSITION"
    d = 1000  # degE7
    corners = ((-d, -d), (d, -d), (d, d), (-d, d))
    items = [(k, 0, 5001, 0, 1, 4, 0, 0, 0, hp.latitude + a, hp.longitude + b, 0.0, 1)
             for k, (a, b) in enumerate(corners)]
    items.append((4, 0, 5003, 0, 1, 0.0, 0, 0, 0, 0, 0, 0.0, 1))
    conn.mav.mission_count_send(sysid, 1, len(items), 1)
    ack = None
    while ack is None:
        m = _reply(conn, ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"), sysid)
        if m is None or m.get_type() == "MISSION_ACK":
            ack = m
            break
        conn.mav.mission_item_int_send(sysid, 1, *items[m.seq])
    out: dict = {"ack": None if ack is None else ack.type}
    conn.mav.mission_request_list_send(sysid, 1, 1)
    count = _reply(conn, ("MISSION_COUNT",), sysid)
    back = []
    for seq in range(0 if count is None else count.count):
        conn.mav.mission_request_int_send(sysid, 1, seq, 1)
        m = _reply(conn, ("MISSION_ITEM_INT",), sysid)
        back.append(None if m is None else (m.frame, m.command, m.param1))
    conn.mav.mission_ack_send(sysid, 1, 0, 1)
    out["read_back"] = back
    conn.mav.command_long_send(sysid, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1,
                               0, 0, 0, 0, 0, 0)
    arm = _reply(conn, ("COMMAND_ACK",), sysid)
    out["arm"] = None if arm is None else arm.result
    conn.mav.command_long_send(sysid, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0,
                               0, 0, 0, 0, 0, 0)
    _reply(conn, ("COMMAND_ACK",), sysid)
    return out


def _upload_lat_95(conn, sysid: int):
    conn.mav.mission_count_send(sysid, 1, 1, 0)
    req = _reply(conn, ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"), sysid)
    assert req is not None and req.get_type() != "MISSION_ACK", req
    conn.mav.mission_item_int_send(sysid, 1, 0, 6, 16, 0, 1, 0, 0, 0, 0, 950_000_000,
                                   85_000_000, 5.0, 0)
    ack = _reply(conn, ("MISSION_ACK",), sysid)
    return None if ack is None else ack.type


EXPECTED = {  # mavlink_mission.cpp / mavlink_ftp.cpp
    "request_list_7": ("MISSION_COUNT", 0),
    "request_int_7": ("MISSION_ACK", 1),  # MAV_MISSION_ERROR
    "count_7": ("MISSION_ACK", 4),  # MAV_MISSION_NO_SPACE: no storage for the type (v1.15.4)
    "ftp_open_missing": (129, 10),  # NAK FileNotFound
}


FRAMES_READ_BACK = {"ack": 0, "MISSION_ITEM_INT": [6, 5, 2], "MISSION_ITEM": [3, 0, 2]}


def test_ours_and_px4_answer_alike(px4_build, tmp_path):
    with px4_instance() as n, Px4Sitl(px4_build, tmp_path / "px4", n) as sitl:
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{sitl.api_port}",
                                          source_system=245, source_component=190)
        try:
            assert conn.wait_heartbeat(timeout=TIMEOUT) is not None, sitl.tail()
            sitl.wait_console("Ready for takeoff", timeout=TIMEOUT)
            px4 = _answers(conn, n + 1)
            px4_frames = _frames_read_back(conn, n + 1)
            px4_imu = _highres_imu(conn, n + 1)
            px4_posctl = _posctl_without_manual_input(conn, n + 1)
            px4_lat95 = _upload_lat_95(conn, n + 1)
            px4_fence = _mavsdk_example_fence(conn, n + 1)
        finally:
            conn.close()
    plant_port, api_port = free_port(), free_port()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{api_port}", source_system=245,
                                      source_component=190)
    try:
        with processes() as start:
            start("plant", "--port", str(plant_port), "--speed", "1", "--log-dir",
                  str(tmp_path / "plant"), "--no-log", "--quiet", "--once",
                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            start("autopilot", "--plant-port", str(plant_port), "--api-port", str(api_port),
                  "--gcs-port", str(free_port()), "--gcs-local-port", str(free_port()),
                  "--api-local-port", str(free_port()), "--quiet",
                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            assert conn.wait_heartbeat(timeout=TIMEOUT) is not None
            ours = _answers(conn, 1)
            ours_frames = _frames_read_back(conn, 1)
            ours_imu = _highres_imu(conn, 1)
            ours_posctl = _posctl_without_manual_input(conn, 1)
            ours_lat95 = _upload_lat_95(conn, 1)
            ours_fence = _mavsdk_example_fence(conn, 1)
    finally:
        conn.close()
    print(f"\nPX4: {px4}, latitude 95: {px4_lat95}\nours: {ours}, latitude 95: {ours_lat95}")
    print(f"frames read back: PX4 {px4_frames}, ours {ours_frames}")
    assert px4 == EXPECTED, px4
    assert ours == px4
    # mavlink_mission.cpp keeps "relative altitude or not": frame 3 comes back as 6 (INT) / 3
    assert px4_frames == FRAMES_READ_BACK, px4_frames
    assert ours_frames == px4_frames
    print(f"HIGHRES_IMU: PX4 {px4_imu}\nours {ours_imu}")
    _check_highres_imu(px4_imu, (0, 2))  # REQUEST_MESSAGE: PX4 answered 0 once, 2 once
    _check_highres_imu(ours_imu, (0,))
    # commander UserModeIntention::change: disarmed, any mode is taken; arming then fails
    # (rcAndDataLinkCheck.cpp "No manual control input": DENIED)
    print(f"POSCTL without manual input: PX4 {px4_posctl}, ours {ours_posctl}")
    assert px4_posctl == {"posctl": 0, "arm": 1, "hold": 0}, px4_posctl  # TEMPORARILY_REJECTED
    assert ours_posctl == px4_posctl
    # navigator/geofence.cpp stores the zero-radius circle; the upload is accepted, read back
    # in GLOBAL_INT, and the vehicle arms (the square around home holds it)
    print(f"MAVSDK example fence: PX4 {px4_fence}, ours {ours_fence}")
    assert px4_fence == {"ack": 0, "read_back": [(5, 5001, 4.0)] * 4 + [(5, 5003, 0.0)],
                         "arm": 0}, px4_fence
    assert ours_fence == px4_fence
    assert px4_lat95 == 0  # MAV_MISSION_ACCEPTED: PX4 v1.15.4 takes it (measured, issue 8)
    assert ours_lat95 == mavutil.mavlink.MAV_MISSION_INVALID_PARAM5_X  # we refuse it
