"""Real PX4 v1.15.4 in the room on motion capture, with no GPS (docs/positioning.md).

`octo-sitl px4 --world room`: the plant sends ODOMETRY (estimator VISION: PX4 v1.15's
simulator_mavlink publishes it as vehicle_visual_odometry, which EKF2 fuses as external vision;
src/modules/simulation/simulator_mavlink/SimulatorMavlink.cpp, handle_message_odometry) and no
HIL_GPS; the launcher installs the airframe's .post file for mocap (EKF2_GPS_CTRL 0,
EKF2_EV_CTRL 15, EKF2_HGT_REF 3, SYS_HAS_GPS 0). PX4 boots, reports its local position
(LOCAL_POSITION_NED) with no GPS fix, prints "Ready for takeoff", arms, takes off
(MAV_CMD_NAV_TAKEOFF, MIS_TAKEOFF_ALT 2.5 m under the 3 m ceiling), hovers 10 s, lands and
disarms. Figures from the plant's truth log.

PX4 v1.15 boots into Hold (AUTO_LOITER), which requires a global position
(failsafe_flags.mode_req_global_position; measured: arming denied, "Resolve system health
failures first", global_position_invalid, with local position valid). A motion-capture user
gives EKF2 its origin, as here: SET_GPS_GLOBAL_ORIGIN (the plant's home, altitude 0) after
boot; EKF2 then has a global position from its local one.

Needs the build of `../shared/px4` (real_px4.py); skips without it unless
OCTO_SITL_REQUIRE_PX4=1.
"""

from __future__ import annotations

import os

import numpy as np
from real_px4 import Px4Sitl, px4_instance
from room_vehicle import RoomVehicle, check_dropout_events, hover_excursion
from test_real_px4_flight import TAKEOFF_ALT, read_log

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

HOVER_S = 10.0
ALT_TOL = 0.05


def test_px4_flies_the_room_on_mocap_without_gps(px4_build, tmp_path):
    """PX4 on motion capture, no GPS: local position before arming, no GPS fix, no global
    position; arms, takes off to 2.5 m, hovers 10 s (truth altitude RMS and drift printed,
    bounded at 5 cm / 5 cm), lands and disarms; the hull never touches the room; the plant
    sent ODOMETRY and no HIL_GPS (its events)."""
    run = tmp_path / "run"
    with px4_instance() as n, Px4Sitl(px4_build, run, n,
                                      args=["--speed", "2", "--world", "room"]) as sitl:
        v = RoomVehicle(sitl.api_port)
        try:
            assert v.conn.wait_heartbeat(timeout=120) is not None, sitl.tail()
            sitl.wait_console("Ready for takeoff", timeout=180)
            v.wait(lambda: v.local_count > 10, "LOCAL_POSITION_NED")
            boot_t = v.t
            assert v.global_count == 0  # no global position before the origin is set
            v.take_off_to_hold()
            t0 = v.wait_altitude(TAKEOFF_ALT, ALT_TOL)
            t1 = t0 + HOVER_S
            v.wait(lambda: v.t >= t1, "the hover")
            v.command(mavutil.mavlink.MAV_CMD_NAV_LAND)
            v.wait(lambda: not v.armed, "PX4 to land and disarm")
        finally:
            v.close()
        assert sitl.stop() == 0, sitl.tail()
    console = (run / "px4.log").read_text(errors="replace")
    events = (run / "events.log").read_text()
    assert "EKF2 positioning mocap" in events
    assert "mocap: ODOMETRY (estimator vision) at 100 Hz" in events
    assert "no GPS: HIL_GPS not sent" in events
    assert " contact: " not in events and " crash: " not in events
    assert all(f <= 1 for f in v.gps_fix), set(v.gps_fix)  # no fix (0/1) if reported at all
    log = read_log(run / "log.csv")
    px4_t = log["time_usec"] * 1e-6
    w = (px4_t >= t0) & (px4_t <= t1)
    alt = -log["z"][w]
    x, y = log["x"][w], log["y"][w]
    alt_rms = float(np.sqrt(np.mean((alt - TAKEOFF_ALT) ** 2)))
    drift = float(np.max(np.hypot(x - x[0], y - y[0])))
    xy_rms = float(np.sqrt(np.mean(x * x + y * y)))
    print(f"\nPX4 on mocap (room, no GPS): local position from {boot_t:.1f} s, "
          f"{v.global_count} GLOBAL_POSITION_INT, GPS fix types {sorted(set(v.gps_fix))}; "
          f"hover truth altitude mean {alt.mean():.3f} m, RMS about {TAKEOFF_ALT} m "
          f"{alt_rms * 100:.1f} cm, drift {drift * 100:.1f} cm, distance from the start "
          f"RMS {xy_rms * 100:.1f} cm over {HOVER_S:g} s; modes {v.modes}; "
          f"'Ready for takeoff' in console: {'Ready for takeoff' in console}")
    assert alt_rms <= 0.05
    assert drift <= 0.05
    assert -log["z"][-1] < 0.05


DROP = (25.0, 27.0)  # s of sim time: motion capture lost for 2 s while hovering
AUTO_LAND = 6 << 24 | 4 << 16  # PX4 custom mode AUTO.LAND
LOST = (36.0, 90.0)  # then lost for good (the reaction after EKF2_NOAID_TOUT)


def test_px4_mocap_lost_for_2_s_while_hovering(px4_build, tmp_path):
    """`--mocap-dropout 25:27`: motion capture lost for 2 s while PX4 hovers in Hold at 2.5 m
    (the take-off is over by ~10 s of sim time). The plant's events mark the dropout.

    PX4's reaction: EKF2 stops the external-vision fusion when samples stop (ev_control.cpp)
    and dead-reckons on the IMU (ekf_helper.cpp, updateHorizontalDeadReckoningstatus); its
    horizontal position stays valid for EKF2_NOAID_TOUT (5 s) of dead reckoning, and commander
    keeps the local position valid while its eph is under COM_POS_FS_EPH (5 m)
    (HealthAndArmingChecks/checks/estimatorCheck.cpp, setModeRequirementFlags). So a 2 s loss
    is no failsafe: PX4 stays in Hold, says nothing, and resumes fusing when the poses return
    (measured in the ULog: cs_ev_pos 0 and inertial dead reckoning from 25.5 s, eph up to
    0.125 m, fusion again at 27.5 s). Asserted here: no mode change and no message from PX4
    from the dropout to 9 s after it, the truth within 10 cm of the hover point, no contact.

    Then lost for good (`--mocap-dropout 36:90`): after EKF2_NOAID_TOUT of dead reckoning the
    local position is invalid; Hold needs it, and commander's failsafe falls back to Descend
    (src/modules/commander/failsafe/failsafe.cpp, the mode-requirement fallback), which PX4
    reports as AUTO.LAND (src/modules/commander/px4_custom_mode.h). Measured: AUTO.LAND in the
    heartbeat at 41.2 s (40.8 s in another run), landed and disarmed (Hold again) by 49.2 s,
    no STATUSTEXT."""
    run = tmp_path / "run"
    args = ["--speed", "2", "--world", "room", "--mocap-dropout", f"{DROP[0]:g}:{DROP[1]:g}",
            "--mocap-dropout", f"{LOST[0]:g}:{LOST[1]:g}"]
    with px4_instance() as n, Px4Sitl(px4_build, run, n, args=args) as sitl:
        v = RoomVehicle(sitl.api_port)
        try:
            assert v.conn.wait_heartbeat(timeout=120) is not None, sitl.tail()
            sitl.wait_console("Ready for takeoff", timeout=180)
            v.wait(lambda: v.local_count > 10, "LOCAL_POSITION_NED")
            v.take_off_to_hold()
            hover_t = v.t
            assert hover_t < DROP[0] - 2.0, f"Hold reached at {hover_t} s: too late"
            v.wait(lambda: v.t >= LOST[0], "the second dropout")
            modes_after = [(t, m) for t, m in v.modes if t >= DROP[0]]
            texts_after = [(round(t, 1), s) for t, s in v.texts if t >= DROP[0] - 0.5]
            v.wait(lambda: not v.armed, "PX4 to land and disarm by itself", 240.0)
            lost_modes = [(round(t, 1), m) for t, m in v.modes if t >= LOST[0]]
            lost_texts = [(round(t, 1), s) for t, s in v.texts if t >= LOST[0]]
            print(f"\nPX4, mocap lost for good from {LOST[0]:g} s: disarmed by {v.t:.1f} s; "
                  f"modes {lost_modes}; texts {lost_texts}")
        finally:
            v.close()
        assert sitl.stop() == 0, sitl.tail()
    check_dropout_events((run / "events.log").read_text(), DROP)
    log = read_log(run / "log.csv")
    t = log["time_usec"] * 1e-6
    dev, _ = hover_excursion(log, DROP)
    print(f"\nmocap lost {DROP[0]:g}-{DROP[1]:g} s: largest truth excursion from the hover "
          f"point {dev * 100:.1f} cm (to {DROP[1] + 3:g} s), altitude at the end of "
          f"the dropout {-float(np.interp(DROP[1], t, log['z'])):.3f} m; PX4 modes from "
          f"{DROP[0]:g} s {modes_after}; texts {texts_after}")
    assert -log["z"][-1] < 0.05
    assert modes_after == [] and texts_after == []
    assert dev < 0.10
    # lost for good: AUTO.LAND (Descend) once the position is invalid, about EKF2_NOAID_TOUT
    # after the last pose (seen in the 1 Hz heartbeat at 40.8 and 41.2 s in two runs);
    # landed and disarmed without a command
    land = [t for t, m in lost_modes if m == AUTO_LAND]
    assert land and LOST[0] + 4.0 <= land[0] <= LOST[0] + 6.6, lost_modes


def test_px4_v115_does_not_fuse_mocap_typed_odometry(px4_build, tmp_path):
    """`--mocap-estimator mocap`: ODOMETRY with estimator_type MOCAP reaches PX4 (its
    simulator_mavlink publishes it as vehicle_mocap_odometry), but EKF2 v1.15 reads only
    vehicle_visual_odometry (src/modules/ekf2/EKF2.hpp, _ev_odom_sub): 30 s of sim time on,
    PX4 has no position (no "Ready for takeoff") and denies arming. (In the ULog of such a
    run: 1,671 vehicle_mocap_odometry samples, no vehicle_visual_odometry, xy_valid never set.)
    Hence the plant's default estimator type VISION."""
    run = tmp_path / "run"
    args = ["--speed", "2", "--world", "room", "--mocap-estimator", "mocap"]
    with px4_instance() as n, Px4Sitl(px4_build, run, n, args=args) as sitl:
        v = RoomVehicle(sitl.api_port)
        try:
            assert v.conn.wait_heartbeat(timeout=120) is not None, sitl.tail()
            v.wait(lambda: v.t >= 30.0, "30 s of sim time")
            v.command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            v.wait(lambda: v.t >= 33.0, "3 more s")
            assert not v.armed
        finally:
            v.close()
        assert sitl.stop() == 0, sitl.tail()
    console = (run / "px4.log").read_text(errors="replace")
    assert "Ready for takeoff" not in console
    assert "mocap: ODOMETRY (estimator mocap)" in (run / "events.log").read_text()
