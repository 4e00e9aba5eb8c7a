"""ESTIMATOR_STATUS of our autopilot against real PX4 v1.15.4's on the same flight phase: booted
on the ground in the outdoor world with GPS, "Ready for takeoff" (one PX4 start).

PX4: src/modules/mavlink/streams/ESTIMATOR_STATUS.hpp (estimator_status -> the message),
src/modules/ekf2/EKF/ekf_helper.cpp (get_ekf_soln_status: the flags; get_innovation_test_status:
the ratios), src/modules/mavlink/mavlink_main.cpp (configure_streams_to_default: 0.5 Hz on a
normal link). Measured on PX4 v1.15.4 (this file's fixture): 1 Hz on the onboard API link,
flags 895 (attitude, horizontal and vertical velocity, relative and absolute horizontal
position, absolute vertical position, terrain, predicted relative and absolute horizontal
position), hagl_ratio NaN (no range finder), tas_ratio 0.
"""

from __future__ import annotations

import json
import math
import os
import socket
import statistics
import time

import pytest
from real_px4 import OurSitl, Px4Sitl, px4_instance

from octo_sitl.autopilot.estimator_status import (
    ATTITUDE,
    CONST_POS_MODE,
    POS_HORIZ_ABS,
    POS_HORIZ_REL,
    PRED_POS_HORIZ_ABS,
    PRED_POS_HORIZ_REL,
    VELOCITY_HORIZ,
)

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

N_MESSAGES = 5  # on the API link after "ready"
GPS_FLAGS = 895  # PX4 v1.15.4 on the ground with GPS (measured)


def _collect(conn, gcs_port: int, n: int, ready: bool = False, timeout: float = 120.0
             ) -> tuple[list, list]:
    """`n` ESTIMATOR_STATUS on the API link `conn` once the vehicle is `ready` (else once
    SYS_STATUS's pre-arm bit says so) and those of the GCS link (a heartbeat to its local port
    makes us its peer) meanwhile: (api messages, gcs messages)."""
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.setblocking(False)
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    me = mavlink.MAVLink(None, srcSystem=246, srcComponent=190)
    api, got_gcs = [], []
    last_hb = 0.0
    deadline = time.monotonic() + timeout
    try:
        while len(api) < n:
            assert time.monotonic() < deadline, f"{len(api)} ESTIMATOR_STATUS in {timeout} s"
            if time.monotonic() - last_hb > 0.5:
                gcs.sendto(me.heartbeat_encode(6, 8, 0, 0, 4).pack(me),
                           ("127.0.0.1", gcs_port))
                last_hb = time.monotonic()
            m = conn.recv_match(type=["SYS_STATUS", "ESTIMATOR_STATUS"], blocking=True,
                                timeout=0.1)
            if m is not None and m.get_type() == "SYS_STATUS":
                ready = ready or bool(m.onboard_control_sensors_health
                                      & mavlink.MAV_SYS_STATUS_PREARM_CHECK)
            elif m is not None and ready:
                api.append(m)
            while True:
                try:
                    data = gcs.recv(65535)
                except BlockingIOError:
                    break
                got_gcs += [g for g in parser.parse_buffer(data) or ()
                            if g.get_type() == "ESTIMATOR_STATUS"]
    finally:
        gcs.close()
    return api, got_gcs


@pytest.fixture(scope="module")
def px4_status(px4_build, tmp_path_factory):
    """Real PX4's ESTIMATOR_STATUS on the ground with GPS (speed 2)."""
    run = tmp_path_factory.mktemp("px4-estimator-status") / "run"
    with px4_instance() as n, Px4Sitl(px4_build, run, n, args=["--speed", "2"]) as sitl:
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{sitl.api_port}",
                                          source_system=245)
        try:
            assert conn.wait_heartbeat(timeout=120) is not None, sitl.tail()
            sitl.wait_console("Ready for takeoff", timeout=180)
            # not ready=True: the API socket still holds the messages PX4 sent before it
            # was ready (flags 228, before GPS fusion); SYS_STATUS's pre-arm bit orders them
            api, gcs = _collect(conn, 18570 + n, N_MESSAGES)
        finally:
            conn.close()
        sitl.stop()
    return api, gcs


@pytest.fixture(scope="module")
def our_status(tmp_path_factory):
    """Our autopilot's on the same phase (lockstep as fast as it goes)."""
    run = tmp_path_factory.mktemp("ours-estimator-status")
    (run / "params.json").write_text(json.dumps({}))
    with px4_instance() as n, OurSitl(run, n, plant_args=["--speed", "0"]) as sitl:
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{sitl.api_port}",
                                          source_system=245)
        try:
            assert conn.wait_heartbeat(timeout=120) is not None, sitl.tail()
            api, gcs = _collect(conn, 18570 + n, N_MESSAGES + 4)
        finally:
            conn.close()
    return api, gcs


def _interval_s(msgs: list) -> float:
    """The median spacing of the messages' time_usec, s (a datagram lost under load doubles
    one spacing, not the median)."""
    t = [m.time_usec for m in msgs]
    return statistics.median(b - a for a, b in zip(t, t[1:], strict=False)) * 1e-6


def test_px4_v1154_estimator_status_on_the_ground_with_gps(px4_status):
    """What ours is held to (a change of PX4 shows here first): 1 Hz on the onboard link in
    PX4's sim time, flags 895, finite ratios below 1 for GPS and the barometer, hagl NaN."""
    api, _ = px4_status
    assert abs(_interval_s(api) - 1.0) < 0.05
    assert {m.flags for m in api} == {GPS_FLAGS}
    for m in api:
        assert 0.0 <= m.vel_ratio < 1.0 and 0.0 <= m.pos_horiz_ratio < 1.0
        assert 0.0 <= m.pos_vert_ratio < 1.0 and 0.0 <= m.mag_ratio < 1.0
        assert math.isnan(m.hagl_ratio) and m.tas_ratio == 0.0
        assert 0.0 < m.pos_horiz_accuracy < 1.0 and 0.0 < m.pos_vert_accuracy < 1.0


def test_ours_streams_estimator_status_as_px4_on_the_same_phase(px4_status, our_status):
    """Ours: the same flags as PX4's on the same phase, the same rate on the API link
    (1 Hz of sim time) and PX4's 0.5 Hz on the GCS link, ratios in PX4's range (finite
    below 1 where GPS and the barometer are fused, hagl NaN, tas 0)."""
    px4_api, _ = px4_status
    api, gcs = our_status
    assert {m.flags for m in api} == {m.flags for m in px4_api} == {GPS_FLAGS}
    need = ATTITUDE | VELOCITY_HORIZ | POS_HORIZ_REL | POS_HORIZ_ABS | PRED_POS_HORIZ_REL \
        | PRED_POS_HORIZ_ABS
    assert all(m.flags & need == need and not m.flags & CONST_POS_MODE for m in api)
    assert abs(_interval_s(api) - _interval_s(px4_api)) < 0.02
    assert len(gcs) >= 2 and abs(_interval_s(gcs) - 2.0) < 0.02, [m.time_usec for m in gcs]
    for m in api:
        assert 0.0 <= m.vel_ratio < 1.0 and 0.0 <= m.pos_horiz_ratio < 1.0
        assert 0.0 <= m.pos_vert_ratio < 1.0 and 0.0 <= m.mag_ratio < 1.0
        assert math.isnan(m.hagl_ratio) and m.tas_ratio == 0.0
        assert 0.0 < m.pos_horiz_accuracy < 1.0 and 0.0 < m.pos_vert_accuracy < 1.0
