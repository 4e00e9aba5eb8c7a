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

import math
import os
import time

import numpy as np
from real_px4 import Px4Sitl, px4_instance
from test_real_px4_flight import AUTO_LOITER, TAKEOFF_ALT, read_log

from octo_sitl.physics.environment import PX4_HOME

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

HOVER_S = 10.0
ALT_TOL = 0.05


class RoomVehicle:
    """The API link to PX4: sim time, armed, mode, landed state, local position, GPS fix,
    texts."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=245)
        self.t = 0.0
        self.armed = False
        self.mode = 0
        self.landed_state = 0
        self.local = None  # last LOCAL_POSITION_NED (x, y, z)
        self.local_count = 0
        self.gps_fix: list[int] = []  # GPS_RAW_INT fix types seen
        self.global_count = 0  # GLOBAL_POSITION_INT messages
        self.texts: list[tuple[float, str]] = []
        self.modes: list[tuple[float, int]] = []

    def pump(self, timeout: float = 0.2) -> None:
        m = self.conn.recv_match(blocking=True, timeout=timeout)
        while m is not None:
            k = m.get_type()
            if m.get_srcSystem() == self.conn.target_system:
                if k == "ATTITUDE":
                    self.t = m.time_boot_ms * 1e-3
                elif k == "HEARTBEAT" and m.get_srcComponent() == 1:
                    self.armed = bool(m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                    if m.custom_mode != self.mode:
                        self.modes.append((self.t, m.custom_mode))
                    self.mode = m.custom_mode
                elif k == "EXTENDED_SYS_STATE":
                    self.landed_state = m.landed_state
                elif k == "LOCAL_POSITION_NED":
                    self.local = (m.x, m.y, m.z)
                    self.local_count += 1
                elif k == "GPS_RAW_INT":
                    self.gps_fix.append(m.fix_type)
                elif k == "GLOBAL_POSITION_INT":
                    self.global_count += 1
                elif k == "STATUSTEXT":
                    self.texts.append((self.t, m.text))
            m = self.conn.recv_match(blocking=False)

    @property
    def altitude(self) -> float:
        return -self.local[2] if self.local else 0.0

    def command(self, cmd: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(self.conn.target_system, 1, cmd, 0, *p)

    def wait(self, cond, what: str, wall_timeout: float = 180.0) -> None:
        deadline = time.monotonic() + wall_timeout
        while not cond():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out waiting for {what}; PX4 said "
                                     f"{[s for _, s in self.texts[-6:]]}; local position "
                                     f"{self.local}, mode {self.mode}, landed "
                                     f"{self.landed_state}")
            self.pump()

    def set_origin(self) -> None:
        """SET_GPS_GLOBAL_ORIGIN at the plant's home latitude and longitude, altitude 0 (the
        room's floor). With the home's 488 m, EKF2 (vertical aiding active, vision height
        reference) moved its local z by the origin's altitude: measured z = 485.5 m while
        hovering 2.5 m above the floor, so the altitude target was never met."""
        h = PX4_HOME
        self.conn.mav.set_gps_global_origin_send(
            self.conn.target_system, round(h.latitude_deg * 1e7), round(h.longitude_deg * 1e7),
            0, 0)

    def arm(self) -> None:
        last = -10.0

        def armed() -> bool:
            nonlocal last
            if not self.armed and self.t - last > 1.0:
                self.command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                last = self.t
            return self.armed

        self.wait(armed, "arming")

    def close(self) -> None:
        self.conn.close()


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
            v.set_origin()
            v.wait(lambda: v.global_count > 10, "GLOBAL_POSITION_INT after the origin")
            v.arm()
            v.command(mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan,
                      math.nan, math.nan)
            v.wait(lambda: v.mode == AUTO_LOITER and v.landed_state == 2,
                   "the take-off to end in Hold")
            v.wait(lambda: abs(v.altitude - TAKEOFF_ALT) < ALT_TOL, "the take-off altitude")
            t0, t1 = v.t, v.t + HOVER_S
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
            v.set_origin()
            v.wait(lambda: v.global_count > 10, "GLOBAL_POSITION_INT after the origin")
            v.arm()
            v.command(mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan,
                      math.nan, math.nan)
            v.wait(lambda: v.mode == AUTO_LOITER and v.landed_state == 2,
                   "the take-off to end in Hold")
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
    events = (run / "events.log").read_text()
    marks = [ln for ln in events.splitlines() if " mocap: dropout" in ln]
    assert len(marks) >= 3 and f"sim={DROP[0]:.3f}s" in marks[0], marks
    assert " contact: " not in events and " crash: " not in events
    log = read_log(run / "log.csv")
    t = log["time_usec"] * 1e-6
    before = (t >= DROP[0] - 5.0) & (t < DROP[0])
    during = (t >= DROP[0]) & (t < DROP[1] + 3.0)
    x0, y0, z0 = (float(np.mean(log[k][before])) for k in ("x", "y", "z"))
    dev = np.sqrt((log["x"][during] - x0) ** 2 + (log["y"][during] - y0) ** 2
                  + (log["z"][during] - z0) ** 2)
    print(f"\nmocap lost {DROP[0]:g}-{DROP[1]:g} s: largest truth excursion from the hover "
          f"point {dev.max() * 100:.1f} cm (to {DROP[1] + 3:g} s), altitude at the end of "
          f"the dropout {-float(np.interp(DROP[1], t, log['z'])):.3f} m; PX4 modes from "
          f"{DROP[0]:g} s {modes_after}; texts {texts_after}")
    assert -log["z"][-1] < 0.05
    assert modes_after == [] and texts_after == []
    assert dev.max() < 0.10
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
