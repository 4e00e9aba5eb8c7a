"""The mission protocol's fence/rally and error paths against a pymavlink ground station
over UDP (FakeCore behind the endpoints), as PX4's src/modules/mavlink/mavlink_mission.cpp
answers them; the coordinate check at upload is stricter than PX4 v1.15.4 (which accepts
latitude 95 deg: measured, issue 8)."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("MAVLINK20", "1")
from gcs_helpers import HOME, FakeCore, Harness  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402
from test_gcs_endpoint import _download, _is, _items, _texts, _upload  # noqa: E402


@pytest.fixture
def h(tmp_path):
    harness = Harness(FakeCore(tmp_path / "params.json"))
    yield harness
    harness.close()


def _item(seq: int, lat: float, lon: float, cmd: int = mavlink.MAV_CMD_NAV_WAYPOINT,
          mtype: int = 0, p1: float = 0.0):
    return mavlink.MAVLink_mission_item_int_message(
        1, 1, seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, cmd, 0, 1, p1, 0, 0, 0,
        round(lat * 1e7), round(lon * 1e7), 5.0, mtype)


def test_out_of_range_coordinates_are_refused_at_upload(h):
    ok = _item(0, HOME[0], HOME[1])
    for bad, code in ((_item(1, 95.0, HOME[1]), mavlink.MAV_MISSION_INVALID_PARAM5_X),
                      (_item(1, HOME[0], 200.0), mavlink.MAV_MISSION_INVALID_PARAM6_Y),
                      (_item(1, -90.5, HOME[1]), mavlink.MAV_MISSION_INVALID_PARAM5_X)):
        ack = _upload(h, h.gcs, [ok, bad])
        assert ack.type == code
        assert h.core.mission() == []  # nothing stored
    assert any("out of range" in t for t in _texts(h.gcs))
    # float MISSION_ITEM (degrees): the same check
    h.gcs.send(mavlink.MAVLink_mission_count_message(1, 1, 1, 0))
    h.wait(h.gcs, _is("MISSION_REQUEST_INT"))
    h.gcs.send(mavlink.MAVLink_mission_item_message(
        1, 1, 0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, 16, 0, 1, 0, 0, 0, 0, 47.0, 181.0, 5.0,
        0))
    assert h.wait(h.gcs, _is("MISSION_ACK")).type == mavlink.MAV_MISSION_INVALID_PARAM6_Y
    assert _upload(h, h.gcs, [ok]).type == mavlink.MAV_MISSION_ACCEPTED  # and free again


def test_unknown_mission_type_gets_error_acks_as_px4(h):
    """mavlink_mission.cpp: REQUEST_LIST of type 7 -> MISSION_COUNT 0 of type 7; then
    MISSION_REQUEST_INT 0 of it -> MISSION_ACK MAV_MISSION_ERROR; MISSION_COUNT > 0 of it ->
    MAV_MISSION_NO_SPACE (PX4 v1.15.4 measured, test_px4_compare.py)."""
    h.gcs.send(mavlink.MAVLink_mission_request_list_message(1, 1, 7))
    count = h.wait(h.gcs, _is("MISSION_COUNT"))
    assert (count.count, count.mission_type) == (0, 7)
    h.gcs.send(mavlink.MAVLink_mission_request_int_message(1, 1, 0, 7))
    ack = h.wait(h.gcs, _is("MISSION_ACK"))
    assert ack.type == mavlink.MAV_MISSION_ERROR and ack.mission_type == 7
    h.gcs.send(mavlink.MAVLink_mission_count_message(1, 1, 2, 7))
    assert h.wait(h.gcs, _is("MISSION_ACK")).type == mavlink.MAV_MISSION_NO_SPACE


def test_fence_upload_download_and_clear_all(h):
    fence = [_item(i, HOME[0] + dn, HOME[1] + de,
                   mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 1, 4.0)
             for i, (dn, de) in enumerate([(1e-4, 1e-4), (1e-4, -1e-4), (-1e-4, -1e-4),
                                           (-1e-4, 1e-4)])]
    ack = _upload(h, h.gcs, fence, mavlink.MAV_MISSION_TYPE_FENCE)
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and ack.mission_type == 1
    got = _download(h, h.api, mavlink.MAV_MISSION_TYPE_FENCE)
    assert [(g.x, g.y, g.command, g.param1) for g in got] == [
        (f.x, f.y, f.command, 4.0) for f in fence]
    assert _upload(h, h.gcs, _items(2)).type == mavlink.MAV_MISSION_ACCEPTED
    # an item of another type inside a fence upload ends it with an error (PX4)
    h.gcs.send(mavlink.MAVLink_mission_count_message(1, 1, 2, 1))
    h.wait(h.gcs, _is("MISSION_REQUEST_INT"))
    h.gcs.send(_items(1)[0])  # mission_type 0
    assert h.wait(h.gcs, _is("MISSION_ACK")).type == mavlink.MAV_MISSION_ERROR
    h.gcs.send(mavlink.MAVLink_mission_clear_all_message(1, 1, mavlink.MAV_MISSION_TYPE_ALL))
    assert h.wait(h.gcs, _is("MISSION_ACK")).type == mavlink.MAV_MISSION_ACCEPTED
    assert _download(h, h.gcs, mavlink.MAV_MISSION_TYPE_FENCE) == []
    assert h.core.mission() == []


class _SticksCore(FakeCore):
    """FakeCore that records manual input and converts global positions (flat earth)."""

    def __init__(self, path) -> None:
        super().__init__(path)
        self.sticks: list[tuple] = []

    def manual_control(self, x, y, z, r) -> None:
        self.sticks.append((x, y, z, r))

    def to_local(self, lat, lon, alt):
        return ((lat - HOME[0]) * 111_320.0, (lon - HOME[1]) * 75_000.0, -(alt - HOME[2]))


def test_manual_input_and_global_setpoints_are_validated(tmp_path):
    """mavlink_receiver.cpp ranges: MANUAL_CONTROL x, y, r in [-1000, 1000], z in [0, 1000];
    RC override 0 / UINT16_MAX leave a channel; out-of-range input is dropped (counted)."""
    h = Harness(_SticksCore(tmp_path / "p.json"))
    try:
        h.gcs.send(mavlink.MAVLink_manual_control_message(1, 1000, -500, 750, 0, 0))
        h.gcs.send(mavlink.MAVLink_manual_control_message(1, 1001, 0, 500, 0, 0))  # bad x
        h.gcs.send(mavlink.MAVLink_manual_control_message(1, 0, 0, -1, 0, 0))  # bad z
        h.gcs.send(mavlink.MAVLink_rc_channels_override_message(
            1, 1, 2000, 1000, 1500, 0, 0, 0, 0, 0))
        h.gcs.send(mavlink.MAVLink_rc_channels_override_message(
            1, 1, 65535, 65535, 2000, 1500, 0, 0, 0, 0))  # only throttle and yaw change
        h.gcs.send(mavlink.MAVLink_rc_channels_override_message(
            1, 1, 3000, 1500, 1500, 1500, 0, 0, 0, 0))  # bad channel 1
        h.step()
        assert h.core.sticks == [(1.0, -0.5, 0.75, 0.0), (1.0, 1.0, 0.5, 0.0),
                                 (1.0, 1.0, 1.0, 0.0)]
        assert h.ep.link_stats["gcs"].invalid == 3
        sp = mavlink.MAVLink_set_position_target_global_int_message(
            0, 1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0b0000_1111_1111_1000,
            round((HOME[0] + 1e-4) * 1e7), round(HOME[1] * 1e7), 3.0, 0, 0, 0, 0, 0, 0, 0, 0)
        h.api.send(sp)
        bad = mavlink.MAVLink_set_position_target_global_int_message(
            0, 1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0b0000_1111_1111_1000,
            950_000_000, round(HOME[1] * 1e7), 3.0, 0, 0, 0, 0, 0, 0, 0, 0)
        h.api.send(bad)
        h.step()
        (got,) = h.core.setpoints[-1:]
        assert got.position is not None and abs(got.position[0] - 11.132) < 0.01
        assert abs(got.position[2] + 3.0) < 1e-6  # relative altitude 3 m above home
        assert h.ep.link_stats["api"].invalid == 1
    finally:
        h.close()
