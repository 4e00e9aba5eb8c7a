"""An offboard attitude setpoint sequence flown over MAVLink (pymavlink), the same against real
PX4 and against our autopilot, timed in the autopilot's sim time (ATTITUDE.time_boot_ms).

`fly_sequence(conn)`: stream SET_ATTITUDE_TARGET (attitude quaternion + normalised thrust,
body rates ignored) at `rate_hz` wall clock and at once after every new ATTITUDE (asked for
at 250 Hz), switch to OFFBOARD, arm, run `SEQUENCE` from the first telemetry after arming,
then AUTO.LAND and wait for the disarm. Returns the sim time (s since the autopilot's boot)
at which the sequence started. The sequence's clock is the newest ATTITUDE stamp: it never
runs ahead of the autopilot nor back (a wall-clock guess between stamps did both under
load, where the sim runs slower than the wall clock: a doublet edge sent, taken back for a
step, then sent again).

The sequence (open loop in position, so both vehicles must share the law to share the path):
climb at thrust 0.40 for 1 s, brake at the mirror thrust about hover for 1 s, hover, then a
roll doublet, a pitch doublet and a 30 deg yaw step, with the thrust raised by 1 / cos(tilt).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

OFFBOARD = (mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0)
AUTO_LAND = (mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 6)
IGNORE_RATES = 0b00000111  # ATTITUDE_TARGET_TYPEMASK body roll/pitch/yaw rate ignore


def sequence(t: float, hover: float) -> tuple[float, float, float, float]:
    """(roll, pitch, yaw (rad), normalised thrust) at t s into the sequence."""
    d8 = math.radians(8.0)
    roll = pitch = yaw = 0.0
    up = 0.40
    if t < 1.0:
        thrust = up
    elif t < 2.0:
        thrust = 2 * hover - up
    else:
        thrust = hover
        if 3.0 <= t < 3.8:
            roll = d8
        elif 3.8 <= t < 4.6:
            roll = -d8
        elif 6.0 <= t < 6.8:
            pitch = -d8
        elif 6.8 <= t < 7.6:
            pitch = d8
        if t >= 9.0:
            yaw = math.radians(30.0)
        thrust = hover / (math.cos(roll) * math.cos(pitch))
    return roll, pitch, yaw, thrust


DURATION = 11.0  # s of sequence


def euler_quaternion(phi: float, theta: float, psi: float) -> list[float]:
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]


class SequenceError(AssertionError):
    pass


def _set_mode(conn, mode) -> None:
    conn.mav.command_long_send(conn.target_system, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0,
                               *mode, 0, 0, 0, 0)


def fly_sequence(conn, hover: float, *, rate_hz: float = 50.0, timeout: float = 120.0,
                 log: Callable[[str], None] = lambda s: None) -> float:
    """Fly `sequence` (see the module docstring); returns its start in sim time (s)."""
    mav = conn.mav
    sysid = conn.target_system
    period = 1.0 / rate_hz
    sim_t = [None]
    fresh = [False]  # an ATTITUDE newer than the last setpoint came
    armed = [False]
    landed_state = [0]
    texts: list[str] = []

    def pump() -> None:
        while True:
            m = conn.recv_match(blocking=False)
            if m is None:
                return
            k = m.get_type()
            if m.get_srcSystem() != sysid:
                continue
            if k == "ATTITUDE":
                t = m.time_boot_ms * 1e-3
                if sim_t[0] is None or t > sim_t[0]:
                    sim_t[0] = t
                    fresh[0] = True
            elif k == "HEARTBEAT" and m.get_srcComponent() == 1:
                armed[0] = bool(m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            elif k == "EXTENDED_SYS_STATE":
                landed_state[0] = m.landed_state
            elif k == "STATUSTEXT":
                texts.append(m.text)
                log(m.text)

    def now() -> float:
        """Sim time now: the newest ATTITUDE stamp (every 4 ms of sim time)."""
        return sim_t[0]

    def send(roll: float, pitch: float, yaw: float, thrust: float) -> None:
        ms = int((sim_t[0] or 0.0) * 1e3) & 0xFFFFFFFF
        mav.set_attitude_target_send(ms, sysid, 1, IGNORE_RATES,
                                     euler_quaternion(roll, pitch, yaw), 0, 0, 0, thrust)

    def stream_until(cond: Callable[[], bool], what: str, setpoint, limit: float) -> None:
        deadline = time.monotonic() + limit
        nxt = time.monotonic()
        while not cond():
            if time.monotonic() > deadline:
                raise SequenceError(f"timed out waiting for {what}; autopilot said: "
                                    f"{texts[-5:]}")
            pump()
            now = time.monotonic()
            if now >= nxt or fresh[0]:
                fresh[0] = False
                send(*setpoint())
                nxt = now + period
            time.sleep(0.001)

    for name, hz in (("ATTITUDE", 250.0), ("EXTENDED_SYS_STATE", 10.0)):
        msg_id = getattr(mavutil.mavlink, f"MAVLINK_MSG_ID_{name}")
        mav.command_long_send(sysid, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                              msg_id, 1e6 / hz, 0, 0, 0, 0, 0)
    idle = lambda: (0.0, 0.0, 0.0, 0.0)  # noqa: E731
    stream_until(lambda: sim_t[0] is not None, "telemetry", idle, timeout)
    t_mode = time.monotonic()

    def offboard_armed() -> bool:
        nonlocal t_mode
        if not armed[0] and time.monotonic() - t_mode > 0.5:
            _set_mode(conn, OFFBOARD)
            mav.command_long_send(sysid, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                  1, 0, 0, 0, 0, 0, 0)
            t_mode = time.monotonic()
        return armed[0]

    stream_until(offboard_armed, "arming in OFFBOARD", idle, timeout)
    start = sim_t[0]
    log(f"sequence starts at sim time {start:.3f} s")
    stream_until(lambda: now() - start >= DURATION, "the end of the sequence",
                 lambda: sequence(now() - start, hover), timeout)
    t_mode = 0.0

    def landing() -> bool:
        nonlocal t_mode
        if time.monotonic() - t_mode > 1.0:
            _set_mode(conn, AUTO_LAND)
            t_mode = time.monotonic()
        return not armed[0]

    stream_until(landing, "landing and disarm", lambda: sequence(DURATION, hover), timeout)
    return start


def connect(port: int, timeout: float = 120.0):
    """pymavlink connection listening on UDP `port`, after the autopilot's heartbeat."""
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=245)
    hb = conn.wait_heartbeat(timeout=timeout)
    if hb is None:
        conn.close()
        raise SequenceError(f"no heartbeat on UDP {port}")
    return conn
