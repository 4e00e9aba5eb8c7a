"""The fake autopilot's GCS/API endpoints against a real pymavlink ground station over UDP.

The vehicle core is `gcs_helpers.FakeCore` (deterministic), so each test checks the MAVLink
side only; time is the sim clock stepped by the test, never a sleep.
"""

from __future__ import annotations

import json
import math
import os
import socket
import struct
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from gcs_helpers import HOME, FakeCore, GcsClient, Harness  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from octo_sitl.autopilot.interface import (  # noqa: E402
    ActuatorSetpoint,
    AttitudeSetpoint,
    FlightMode,
    MissionReached,
    PositionSetpoint,
    StatusText,
)
from octo_sitl.mavlink.gcs_endpoint import (  # noqa: E402
    CAPABILITIES,
    FLIGHT_SW_VERSION,
    GcsEndpoints,
    signing_key_from_text,
)

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
KEY = bytes(range(32))


@pytest.fixture
def h(tmp_path):
    harness = Harness(FakeCore(tmp_path / "params.json"))
    yield harness
    harness.close()


def _texts(client: GcsClient) -> list[str]:
    """The STATUSTEXTs received, chunked ones joined."""
    out: list[str] = []
    last_id = 0
    for m in client.of("STATUSTEXT"):
        if m.id and m.id == last_id:
            out[-1] += m.text
        else:
            out.append(m.text)
        last_id = m.id
    return out


def _frames(data: bytes) -> list[bytes]:
    """Split well-formed unsigned MAVLink 2 frames."""
    out, i = [], 0
    while i + 12 <= len(data) and data[i] == 0xFD:
        n = 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
        out.append(data[i:i + n])
        i += n
    return out


def _is(kind: str):
    return lambda m: m.get_type() == kind


# -- identity, heartbeat, version ------------------------------------------------------------


def test_heartbeat_fields_with_mavutil(h):
    """A stock pymavlink mavutil connection (udpin, as MAVProxy uses) sees PX4's identity."""
    h.gcs.close()
    port = h.gcs.port
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    try:
        hb = None
        for _ in range(600):
            h.step()
            m = conn.recv_match(type="HEARTBEAT", blocking=False)
            if m is not None:
                hb = m
                break
        assert hb is not None
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
        assert hb.type == mavlink.MAV_TYPE_OCTOROTOR == 14
        assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4 == 12
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.custom_mode == FlightMode.POSCTL
        assert hb.system_status == mavlink.MAV_STATE_STANDBY
        assert conn.flightmode == "POSCTL"  # pymavlink decodes our custom_mode as PX4's
    finally:
        conn.close()


def test_heartbeat_armed_and_rate(h):
    assert h.command(h.gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == ACCEPTED
    hb = h.wait(h.gcs, _is("HEARTBEAT"))
    assert hb.base_mode & 128 and hb.base_mode & 1
    assert hb.system_status == mavlink.MAV_STATE_ACTIVE
    n0 = len(h.api.of("HEARTBEAT"))
    h.step(2500)  # 10 s of sim time
    assert len(h.api.of("HEARTBEAT")) - n0 == 10  # 1 Hz in sim time


def test_autopilot_version_protocol_version_and_unsupported_requests(h):
    assert h.command(h.gcs, mavlink.MAV_CMD_REQUEST_MESSAGE, 148).result == ACCEPTED
    av = h.wait(h.gcs, _is("AUTOPILOT_VERSION"), start=h.mark)
    assert av.flight_sw_version == FLIGHT_SW_VERSION == 0x010F04FF  # v1.15.4 official
    for cap in (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
                mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
                mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT,
                mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
                mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
                mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET):
        assert av.capabilities & cap
    assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_FTP  # FTP is answered
    assert av.capabilities == CAPABILITIES
    ack = h.command(h.api, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
    assert ack.result == ACCEPTED
    h.wait(h.api, _is("AUTOPILOT_VERSION"), start=h.mark)
    # PROTOCOL_VERSION (300) is not in pymavlink's common dialect: check the raw frame
    assert h.command(h.gcs, mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1).result == ACCEPTED
    frames = [f for f in _frames(b"".join(h.gcs.raw[-3:])) if f[7:10] == b"\x2c\x01\x00"]
    assert len(frames) == 1  # id 300; the payload's trailing zeros are truncated (MAVLink 2)
    payload = frames[0][10:10 + frames[0][1]].ljust(22, b"\0")
    assert struct.unpack_from("<HHH", payload) == (200, 100, 200)
    # what QGC asks for that we do not have: answered at once, never left to time out
    for msg_id in (395, 435, 436):  # component information, available modes (397: FTP)
        assert h.command(h.gcs, mavlink.MAV_CMD_REQUEST_MESSAGE, msg_id).result == UNSUPPORTED
    assert h.command(h.gcs, 31010, 1).result == UNSUPPORTED  # an unknown command
    assert h.command(h.gcs, mavlink.MAV_CMD_REQUEST_CAMERA_INFORMATION, 1).result == UNSUPPORTED


def test_status_streams_content(h):
    h.step(260)
    ss = h.gcs.of("SYS_STATUS")[-1]
    need = 1 | 2 | 4 | 8 | 32 | (1 << 28)
    assert ss.onboard_control_sensors_present & need == need
    assert ss.onboard_control_sensors_health & need == need  # healthy and armable
    home = h.gcs.of("HOME_POSITION")[-1]
    assert home.latitude == round(HOME[0] * 1e7) and home.altitude == round(HOME[2] * 1000)
    gps = h.gcs.of("GPS_RAW_INT")[-1]
    assert gps.fix_type == 3 and gps.satellites_visible == 10 and gps.eph == 80
    assert h.gcs.of("EXTENDED_SYS_STATE")[-1].landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    bat = h.gcs.of("BATTERY_STATUS")[-1]
    assert bat.battery_remaining == 87 and bat.voltages[0] == 16200
    gpi = h.api.of("GLOBAL_POSITION_INT")[-1]
    assert gpi.lat == round(HOME[0] * 1e7) and gpi.relative_alt == 0
    h.core.armable = False
    h.step(260)
    assert not h.gcs.of("SYS_STATUS")[-1].onboard_control_sensors_health & (1 << 28)


# -- commands ----------------------------------------------------------------------------------


def test_commands_forwarded_acknowledged_and_denials_explained(h):
    h.core.armable = False
    ack = h.command(h.gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == DENIED and (ack.target_system, ack.target_component) == (255, 190)
    h.step()
    assert any("Arming denied" in t for t in _texts(h.gcs))
    assert any("Arming denied" in t for t in _texts(h.api))  # STATUSTEXT on both links
    ack = h.command(h.gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196)
    assert ack.result == ACCEPTED and h.core.calls[-1] == ("arm", True)
    assert h.command(h.gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 7).result == DENIED
    # takeoff: param7 is AMSL -> above home; NaN -> the core's default (MIS_TAKEOFF_ALT)
    assert h.command(h.api, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan,
                     math.nan, HOME[2] + 7.5).result == ACCEPTED
    assert h.core.calls[-1] == ("takeoff", pytest.approx(7.5))
    assert h.command(h.api, mavlink.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7).result == ACCEPTED
    assert h.core.calls[-1] == ("takeoff", None)
    # COMMAND_INT, relative-altitude frame, broadcast target
    h.api.send(mavlink.MAVLink_command_int_message(
        0, 0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0,
        0, 0, 0, math.nan, 0, 0, 4.0))
    ack = h.wait(h.api, _is("COMMAND_ACK"))
    assert ack.result == ACCEPTED and h.core.calls[-1] == ("takeoff", 4.0)
    assert h.command(h.api, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == ACCEPTED
    assert h.command(h.api, mavlink.MAV_CMD_NAV_LAND).result == ACCEPTED
    assert ("rtl",) in h.core.calls and h.core.calls[-1] == ("land",)
    assert h.ep.stats.commands == 8


def test_mode_changes_acknowledged_and_in_heartbeat(h):
    h.command(h.gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    for mode, main, sub in ((FlightMode.AUTO_LOITER, 4, 3), (FlightMode.ALTCTL, 2, 0),
                            (FlightMode.STABILIZED, 7, 0), (FlightMode.POSCTL, 3, 0)):
        ack = h.command(h.gcs, mavlink.MAV_CMD_DO_SET_MODE,
                        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)
        assert ack.result == ACCEPTED
        hb = h.wait(h.api, _is("HEARTBEAT"))
        assert hb.custom_mode == mode
        auto = bool(hb.base_mode & mavlink.MAV_MODE_FLAG_AUTO_ENABLED)
        assert auto == (main == 4)
    # OFFBOARD without setpoints: the core's denial comes back with its reason
    ack = h.command(h.gcs, mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0)
    assert ack.result == DENIED
    h.step()
    assert any("no setpoints" in t for t in _texts(h.gcs))
    assert h.command(h.gcs, mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 0).result == UNSUPPORTED
    assert h.command(h.gcs, mavlink.MAV_CMD_DO_SET_MODE, 1, 99, 0).result == UNSUPPORTED
    assert h.command(h.gcs, mavlink.MAV_CMD_DO_SET_MODE, 1, math.nan, 0).result == DENIED
    # QGC changes modes with the SET_MODE message (no ack; the heartbeat shows it)
    h.gcs.send(mavlink.MAVLink_set_mode_message(1, 1, int(FlightMode.AUTO_LOITER)))
    hb = h.wait(h.gcs, lambda m: m.get_type() == "HEARTBEAT"
                and m.custom_mode == FlightMode.AUTO_LOITER)
    assert hb.base_mode & 128


# -- parameters ------------------------------------------------------------------------------


def _download_params(h: Harness, client: GcsClient) -> dict[int, object]:
    got: dict[int, object] = {}
    counts = set()

    def pred(m) -> bool:
        if m.get_type() == "PARAM_VALUE":
            assert m.param_index not in got, "index sent twice"
            got[m.param_index] = m
            counts.add(m.param_count)
        return bool(counts) and len(got) == max(counts)

    client.send(mavlink.MAVLink_param_request_list_message(1, 1))
    h.wait(client, pred)
    assert counts == {len(h.core.params.params)}
    return got


def _raw_value(m) -> bytes:
    return bytes(m._msgbuf[10:14]).ljust(4, b"\0")


def test_param_list_download_complete_and_px4_encoded(h):
    got = _download_params(h, h.gcs)
    names = list(h.core.params.params)
    assert sorted(got) == list(range(len(names)))
    for i, m in got.items():
        p = h.core.params.params[names[i]]
        assert m.param_id == p.name
        if p.kind == mavlink.MAV_PARAM_TYPE_INT32:  # bytewise, as PX4 (and MAVSDK, QGC)
            assert m.param_type == 6
            assert struct.unpack("<i", _raw_value(m))[0] == int(p.value)
        else:
            assert m.param_type == 9
            assert m.param_value == pytest.approx(p.value, rel=1e-6)
    # the negative INT32 whose bits are a signalling NaN survives exactly
    neg = got[names.index("TEST_NEG_INT")]
    assert struct.unpack("<i", _raw_value(neg))[0] == -5000000
    # the API link downloads in parallel, independently
    assert len(_download_params(h, h.api)) == len(names)


def test_param_set_read_back_and_persist(h, tmp_path):
    store_path = tmp_path / "params.json"
    h.gcs.send(mavlink.MAVLink_param_set_message(1, 1, b"MPC_XY_VEL_MAX", 7.25, 9))
    echo = h.wait(h.gcs, lambda m: m.get_type() == "PARAM_VALUE"
                  and m.param_id == "MPC_XY_VEL_MAX")
    assert echo.param_value == 7.25
    h.wait(h.api, lambda m: m.get_type() == "PARAM_VALUE" and m.param_value == 7.25,
           start=0)  # the API link hears the change too
    # saved deferred, as PX4's param_autosave (src/lib/parameters/parameters.cpp): 300 ms
    # of sim time after the change
    assert not store_path.exists()
    h.step(80)  # 0.32 s
    assert json.loads(store_path.read_text())["MPC_XY_VEL_MAX"] == 7.25
    # INT32 set bytewise, read back by name and by index
    h.gcs.send(mavlink.MAVLink_param_set_message(
        1, 1, b"NAV_DLL_ACT", struct.unpack("<f", struct.pack("<i", 3))[0], 6))
    h.wait(h.gcs, lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "NAV_DLL_ACT")
    assert h.core.params.get("NAV_DLL_ACT") == 3
    h.gcs.send(mavlink.MAVLink_param_request_read_message(1, 1, b"NAV_DLL_ACT", -1))
    m = h.wait(h.gcs, _is("PARAM_VALUE"))
    assert struct.unpack("<i", _raw_value(m))[0] == 3
    idx = list(h.core.params.params).index("MPC_XY_VEL_MAX")
    h.gcs.send(mavlink.MAVLink_param_request_read_message(1, 1, b"", idx))
    m = h.wait(h.gcs, _is("PARAM_VALUE"))
    assert (m.param_id, m.param_value, m.param_index) == ("MPC_XY_VEL_MAX", 7.25, idx)
    # out of bounds: the unchanged value comes back, with the reason
    h.gcs.send(mavlink.MAVLink_param_set_message(1, 1, b"MPC_XY_VEL_MAX", 99.0, 9))
    m = h.wait(h.gcs, _is("PARAM_VALUE"))
    assert m.param_value == 7.25 and h.core.params.get("MPC_XY_VEL_MAX") == 7.25
    h.step()
    assert any("MPC_XY_VEL_MAX" in t and "outside" in t for t in _texts(h.gcs))
    h.gcs.send(mavlink.MAVLink_param_set_message(1, 1, b"NO_SUCH_PARAM", 1.0, 9))
    h.step(2)
    assert any("unknown parameter NO_SUCH_PARAM" in t for t in _texts(h.gcs))
    # persisted: a new core on the same file starts with the values set
    assert FakeCore(store_path).params.get("MPC_XY_VEL_MAX") == 7.25


# -- missions --------------------------------------------------------------------------------


def _items(n: int = 3) -> list:
    return [mavlink.MAVLink_mission_item_int_message(
        1, 1, i, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1,
        0.0, 1.0, 0.0, math.nan, round((HOME[0] + 1e-4 * (i + 1)) * 1e7),
        round(HOME[1] * 1e7), 5.0 + i, 0) for i in range(n)]


def _upload(h: Harness, client: GcsClient, items: list, mission_type: int = 0):
    client.send(mavlink.MAVLink_mission_count_message(1, 1, len(items), mission_type))
    for _ in range(len(items)):
        req = h.wait(client, lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK"))
        if req.get_type() == "MISSION_ACK":
            return req
        client.send(items[req.seq])
    return h.wait(client, _is("MISSION_ACK"))


def _download(h: Harness, client: GcsClient, mission_type: int = 0) -> list:
    client.send(mavlink.MAVLink_mission_request_list_message(1, 1, mission_type))
    count = h.wait(client, _is("MISSION_COUNT"))
    assert count.mission_type == mission_type
    out = []
    for seq in range(count.count):
        client.send(mavlink.MAVLink_mission_request_int_message(1, 1, seq, mission_type))
        out.append(h.wait(client, _is("MISSION_ITEM_INT")))
    client.send(mavlink.MAVLink_mission_ack_message(1, 1, 0, mission_type))
    return out


def test_mission_upload_download_clear_round_trip(h):
    items = _items(3)
    ack = _upload(h, h.gcs, items)
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED
    stored = h.core.mission()
    assert [(it.seq, it.x, it.y, it.z, it.command) for it in stored] == [
        (m.seq, m.x, m.y, m.z, m.command) for m in items]
    assert math.isnan(stored[0].param4) and stored[0].param2 == 1.0
    got = _download(h, h.api, 0)  # the other link downloads what the GCS uploaded
    assert [(m.seq, m.x, m.y, m.z, m.frame) for m in got] == [
        (m.seq, m.x, m.y, m.z, m.frame) for m in items]
    assert got[0].current == 1 and got[1].current == 0
    cur = h.wait(h.gcs, _is("MISSION_CURRENT"))
    assert cur.total == 3
    # clear, then download the empty mission; the fence is empty; rally points round-trip
    h.gcs.send(mavlink.MAVLink_mission_clear_all_message(1, 1, 0))
    assert h.wait(h.gcs, _is("MISSION_ACK")).type == mavlink.MAV_MISSION_ACCEPTED
    assert h.core.mission() == []
    assert _download(h, h.gcs, 0) == []
    assert _download(h, h.gcs, mavlink.MAV_MISSION_TYPE_FENCE) == []
    rally = [mavlink.MAVLink_mission_item_int_message(
        1, 1, i, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_CMD_NAV_RALLY_POINT, 0,
        1, 0, 0, 0, 0, m.x, m.y, m.z, mavlink.MAV_MISSION_TYPE_RALLY)
        for i, m in enumerate(_items(2))]
    ack = _upload(h, h.gcs, rally, mavlink.MAV_MISSION_TYPE_RALLY)
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and ack.mission_type == 2
    got = _download(h, h.api, mavlink.MAV_MISSION_TYPE_RALLY)
    assert [(g.x, g.y, g.command, g.mission_type) for g in got] == [
        (r.x, r.y, r.command, 2) for r in rally]
    assert h.core.mission() == []  # the mission is untouched
    assert _upload(h, h.gcs, []).type == mavlink.MAV_MISSION_ACCEPTED  # MISSION_COUNT 0


def test_mission_upload_retries_and_times_out(h):
    """A lost item is requested again (after 250 ms sim and wall time); a partner that
    goes silent gets its upload cancelled; a second uploader is told the manager is busy."""
    items = _items(3)
    h.gcs.send(mavlink.MAVLink_mission_count_message(1, 1, 3, 0))
    assert h.wait(h.gcs, _is("MISSION_REQUEST_INT")).seq == 0
    h.gcs.send(items[0])
    assert h.wait(h.gcs, _is("MISSION_REQUEST_INT")).seq == 1
    h.api.send(mavlink.MAVLink_mission_count_message(1, 1, 2, 0))  # another partner: busy
    assert h.wait(h.api, _is("MISSION_ACK")).type == mavlink.MAV_MISSION_ERROR
    t0 = time.monotonic()
    again = h.wait(h.gcs, _is("MISSION_REQUEST_INT"), max_steps=10**6, wall_s=5.0)
    assert again.seq == 1 and time.monotonic() - t0 >= 0.2  # re-request, not a flood
    h.gcs.send(items[1])  # resume after the retry
    assert h.wait(h.gcs, _is("MISSION_REQUEST_INT")).seq == 2
    h.gcs.send(items[1])  # a duplicate is answered by asking for the expected item
    assert h.wait(h.gcs, _is("MISSION_REQUEST_INT")).seq == 2
    # now go silent: retries, then the upload is cancelled; the old mission stays
    ack = h.wait(h.gcs, _is("MISSION_ACK"), max_steps=10**6, wall_s=10.0)
    assert ack.type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert h.core.mission() == []
    assert _upload(h, h.api, items).type == mavlink.MAV_MISSION_ACCEPTED  # free again


def test_mission_progress_messages(h):
    assert _upload(h, h.gcs, _items(3)).type == mavlink.MAV_MISSION_ACCEPTED
    h.command(h.api, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert h.command(h.api, mavlink.MAV_CMD_MISSION_START).result == ACCEPTED
    for seq in range(3):
        m = h.wait(h.api, lambda m, s=seq: m.get_type() == "MISSION_ITEM_REACHED"
                   and m.seq == s)
        assert m.seq == seq
    assert {m.seq for m in h.gcs.of("MISSION_ITEM_REACHED")} == {0, 1, 2}
    assert any(m.seq == 2 for m in h.api.of("MISSION_CURRENT"))
    h.step(500)
    last = h.gcs.of("MISSION_CURRENT")[-1]
    # PX4 v1.15.4 leaves mission_state UNKNOWN (measured); MAVSDK's progress counts on it
    assert last.mission_state == mavlink.MISSION_STATE_UNKNOWN and last.seq == 2
    assert "Mission finished, loitering" in _texts(h.api)
    h.gcs.send(mavlink.MAVLink_mission_set_current_message(1, 1, 1))
    assert h.wait(h.gcs, _is("MISSION_CURRENT")).seq == 1 and h.core.current == 1


# -- streams ---------------------------------------------------------------------------------


def test_set_message_interval_in_sim_time(h):
    ack = h.command(h.gcs, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE,
                    50_000)
    assert ack.result == ACCEPTED
    h.step()
    n0 = len(h.gcs.of("ATTITUDE"))
    h.step(500)  # 2 s of sim time
    assert len(h.gcs.of("ATTITUDE")) - n0 == 40  # 20 Hz
    assert h.ep.message_interval("gcs", mavlink.MAVLINK_MSG_ID_ATTITUDE) == 50_000
    assert h.ep.message_interval("api", mavlink.MAVLINK_MSG_ID_ATTITUDE) == 10_000  # per link
    h.command(h.gcs, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, -1)
    n0 = len(h.gcs.of("ATTITUDE"))
    h.step(250)
    assert len(h.gcs.of("ATTITUDE")) == n0  # off
    h.command(h.gcs, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 0)
    h.step()
    n0 = len(h.gcs.of("ATTITUDE"))
    h.step(500)
    assert len(h.gcs.of("ATTITUDE")) - n0 == 30  # back to PX4's default 15 Hz
    h.command(h.gcs, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE)
    mi = h.wait(h.gcs, _is("MESSAGE_INTERVAL"), start=h.mark)
    assert mi.interval_us == 66_667
    assert h.command(h.gcs, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 132, 1000).result == \
        UNSUPPORTED  # DISTANCE_SENSOR: not a stream we have
    # REQUEST_MESSAGE answers once
    ack = h.command(h.gcs, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
    assert ack.result == ACCEPTED
    assert h.wait(h.gcs, _is("HOME_POSITION"), start=h.mark).latitude == round(HOME[0] * 1e7)


# -- offboard --------------------------------------------------------------------------------


def test_offboard_setpoints_decoded_and_bad_ones_dropped(h):
    pos_yaw = 0b1001_1111_1000  # MAVSDK set_position_ned: position + yaw
    h.api.send(mavlink.MAVLink_set_position_target_local_ned_message(
        1234, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, pos_yaw, 1.0, 2.0, -3.0, math.nan, math.nan,
        math.nan, 0, 0, 0, 0.5, math.nan))  # NaN only in ignored fields: fine
    h.step()
    sp = h.core.setpoints[-1]  # stamped with the sender's time_boot_ms
    assert sp == PositionSetpoint(1_234_000, (1.0, 2.0, -3.0), None, 0.5)
    h.api.send(mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, pos_yaw, 1.0, math.nan, -3.0, 0, 0, 0, 0, 0, 0,
        0.0, 0.0))
    h.api.send(mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, pos_yaw, 1.0, 2.0, math.inf, 0, 0, 0, 0, 0, 0,
        0.0, 0.0))
    h.step()
    assert len(h.core.setpoints) == 1 and h.ep.stats.invalid == 2
    vel = 0b1001_1100_0111  # velocity + yaw in the body frame (yaw 0: body = NED)
    h.api.send(mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_BODY_NED, vel, 0, 0, 0, 1.0, 0.0, -0.5, 0, 0, 0, 0.0, 0.0))
    h.step()
    assert h.core.setpoints[-1].velocity == pytest.approx((1.0, 0.0, -0.5))
    # attitude + thrust, body rates + thrust
    q = [math.cos(0.1), 0.0, 0.0, math.sin(0.1)]
    h.api.send(mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 0b111, q, 0, 0, 0, 0.6))
    h.api.send(mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0],
                                                           0.1, 0.2, 0.3, 0.4))
    h.api.send(mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 0b111,
                                                           [math.nan, 0, 0, 0], 0, 0, 0, 0.5))
    h.step()
    a, r = h.core.setpoints[-2:]
    assert isinstance(a, AttitudeSetpoint) and a.quaternion == pytest.approx(tuple(q))
    assert a.body_rates is None and a.thrust == pytest.approx(0.6)
    assert r.quaternion is None and r.body_rates == pytest.approx((0.1, 0.2, 0.3))
    assert h.ep.stats.invalid == 3
    # actuator controls, group 0: motors 1..8 clamped to [0, 1]
    ctl = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 1.7, -0.2]
    h.api.send(mavlink.MAVLink_set_actuator_control_target_message(8000, 0, 1, 1, ctl))
    h.api.send(mavlink.MAVLink_set_actuator_control_target_message(0, 1, 1, 1, ctl))
    h.step()
    act = h.core.setpoints[-1]
    assert isinstance(act, ActuatorSetpoint) and act.time_usec == 8000
    assert act.motors == pytest.approx((0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 1.0, 0.0))
    assert h.ep.stats.unsupported == 1  # group 1
    # addressed to someone else: ignored
    h.api.send(mavlink.MAVLink_set_actuator_control_target_message(0, 0, 7, 1, ctl))
    h.step()
    assert len(h.core.setpoints) == 5 and h.ep.stats.wrong_target == 1


def test_core_events_forwarded(h):
    h.core.events += [StatusText(2, "x" * 120), MissionReached(4)]
    h.step()
    texts = h.gcs.of("STATUSTEXT")
    assert [(m.id, m.chunk_seq) for m in texts] == [(1, 0), (1, 1), (1, 2)]  # chunked
    assert "".join(m.text for m in texts) == "x" * 120
    assert [m.seq for m in h.api.of("MISSION_ITEM_REACHED")] == [4]


# -- robustness ------------------------------------------------------------------------------


def test_garbage_bad_crc_wrong_target_unknown_are_counted_and_harmless(h):
    rng = __import__("random").Random(7)
    for _ in range(50):
        h.gcs.send_raw(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))))
    good = h.gcs.pack(mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    bad = bytearray(good)
    bad[-1] ^= 0x5A
    h.gcs.send_raw(bytes(bad))
    h.gcs.send(mavlink.MAVLink_command_long_message(9, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    h.gcs.send(mavlink.MAVLink_command_long_message(1, 77, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    unknown = bytearray(h.gcs.pack(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)))
    unknown[7:10] = (60000).to_bytes(3, "little")  # an id nobody defined
    h.gcs.send_raw(bytes(unknown))
    h.gcs.send_raw(good[:10])  # a torn frame
    h.step(5)  # 55 datagrams: more than one step's input budget on a loaded machine
    st = h.ep.stats
    assert st.bad_crc >= 1 and st.bad_frames >= 50 and st.wrong_target == 2
    assert st.unknown >= 1
    assert not h.gcs.of("COMMAND_ACK") and not h.core.armed
    assert h.command(h.gcs, 400, 1).result == ACCEPTED and h.core.armed  # still answering


def test_non_finite_state_never_breaks_the_streams(h):
    """An estimate gone wild (NaN, inf, beyond float32) costs messages, not the sim."""
    h.core.pos = [1e39, math.nan, -math.inf]
    h.core.yaw = math.nan
    h.step(300)
    assert h.ep.stats.tx_errors > 0  # LOCAL_POSITION_NED cannot carry 1e39: skipped, counted
    gpi = h.api.of("GLOBAL_POSITION_INT")[-1]
    assert gpi.hdg == 65535  # yaw NaN: heading "unknown"
    assert h.gcs.of("HEARTBEAT") and h.api.of("ATTITUDE")
    assert h.command(h.gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == ACCEPTED


def test_flood_is_bounded_counted_and_service_keeps_answering(h):
    """10,000 datagrams in a burst (the kernel drops what the socket cannot hold; counted),
    then 9,000 messages packed in three datagrams (our per-call bound drops the excess;
    counted): no service() call stalls, and a command afterwards is answered."""
    flood = h.gcs.pack(mavlink.MAVLink_param_request_read_message(1, 1, b"MIS_TAKEOFF_ALT", -1))
    for _ in range(10_000):
        h.gcs.send_raw(flood)
    worst = 0.0
    st = h.ep.link_stats["gcs"]
    for _ in range(300):
        t1 = time.perf_counter()
        h.step()
        worst = max(worst, time.perf_counter() - t1)
    assert st.kernel_drops > 0
    assert st.rx_messages + st.kernel_drops == 10_000  # every datagram handled or counted
    assert len(h.gcs.of("PARAM_VALUE")) == st.rx_messages  # each one that got in: answered
    burst = b"".join(h.gcs.pack(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
                     for _ in range(3000))
    before = st.rx_messages
    for _ in range(3):
        h.gcs.send_raw(burst)
    for _ in range(10):
        t1 = time.perf_counter()
        h.step()
        worst = max(worst, time.perf_counter() - t1)
    # at most max_messages per call and link; the rest of a datagram is dropped and counted
    # (fewer are handled when the call's wall-time input budget runs out first, core.py)
    handled = st.rx_messages - before
    assert 16 + 2 <= handled <= 3 * h.ep.max_messages  # >= 16 per call, 1 per datagram
    assert st.dropped == 3 * 3000 - handled
    # one service() never stalls the simulation: the per-call cap above bounds the work (the
    # drop counts prove it); wall time is only a hang detector, generous for a loaded machine
    assert worst < 5.0
    assert h.command(h.gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == ACCEPTED


# -- signing ---------------------------------------------------------------------------------


def test_signing_rejects_unsigned_wrong_and_replayed_accepts_signed(tmp_path):
    h = Harness(FakeCore(tmp_path / "p.json"), key=KEY)
    intruder = GcsClient(key=bytes(32))  # signs with another key
    signed = GcsClient(key=KEY)
    try:
        intruder.dest = signed.dest = h.ep.local_address("gcs")
        arm = mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        h.gcs.send(arm)  # unsigned
        intruder.send(arm)
        h.gcs.send(mavlink.MAVLink_radio_status_message(200, 190, 80, 10, 10, 0, 0))
        h.step(3)
        st = h.ep.stats
        assert st.unsigned_rejected == 1 and st.bad_signature == 1
        assert not h.core.armed and not h.core.calls
        intruder.poll()
        assert not intruder.of("COMMAND_ACK")  # never answered, not made a peer
        raw = signed.send(arm)
        ack = None
        for _ in range(10):
            h.step()
            signed.poll()
            acks = signed.of("COMMAND_ACK")
            if acks:
                ack = acks[0]
                break
        assert ack is not None and ack.result == ACCEPTED and h.core.armed
        assert ack._signed  # our answer is signed, and the key checks out
        signed.send_raw(raw)  # replay of the same signed bytes
        h.step()
        assert h.ep.stats.bad_signature == 2 and h.core.calls.count(("arm", False)) == 1
        # outgoing streams are signed on both links
        h.step(300)
        frames = [d for d in h.api.raw if d[:1] == b"\xfd"]
        assert frames and all(d[2] & 1 for d in frames)
    finally:
        intruder.close()
        signed.close()
        h.close()


def test_signing_key_from_text():
    assert signing_key_from_text(KEY.hex()) == KEY
    k = signing_key_from_text("correct horse battery staple")
    assert len(k) == 32 and k == __import__("hashlib").sha256(
        b"correct horse battery staple").digest()
    with pytest.raises(ValueError):
        signing_key_from_text("  ")
    with pytest.raises(ValueError):
        GcsEndpoints(FakeCore(), signing_key=b"short", gcs_local_port=0, api_local_port=0)


# -- the real vehicle core (no plant: on the ground, no sensors yet) ----------------------


@pytest.fixture(scope="module")
def real_core_factory():
    core_mod = pytest.importorskip("octo_sitl.autopilot.core")
    return core_mod.AutopilotCore


def test_real_core_parameters_modes_missions(real_core_factory, tmp_path):
    """The endpoints over the real AutopilotCore: its parameter set (REAL32 and INT32),
    persistence, its arming denial reason, its mission validation."""
    core = real_core_factory(param_file=tmp_path / "params.json")
    h = Harness(core)
    try:
        got = _download_params(h, h.gcs)
        names = list(core.params.params)
        assert len(got) == len(names) >= 30
        ints = [n for n in names if core.params.params[n].kind == mavlink.MAV_PARAM_TYPE_INT32]
        assert "OCT_FUZZY" in ints
        m = got[names.index("OCT_FUZZY")]
        assert m.param_type == 6 and struct.unpack("<i", _raw_value(m))[0] == 1
        h.gcs.send(mavlink.MAVLink_param_set_message(
            1, 1, b"OCT_FUZZY", struct.unpack("<f", struct.pack("<i", 0))[0], 6))
        echo = h.wait(h.gcs, lambda m: m.get_type() == "PARAM_VALUE"
                      and m.param_id == "OCT_FUZZY")
        assert struct.unpack("<i", _raw_value(echo))[0] == 0
        h.step(80)  # saved 300 ms (sim) after the change, as PX4's param_autosave
        assert json.loads((tmp_path / "params.json").read_text())["OCT_FUZZY"] == 0
        hb = h.wait(h.api, _is("HEARTBEAT"))
        assert hb.custom_mode == int(core.status().mode) and hb.type == 14
        ack = h.command(h.gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        # no sensor data yet: a failed pre-arm check, TEMPORARILY_REJECTED as PX4 v1.15.4
        assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        h.step()
        assert any(t.startswith("Arming denied") for t in _texts(h.gcs))
        assert _upload(h, h.gcs, _items(3)).type == mavlink.MAV_MISSION_ACCEPTED
        assert [it.z for it in core.mission()] == [5.0, 6.0, 7.0]
        assert [m.seq for m in _download(h, h.api)] == [0, 1, 2]
        bad = _items(1)
        bad[0].z = math.nan  # a waypoint without altitude: the core refuses, we say why
        ack = _upload(h, h.gcs, bad)
        assert ack.type == mavlink.MAV_MISSION_DENIED
        h.step()
        assert any("altitude" in t for t in _texts(h.gcs))
        assert len(core.mission()) == 3
    finally:
        h.close()


# -- ports, cost -----------------------------------------------------------------------------


def test_default_ports_and_peer_replies():
    """PX4 SITL's ports: binds 18570/14580 on 127.0.0.1, sends to 14550/14540; a client on
    any other port gets answers once it has sent a valid packet."""
    try:
        ep = GcsEndpoints(FakeCore())
    except OSError as e:  # another autopilot on this machine owns the PX4 ports
        pytest.skip(f"PX4 SITL ports in use: {e}")
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert ep.local_address("gcs") == ("127.0.0.1", 18570)
        assert ep.local_address("api") == ("127.0.0.1", 14580)
        assert ep.links["gcs"].remote == ("127.0.0.1", 14550)
        assert ep.links["api"].remote == ("127.0.0.1", 14540)
        client.bind(("127.0.0.1", 0))
        client.settimeout(5.0)
        mav = mavlink.MAVLink(None, 255, 190)
        client.sendto(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav),
                      ("127.0.0.1", 18570))
        ep.service(4000)
        data = client.recv(65536)
        got = mavlink.MAVLink(None).parse_buffer(data)
        assert "HEARTBEAT" in [m.get_type() for m in got]
    finally:
        client.close()
        ep.close()


def test_service_cost_per_step(h):
    """Default streams on both links, nobody reading: the per-step cost stays small (the
    deterministic stack must run >= 10x real time with this called every 4 ms)."""
    core = h.core
    ep = h.ep
    t = h.t
    for _ in range(250):
        t += 4000
        ep.service(t)
    n = 2500
    t0 = time.perf_counter()
    for _ in range(n):
        t += 4000
        core.t = t
        ep.service(t)
    per_call = (time.perf_counter() - t0) / n
    print(f"service(): {per_call * 1e6:.1f} us per 4 ms step with default streams")
    assert per_call < 200e-6
