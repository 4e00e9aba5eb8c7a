"""MAV_CMD_DO_ORBIT on our autopilot, as MAVSDK's `do_orbit` example flies it, by a pymavlink
client on the API link of `OurSitl` (plant + autopilot as separate processes, PX4 instance
ports): arm, take off, DO_ORBIT as COMMAND_INT (MAVSDK's Action::do_orbit: frame GLOBAL, the
example's radius 10 m, 2 m/s, yaw HOLD_FRONT_TO_CIRCLE_CENTER, centre lat/lon, altitude home +
10 m AMSL in frame GLOBAL_RELATIVE_ALT_INT: PX4 v1.15's mavlink_receiver.cpp passes COMMAND_INT's
z on as param7 whatever the frame, and real PX4 flew the example 9.6 m above home), then
Return. The vehicle must circle the centre at the radius and speed (truth:
the plant's log.csv), clockwise for a positive radius, facing the centre.

PX4 v1.15: src/modules/commander/Commander.cpp (VEHICLE_CMD_DO_ORBIT: the user's mode becomes
NAVIGATION_STATE_ORBIT), src/modules/commander/px4_custom_mode.h (HEARTBEAT custom mode: main
POSCTL 3, sub-mode PX4_CUSTOM_SUB_MODE_POSCTL_ORBIT 1), src/modules/flight_mode_manager/tasks/
Orbit/FlightTaskOrbit.cpp (param1 radius, sign = direction; param2 speed; param3 yaw
behaviour; param5/6 centre; param7 altitude AMSL; _sanitizeParams; the circle setpoints and
the yaw to the centre; orbit_status -> ORBIT_EXECUTION_STATUS).
"""

from __future__ import annotations

import math
import time

import numpy as np
from pymavlink import mavutil
from real_px4 import OurSitl, px4_instance

from octo_sitl.autopilot.interface import CommandResult, FlightMode
from octo_sitl.autopilot.navigation.orbit import sanitise
from octo_sitl.physics.environment import EARTH_RADIUS_M

RADIUS, SPEED = 10.0, 2.0  # the example's
CENTER = (47.398036222362471, 8.5450146439425509)  # the example's centre, deg
ORBIT_SIM_S = 75.0  # sim s of orbit flown before Return (approach + over a lap)


def test_sanitise_as_px4():
    """FlightTaskOrbit::_sanitizeParams: radius to [1, MC_ORBIT_RAD_MAX], |v| <= 10 m/s, then
    v^2 < 2 r (the speed is lowered, not the radius)."""
    assert sanitise(10.0, 2.0, 1000.0) == (10.0, 2.0)
    assert sanitise(0.2, 3.0, 1000.0) == (1.0, math.sqrt(2.0))
    r, v = sanitise(5000.0, -30.0, 1000.0)
    assert (r, v) == (1000.0, -10.0)
    r, v = sanitise(8.0, 5.0, 1000.0)
    assert r == 8.0 and v == math.sqrt(16.0)


class Client:
    """A ground station on the API link (heartbeats at 1 Hz)."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=245,
                                               source_component=190)
        assert self.conn.wait_heartbeat(timeout=240) is not None  # cold start, loaded machine
        self._beat = 0.0
        self.last: dict[str, object] = {}

    def pump(self, timeout: float = 0.2):
        if time.monotonic() - self._beat > 1.0:
            self.conn.mav.heartbeat_send(6, 8, 0, 0, 0)
            self._beat = time.monotonic()
        m = self.conn.recv_match(blocking=True, timeout=timeout)
        if m is not None and m.get_srcSystem() == self.conn.target_system:
            self.last[m.get_type()] = m
        return m

    def until(self, what, timeout: float, why: str):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.pump()
            got = what()
            if got:
                return got
        raise AssertionError(f"timed out: {why}")

    def command(self, cmd: int, *params: float, use_int: bool = False,
                xyz: tuple[int, int, float] = (0, 0, 0.0), frame: int = 0) -> int:
        ts = self.conn.target_system
        if use_int:
            self.conn.mav.command_int_send(ts, 1, frame, cmd, 0, 0, *params[:4], *xyz)
        else:
            self.conn.mav.command_long_send(ts, 1, cmd, 0, *params)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            m = self.pump()
            if m is not None and m.get_type() == "COMMAND_ACK" and m.command == cmd:
                return int(m.result)
        raise AssertionError(f"no COMMAND_ACK for {cmd}")


def _ned(lat: float, lon: float, lat0: float, lon0: float) -> tuple[float, float]:
    """Local north, east (m) of lat/lon from the origin (flat at these distances: < 1 mm)."""
    return (math.radians(lat - lat0) * EARTH_RADIUS_M,
            math.radians(lon - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0)))


def test_do_orbit_example_circles_the_centre(tmp_path):
    nan = math.nan
    with px4_instance() as n, OurSitl(tmp_path / "ours", n) as sitl:
        c = Client(sitl.api_port)
        try:
            c.until(lambda: "HOME_POSITION" in c.last and "GLOBAL_POSITION_INT" in c.last,
                    240, "home and a global position")
            c.until(lambda: c.command(400, 1, 0, 0, 0, 0, 0, 0) == CommandResult.ACCEPTED,
                    120, "arming accepted")
            assert c.command(22, 0, 0, 0, nan, nan, nan, nan) == CommandResult.ACCEPTED
            c.until(lambda: c.last["GLOBAL_POSITION_INT"].relative_alt > 2000, 120,
                    "take-off to MIS_TAKEOFF_ALT")
            home = c.last["HOME_POSITION"]
            home_lat, home_lon, home_amsl = home.latitude * 1e-7, home.longitude * 1e-7, \
                home.altitude * 1e-3
            # z AMSL in a relative-altitude frame, as MAVSDK's do_orbit example reaches PX4,
            # which ignores the frame (ours flew the AMSL value as a height: 155 m, climbing)
            res = c.command(34, RADIUS, SPEED, 0, nan, use_int=True,
                            xyz=(int(round(CENTER[0] * 1e7)), int(round(CENTER[1] * 1e7)),
                                 home_amsl + 10.0), frame=6)
            assert res == CommandResult.ACCEPTED
            c.until(lambda: c.last["HEARTBEAT"].custom_mode == FlightMode.ORBIT, 30,
                    "HEARTBEAT in ORBIT (POSCTL / ORBIT)")
            st = c.until(lambda: c.last.get("ORBIT_EXECUTION_STATUS"), 30,
                         "ORBIT_EXECUTION_STATUS")
            assert abs(st.radius - RADIUS) < 1e-3 and st.frame == 0
            assert abs(st.x - round(CENTER[0] * 1e7)) <= 2 and \
                abs(st.y - round(CENTER[1] * 1e7)) <= 2
            assert abs(st.z - (home_amsl + 10.0)) < 0.05
            t0 = c.last["GLOBAL_POSITION_INT"].time_boot_ms
            c.until(lambda: c.last["GLOBAL_POSITION_INT"].time_boot_ms - t0 >
                    ORBIT_SIM_S * 1e3, 600, f"{ORBIT_SIM_S:g} sim s of orbit")
            assert c.last["HEARTBEAT"].custom_mode == FlightMode.ORBIT
            assert c.command(20, 0, 0, 0, 0, 0, 0, 0) == CommandResult.ACCEPTED
        finally:
            c.conn.close()
    # the autopilot's own circle (its estimate, local NED from its home: the centre exact)
    est = tmp_path / "ours" / "autopilot" / "estimate.csv"
    cols = est.read_text().split("\n", 1)[0].split(",")
    data = np.genfromtxt(est, delimiter=",", skip_header=1)
    te, xe, ye, ze, xt, yt, mode = (data[:, cols.index(k)] for k in
                                    ("t", "x", "y", "z", "x_true", "y_true", "mode"))
    cn, ce = _ned(*CENTER, home_lat, home_lon)
    d_est = np.hypot(xe - cn, ye - ce)
    orbit = (mode == FlightMode.ORBIT) & (np.abs(d_est - RADIUS) < 2.0) & (np.abs(-ze - 10) < 0.8)
    settled = orbit & (te > te[int(np.argmax(orbit))] + 5.0)
    assert settled.sum() > 1000, "less than 20 s on the circle"  # 50 Hz rows
    r_est = d_est[settled]
    ang = np.unwrap(np.arctan2(ye[settled] - ce, xe[settled] - cn))
    # the truth (plant log.csv) over the same time span: a circle fitted to it
    log = tmp_path / "ours" / "plant" / "log.csv"
    with open(log) as f:
        cols = f.readline().strip().split(",")
    t, x, y, vx, vy, psi = np.loadtxt(
        log, delimiter=",", skiprows=1, ndmin=2,
        usecols=[cols.index(k) for k in ("t", "x", "y", "vx", "vy", "psi")]).T
    span = (t >= te[settled][0]) & (t <= te[settled][-1])
    X, Y = x[span], y[span]
    fx, fy, fc = np.linalg.lstsq(np.c_[2 * X, 2 * Y, np.ones(len(X))], X * X + Y * Y,
                                 rcond=None)[0]
    r_fit = math.sqrt(fc + fx * fx + fy * fy)
    r_true = np.hypot(X - fx, Y - fy)
    speed = np.hypot(vx[span], vy[span])
    to_center = np.arctan2(fy - Y, fx - X)
    yaw_err = np.degrees(np.abs(np.angle(np.exp(1j * (psi[span] - to_center)))))
    print(f"orbit: commanded r {RADIUS:g} m, {SPEED:g} m/s; estimate r {r_est.mean():.3f} m "
          f"(min {r_est.min():.3f}, max {r_est.max():.3f}); truth fitted r {r_fit:.3f} m "
          f"(min {r_true.min():.3f}, max {r_true.max():.3f}), centre "
          f"{math.hypot(fx - cn, fy - ce):.2f} m off, speed {speed.mean():.3f} m/s "
          f"(min {speed.min():.3f}, max {speed.max():.3f});"
          f" swept {math.degrees(ang[-1] - ang[0]):.0f} deg in "
          f"{te[settled][-1] - te[settled][0]:.1f} s; yaw to centre within {yaw_err.max():.1f} deg")
    # what the autopilot flies: the commanded circle on its estimate
    assert abs(r_est.mean() - RADIUS) < 0.05 and np.abs(r_est - RADIUS).max() < 0.2
    assert ang[-1] - ang[0] > math.radians(270.0)  # clockwise seen from above: angle grows
    # where the vehicle went (the estimate's error with sensor noise included)
    assert abs(r_fit - RADIUS) < 0.6 and math.hypot(fx - cn, fy - ce) < 1.0
    assert abs(speed.mean() - SPEED) < 0.15
    assert yaw_err.max() < 8.0
