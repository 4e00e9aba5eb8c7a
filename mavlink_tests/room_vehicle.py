"""The API link to PX4 or our autopilot where there is no GPS (the room, the pipe), and the
flight steps the PX4 comparisons share (test_real_px4_mocap, test_autopilot_mocap,
test_autopilot_flow, tools/px4_pipe_flow.py): the origin, arming, the take-off to Hold, and
DO_REPOSITION legs along the local x axis."""

from __future__ import annotations

import math
import os
import time

import numpy as np

from octo_sitl.physics.environment import PX4_HOME, Home, LocalProjection

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

AUTO_LOITER = 3 << 24 | 4 << 16  # PX4 custom mode AUTO.LOITER (Hold)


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
        self.altitudes: list[tuple[float, float]] = []  # (PX4 time s, m up), every sample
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
                    self.altitudes.append((m.time_boot_ms * 1e-3, -m.z))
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

    def wait_altitude(self, target: float, tol: float, what: str = "the take-off altitude",
                      wall_timeout: float = 180.0) -> float:
        """Wait for the first LOCAL_POSITION_NED sample from now on within `tol` m of `target`
        m up, or two consecutive ones on either side of it; return its PX4 time, s. Every
        sample is checked: under load one pump reads a burst, and a climb can pass a 5 cm band
        between two looks at the latest one."""
        i = max(len(self.altitudes) - 1, 0)
        hit: list[float] = []

        def reached() -> bool:
            nonlocal i
            a = self.altitudes
            while not hit and i < len(a):
                t, alt = a[i]
                before = a[i - 1][1] - target if i > 0 else 0.0
                if abs(alt - target) < tol or (alt - target) * before < 0.0:
                    hit.append(t)
                i += 1
            return bool(hit)

        self.wait(reached, what, wall_timeout)
        return hit[0]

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

    def take_off_to_hold(self, alt: float = math.nan) -> None:
        """SET_GPS_GLOBAL_ORIGIN, GLOBAL_POSITION_INT, arm, MAV_CMD_NAV_TAKEOFF (to `alt` m,
        NaN: MIS_TAKEOFF_ALT), wait for Hold in the air."""
        self.set_origin()
        self.wait(lambda: self.global_count > 10, "GLOBAL_POSITION_INT after the origin")
        self.arm()
        self.command(mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan,
                     math.nan, alt)
        self.wait(lambda: self.mode == AUTO_LOITER and self.landed_state == 2,
                  "the take-off to end in Hold")

    def legs_along_x(self, targets: tuple[float, ...], alt: float, tol: float = 0.3,
                     speed: float = 1.0) -> dict[str, float]:
        """DO_REPOSITION (at `speed` m/s, `alt` m) to each local x in `targets` on the axis
        y = 0, waiting until the local x is within `tol`; the sim times of each "go X" and
        "at X"."""
        proj = LocalProjection(Home(PX4_HOME.latitude_deg, PX4_HOME.longitude_deg, 0.0))
        marks: dict[str, float] = {}
        for target in targets:
            lat, lon, _ = proj.to_geodetic(target, 0.0, 0.0)
            marks[f"go {target:g}"] = self.t
            self.conn.mav.command_int_send(
                self.conn.target_system, 1, 0, mavutil.mavlink.MAV_CMD_DO_REPOSITION, 0, 0,
                speed, 1, 0, math.nan, round(lat * 1e7), round(lon * 1e7), alt)
            self.wait(lambda target=target: self.local is not None
                      and abs(self.local[0] - target) < tol, f"{target:g} m", 300.0)
            marks[f"at {target:g}"] = self.t
        return marks


def check_dropout_events(events: str, drop: tuple[float, float]) -> None:
    """The plant's events mark the dropouts (the first at drop[0]); no contact, no crash."""
    marks = [ln for ln in events.splitlines() if " mocap: dropout" in ln]
    assert len(marks) >= 3 and f"sim={drop[0]:.3f}s" in marks[0], marks
    assert " contact: " not in events and " crash: " not in events


def hover_excursion(log: dict, drop: tuple[float, float]) -> tuple[float, float]:
    """The truth's largest distance (m) from the hover point (its mean over the 5 s before
    drop[0]) from drop[0] to 3 s after drop[1], and the hover point's z (m, NED)."""
    t = log["time_usec"] * 1e-6
    before = (t >= drop[0] - 5.0) & (t < drop[0])
    during = (t >= drop[0]) & (t < drop[1] + 3.0)
    x0, y0, z0 = (float(np.mean(log[k][before])) for k in ("x", "y", "z"))
    dev = np.sqrt((log["x"][during] - x0) ** 2 + (log["y"][during] - y0) ** 2
                  + (log["z"][during] - z0) ** 2)
    return float(dev.max()), z0


PIPE_ALT = 0.5  # m, the pipe world's axis above its bed


def fly_pipe(v: RoomVehicle, run_m: float, hold_s: float = 2.0) -> dict[str, float]:
    """The pipe flight of tools/px4_pipe_flow.py on a booted vehicle (PX4 or ours): the
    origin, MIS_TAKEOFF_ALT 0.5 m, take-off to Hold, `hold_s` of Hold, DO_REPOSITION at 1 m/s
    to `run_m` along the axis and back, land, disarm. The legs' sim times (legs_along_x)."""
    v.conn.mav.param_set_send(v.conn.target_system, 1, b"MIS_TAKEOFF_ALT", PIPE_ALT,
                              mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
    v.take_off_to_hold(PIPE_ALT)
    t0 = v.wait_altitude(PIPE_ALT, 0.1)
    v.wait(lambda: v.t > t0 + hold_s, "the Hold")
    marks = v.legs_along_x((run_m, 0.0), PIPE_ALT)
    v.command(mavutil.mavlink.MAV_CMD_NAV_LAND)
    v.wait(lambda: not v.armed, "landing and disarming", 300.0)
    return marks


def pipe_figures(log: dict, events: str, marks: dict[str, float], run_m: float) -> dict:
    """The truth over the two legs (from "go run_m" to "at 0"): lateral RMS and max (m),
    height mean / min / max (m), north max (m), the contacts and crashes (event lines), and
    the legs' durations (s)."""
    t = log["time_usec"] * 1e-6
    w = (t >= marks[f"go {run_m:g}"]) & (t <= marks["at 0"])
    y, z, x = log["y"][w], log["z"][w], log["x"][w]
    return {"lateral_rms": float(np.sqrt(np.mean(y * y))), "lateral_max": float(np.abs(y).max()),
            "height_mean": float(-z.mean()), "height_min": float(-z.max()),
            "height_max": float(-z.min()), "north_max": float(x.max()),
            "hits": [ln for ln in events.splitlines() if " contact: " in ln or " crash: " in ln],
            "out_s": marks[f"at {run_m:g}"] - marks[f"go {run_m:g}"],
            "back_s": marks["at 0"] - marks["go 0"]}
