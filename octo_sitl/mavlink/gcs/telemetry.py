"""Telemetry streams: one builder per message, each link's schedule in sim time, and the
commands that set or query it (SET_MESSAGE_INTERVAL, GET_MESSAGE_INTERVAL, REQUEST_MESSAGE,
GET_HOME_POSITION). PX4: src/modules/mavlink/streams/*.hpp (one class per message) and
mavlink_main.cpp `configure_streams_to_default`.

Streams are paced in sim time (PX4's clocks are sim time in SITL, SPEC §7). Other
microservices add what REQUEST_MESSAGE can ask for with `requestable[msg_id] = emit(link)`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from octo_sitl.autopilot.interface import CommandResult, VehicleKinematics, VehicleStatus
from octo_sitl.mavlink.gcs.commands import Commands
from octo_sitl.mavlink.gcs.core import Dispatch, f32
from octo_sitl.mavlink.gcs.ids import (
    ATTITUDE,
    ATTITUDE_QUATERNION,
    BATTERY_STATUS,
    EXTENDED_SYS_STATE,
    GLOBAL_POSITION_INT,
    GPS_RAW_INT,
    HEARTBEAT,
    HOME_POSITION,
    LOCAL_POSITION_NED,
    MISSION_CURRENT,
    SYS_STATUS,
    VFR_HUD,
    mavlink,
)
from octo_sitl.mavlink.gcs.transport import Link
from octo_sitl.mavlink.simulator_link import clamp_int

# Default stream rates (Hz) as PX4 v1.15 `configure_streams_to_default` sets them for the
# "normal" (GCS) and "onboard" (API) modes; HEARTBEAT 1 Hz on both. PX4 streams GPS_RAW_INT
# "unlimited" (each GPS update, 5-10 Hz) on onboard links: 10 Hz here. MISSION_CURRENT: 1 Hz
# and on every change, MISSION_ITEM_REACHED and STATUSTEXT as they happen.
NORMAL_RATES: dict[int, float] = {
    HEARTBEAT: 1.0, SYS_STATUS: 1.0, EXTENDED_SYS_STATE: 1.0, ATTITUDE: 15.0,
    ATTITUDE_QUATERNION: 10.0, LOCAL_POSITION_NED: 1.0, GLOBAL_POSITION_INT: 5.0,
    GPS_RAW_INT: 5.0, HOME_POSITION: 0.5, BATTERY_STATUS: 0.5, VFR_HUD: 4.0,
    MISSION_CURRENT: 1.0,
}
ONBOARD_RATES: dict[int, float] = {
    HEARTBEAT: 1.0, SYS_STATUS: 5.0, EXTENDED_SYS_STATE: 5.0, ATTITUDE: 100.0,
    ATTITUDE_QUATERNION: 100.0, LOCAL_POSITION_NED: 100.0, GLOBAL_POSITION_INT: 50.0,
    GPS_RAW_INT: 10.0, HOME_POSITION: 0.5, BATTERY_STATUS: 0.5, VFR_HUD: 10.0,
    MISSION_CURRENT: 1.0,
}
STREAMABLE = frozenset(NORMAL_RATES)
_KINEMATIC_STREAMS = frozenset({ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED})
_SAMPLE_STREAMS = frozenset({ATTITUDE, LOCAL_POSITION_NED})  # what a companion's sample is

# SYS_STATUS bits (MAV_SYS_STATUS_SENSOR)
_SENSOR_BITS = {
    "gyro": mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO,  # 1
    "accel": mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL,  # 2
    "mag": mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG,  # 4
    "baro": mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE,  # 8
    "gps": mavlink.MAV_SYS_STATUS_SENSOR_GPS,  # 32
}
_CONTROL_BITS = (
    mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS
)
_BATTERY_BIT = mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
_PREARM_BIT = mavlink.MAV_SYS_STATUS_PREARM_CHECK  # 1 << 28
_PRESENT = sum(_SENSOR_BITS.values()) | _CONTROL_BITS | _BATTERY_BIT | _PREARM_BIT

Builder = Callable[[VehicleStatus], "mavlink.MAVLink_message | None"]


class _Schedule:
    """One link's stream intervals and due times (sim us)."""

    def __init__(self, rates: dict[int, float]) -> None:
        self.default_rates = rates
        self.interval: dict[int, int] = {}
        self.due: dict[int, int] = {}
        for mid, hz in rates.items():
            self.interval[mid] = int(round(1e6 / hz)) if hz > 0 else -1
            self.due[mid] = 0
        self.next_due = 0

    def reschedule(self, now: int) -> None:
        for mid in self.due:
            self.due[mid] = now
        self.next_due = now


class Telemetry:
    """The streams of both links and the stream commands."""

    def __init__(self, ep: Dispatch, commands: Commands,
                 rates: dict[str, dict[int, float]]) -> None:
        self.ep = ep
        self.schedules = {name: _Schedule(rates[name]) for name in ep.links}
        self._pairs = tuple((lk, self.schedules[lk.name]) for lk in ep.all_links)
        self.builders: dict[int, Builder] = {
            SYS_STATUS: self._sys_status, ATTITUDE: self._attitude,
            ATTITUDE_QUATERNION: self._attitude_quaternion,
            LOCAL_POSITION_NED: self._local_position, GLOBAL_POSITION_INT: self._global_position,
            HOME_POSITION: self._home_position, GPS_RAW_INT: self._gps_raw,
            EXTENDED_SYS_STATE: self._extended_sys_state, BATTERY_STATUS: self._battery,
            VFR_HUD: self._vfr_hud,
        }  # HEARTBEAT and MISSION_CURRENT: added by their microservices
        self.streamable = set(STREAMABLE)  # microservices add theirs (`add_stream`)
        self.min_interval: dict[int, int] = {}
        self.statusless: set[int] = set()  # builders that do not read the status
        self.requestable: dict[int, Callable[[Link], None]] = {}
        self.after_stream: dict[int, Callable[[Link], None]] = {}
        # pre-built messages of the high-rate streams, refilled in place
        self._m_att = mavlink.MAVLink_attitude_message(0, 0, 0, 0, 0, 0, 0)
        self._m_attq = mavlink.MAVLink_attitude_quaternion_message(
            0, 1, 0, 0, 0, 0, 0, 0, [0.0, 0.0, 0.0, 0.0])
        self._m_lpos = mavlink.MAVLink_local_position_ned_message(0, 0, 0, 0, 0, 0, 0)
        self._m_gpos = mavlink.MAVLink_global_position_int_message(0, 0, 0, 0, 0, 0, 0, 0, 0)
        reg = commands.register
        reg(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, self._cmd_set_interval)
        reg(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, self._cmd_get_interval)
        reg(mavlink.MAV_CMD_REQUEST_MESSAGE, self._cmd_request_message)
        reg(mavlink.MAV_CMD_GET_HOME_POSITION,
            lambda lk, p, frame, follow: self.request(lk, HOME_POSITION, follow))

    # -- schedule

    def set_interval(self, link: str, msg_id: int, interval_us: int) -> bool:
        """As SET_MESSAGE_INTERVAL: > 0 interval, 0 the link's default, -1 off."""
        sched = self.schedules[link]
        if msg_id not in self.streamable or interval_us < -1:
            return False
        if interval_us == 0:
            hz = sched.default_rates.get(msg_id, 0.0)
            interval_us = int(round(1e6 / hz)) if hz > 0 else -1
        now = self.ep.now
        interval_us = int(interval_us)
        if interval_us > 0:
            interval_us = max(interval_us, self.min_interval.get(msg_id, 0))
        sched.interval[msg_id] = interval_us
        # Due now, then on the sim-time grid of the interval: streams given the same interval
        # go out at the same steps whenever each was set (a companion pairs ATTITUDE and
        # LOCAL_POSITION_NED by time_boot_ms).
        sched.due[msg_id] = now - now % interval_us if interval_us > 0 else now
        sched.next_due = min(sched.next_due, now)
        return True

    def add_stream(self, msg_id: int, builder: Builder, rates: dict[str, float],
                   min_interval_us: int = 0, needs_status: bool = True) -> None:
        """A microservice's stream: its builder, its default rate per link (Hz, 0: off), the
        shortest interval it can have (us; a shorter request is flown at this one) and
        whether its builder reads the status (else it is called with None)."""
        self.streamable.add(msg_id)
        if not needs_status:
            self.statusless.add(msg_id)
        self.builders[msg_id] = builder
        if min_interval_us > 0:
            self.min_interval[msg_id] = min_interval_us
        for name, sched in self.schedules.items():
            hz = rates.get(name, 0.0)
            sched.default_rates = {**sched.default_rates, msg_id: hz}
            sched.interval[msg_id] = int(round(1e6 / hz)) if hz > 0 else -1
            sched.due[msg_id] = 0

    def interval(self, link: str, msg_id: int) -> int:
        """The current interval of a stream in us (-1 off, 0 not a stream we have)."""
        return self.schedules[link].interval.get(msg_id, 0)

    def reschedule(self, now: int) -> None:
        for sched in self.schedules.values():
            sched.reschedule(now)

    def any_due(self, now: int) -> bool:
        """Some stream of some link is due at `now`."""
        for _, sched in self._pairs:
            if now >= sched.next_due:
                return True
        return False

    def send(self) -> None:
        """Append every stream due now to its link's batch."""
        now = self.ep.now
        for lk, sched in self._pairs:
            if now >= sched.next_due:
                self._send_due(lk, sched, now)

    def _send_due(self, lk: Link, sched: _Schedule, now: int) -> None:
        ep = self.ep
        builders = self.builders
        after = self.after_stream
        s = None
        nxt = now + 3_600_000_000
        due = sched.due
        pair = 0
        for mid, interval in sched.interval.items():
            if interval <= 0:
                continue
            d = due[mid]
            if d <= now:
                if mid in _KINEMATIC_STREAMS:
                    msg = builders[mid](ep.kinematic())
                elif mid in self.statusless:
                    msg = builders[mid](None)  # type: ignore[arg-type]
                else:
                    if s is None:
                        s = ep.vehicle()
                    msg = builders[mid](s)
                if msg is not None:
                    lk.emit(msg)
                    if mid in _SAMPLE_STREAMS:
                        pair += 1
                    if mid in after:
                        after[mid](lk)
                d += interval
                if d <= now:  # fell behind (or just enabled): restart the phase
                    d = now + interval
                due[mid] = d
            if d < nxt:
                nxt = d
        sched.next_due = nxt
        if pair == 2:  # a companion's state sample (ATTITUDE + LOCAL_POSITION_NED) went out
            ep.sample_usec[lk.name] = now

    # -- commands

    def request(self, lk: Link, mid: int, follow: list) -> tuple[CommandResult, str]:
        """REQUEST_MESSAGE of `mid`: ACCEPTED and the message after the ack, when we have it."""
        emit = self.requestable.get(mid)
        if emit is not None:
            follow.append(lambda: emit(lk))
            return CommandResult.ACCEPTED, ""
        builder = self.builders.get(mid)
        if builder is None:
            return CommandResult.UNSUPPORTED, ""
        msg = builder(self.ep.vehicle())
        if msg is None:
            return CommandResult.TEMPORARILY_REJECTED, ""
        follow.append(lambda: lk.emit(msg))
        return CommandResult.ACCEPTED, ""

    def _cmd_request_message(self, lk: Link, p: tuple[float, ...], frame: int | None,
                             follow: list) -> tuple[CommandResult, str]:
        if not math.isfinite(p[0]):
            return CommandResult.DENIED, ""
        return self.request(lk, int(p[0]), follow)

    def _cmd_set_interval(self, lk: Link, p: tuple[float, ...], frame: int | None,
                          follow: list) -> tuple[CommandResult, str]:
        msg_id, interval = p[0], p[1]
        if not (math.isfinite(msg_id) and math.isfinite(interval)) or interval < -1:
            return CommandResult.DENIED, ""
        mid = int(msg_id)
        if mid not in self.streamable:
            return CommandResult.UNSUPPORTED, ""
        self.set_interval(lk.name, mid, -1 if interval < 0 else int(interval))
        return CommandResult.ACCEPTED, ""

    def _cmd_get_interval(self, lk: Link, p: tuple[float, ...], frame: int | None,
                          follow: list) -> tuple[CommandResult, str]:
        if not math.isfinite(p[0]):
            return CommandResult.DENIED, ""
        mid = int(p[0])
        sched = self.schedules[lk.name]
        follow.append(lambda: lk.emit(mavlink.MAVLink_message_interval_message(
            mid & 0xFFFF, sched.interval.get(mid, 0))))
        return CommandResult.ACCEPTED, ""

    # -- stream messages (one builder per message id)

    def _sys_status(self, s: VehicleStatus) -> mavlink.MAVLink_message:
        health = _CONTROL_BITS
        for name, bit in _SENSOR_BITS.items():
            if s.sensors_healthy.get(name, False):
                health |= bit
        remaining = s.battery_remaining
        if remaining == remaining and remaining > 0.0:
            health |= _BATTERY_BIT
        if s.armable:
            health |= _PREARM_BIT
        pct = -1 if remaining != remaining else clamp_int(remaining * 100.0, 0, 100)
        return mavlink.MAVLink_sys_status_message(
            _PRESENT, _PRESENT, health, 0, clamp_int(s.battery_voltage * 1000.0, 0, 65534), -1,
            pct, 0, 0, 0, 0, 0, 0)

    # (a finite value beyond float32 makes pack() raise: that message is skipped, counted)
    def _attitude(self, s: VehicleStatus | VehicleKinematics) -> mavlink.MAVLink_message:
        m = self._m_att
        a, w = s.attitude, s.body_rates
        m.time_boot_ms = (s.time_usec // 1000) & 0xFFFFFFFF
        m.roll, m.pitch, m.yaw = a[0], a[1], a[2]
        m.rollspeed, m.pitchspeed, m.yawspeed = w[0], w[1], w[2]
        return m

    def _attitude_quaternion(self, s: VehicleStatus | VehicleKinematics
                             ) -> mavlink.MAVLink_message:
        m = self._m_attq
        q, w = s.quaternion, s.body_rates
        m.time_boot_ms = (s.time_usec // 1000) & 0xFFFFFFFF
        m.q1, m.q2, m.q3, m.q4 = q[0], q[1], q[2], q[3]
        m.rollspeed, m.pitchspeed, m.yawspeed = w[0], w[1], w[2]
        return m

    def _local_position(self, s: VehicleStatus | VehicleKinematics) -> mavlink.MAVLink_message:
        m = self._m_lpos
        p, v = s.position, s.velocity
        m.time_boot_ms = (s.time_usec // 1000) & 0xFFFFFFFF
        m.x, m.y, m.z = p[0], p[1], p[2]
        m.vx, m.vy, m.vz = v[0], v[1], v[2]
        return m

    def _global_position(self, s: VehicleStatus) -> mavlink.MAVLink_message | None:
        if s.latitude_deg != s.latitude_deg:  # no origin (no GPS home, no SET_GPS_GLOBAL_
            return None  # ORIGIN): PX4 publishes no vehicle_global_position, sends none
        m = self._m_gpos
        v = s.velocity
        m.time_boot_ms = (s.time_usec // 1000) & 0xFFFFFFFF
        m.lat = clamp_int(s.latitude_deg * 1e7, -900000000, 900000000)
        m.lon = clamp_int(s.longitude_deg * 1e7, -1800000000, 1800000000)
        m.alt = clamp_int(s.altitude_amsl_m * 1000.0, -2**31, 2**31 - 1)
        m.relative_alt = clamp_int(-s.position[2] * 1000.0, -2**31, 2**31 - 1)
        m.vx = clamp_int(v[0] * 100.0, -32767, 32767)
        m.vy = clamp_int(v[1] * 100.0, -32767, 32767)
        m.vz = clamp_int(v[2] * 100.0, -32767, 32767)
        yaw = s.attitude[2]
        m.hdg = 65535 if yaw != yaw else clamp_int(math.degrees(yaw) % 360.0 * 100.0, 0, 35999)
        return m

    def _home_position(self, s: VehicleStatus) -> mavlink.MAVLink_message | None:
        if s.home is None:
            return None
        lat, lon, alt = s.home
        return mavlink.MAVLink_home_position_message(
            clamp_int(lat * 1e7, -900000000, 900000000),
            clamp_int(lon * 1e7, -1800000000, 1800000000),
            clamp_int(alt * 1000.0, -2**31, 2**31 - 1), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
            0.0, 0.0, 0.0, max(0, s.time_usec))

    def _gps_raw(self, s: VehicleStatus) -> mavlink.MAVLink_message:
        vn, ve, _vd = s.gps_velocity
        ground = math.hypot(vn, ve)
        if ground >= 0.1:
            cog = clamp_int((math.degrees(math.atan2(ve, vn)) % 360.0) * 100.0, 0, 35999)
        else:
            cog = 65535
        eph, epv = s.gps_eph_m, s.gps_epv_m
        return mavlink.MAVLink_gps_raw_int_message(
            max(0, s.time_usec), max(0, min(255, int(s.gps_fix_type))),
            clamp_int(s.gps_latitude_deg * 1e7, -900000000, 900000000),
            clamp_int(s.gps_longitude_deg * 1e7, -1800000000, 1800000000),
            clamp_int(s.gps_altitude_m * 1000.0, -2**31, 2**31 - 1),
            clamp_int(eph * 100.0, 0, 65534) if eph == eph else 65535,
            clamp_int(epv * 100.0, 0, 65534) if epv == epv else 65535,
            clamp_int(ground * 100.0, 0, 65534), cog,
            max(0, min(255, int(s.gps_satellites))), 0,
            clamp_int(eph * 1000.0, 0, 2**32 - 1), clamp_int(epv * 1000.0, 0, 2**32 - 1),
            0, 0, 0)

    def _extended_sys_state(self, s: VehicleStatus) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_extended_sys_state_message(
            mavlink.MAV_VTOL_STATE_UNDEFINED, int(s.landed_state))

    def _battery(self, s: VehicleStatus) -> mavlink.MAVLink_message:
        remaining = s.battery_remaining
        pct = -1 if remaining != remaining else clamp_int(remaining * 100.0, 0, 100)
        if pct < 0:
            charge = mavlink.MAV_BATTERY_CHARGE_STATE_UNDEFINED
        elif pct <= 10:
            charge = mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL
        elif pct <= 15:
            charge = mavlink.MAV_BATTERY_CHARGE_STATE_LOW
        else:
            charge = mavlink.MAV_BATTERY_CHARGE_STATE_OK
        volts = [clamp_int(s.battery_voltage * 1000.0, 0, 65534)] + [65535] * 9
        return mavlink.MAVLink_battery_status_message(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767, volts,
            -1, -1, -1, pct, 0, charge, [0, 0, 0, 0], 0, 0)

    def _vfr_hud(self, s: VehicleStatus) -> mavlink.MAVLink_message:
        """VFR_HUD as PX4's streams/VFR_HUD.hpp: throttle = the collective thrust setpoint in
        % of the maximum (0 disarmed)."""
        v = s.velocity
        ground = f32(math.hypot(v[0], v[1]))
        yaw = s.attitude[2]
        heading = 0 if yaw != yaw else clamp_int(math.degrees(yaw) % 360.0, 0, 359)
        throttle = s.throttle
        pct = 0 if throttle != throttle else clamp_int(throttle * 100.0, 0, 100)
        return mavlink.MAVLink_vfr_hud_message(
            ground, ground, heading, pct, f32(s.altitude_amsl_m), f32(-v[2]))
