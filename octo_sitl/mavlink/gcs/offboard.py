"""Offboard setpoints: SET_POSITION_TARGET_LOCAL_NED, SET_POSITION_TARGET_GLOBAL_INT (lat/lon
degE7; altitude AMSL in MAV_FRAME_GLOBAL_INT, above home in the relative and terrain frames;
converted to local NED by the core's `to_local`), SET_ATTITUDE_TARGET and
SET_ACTUATOR_CONTROL_TARGET to the core's `offboard_setpoint`. PX4:
src/modules/mavlink/mavlink_receiver.cpp `handle_message_set_*`. The yaw rate (type_mask bit
12 clear) goes along (MAVSDK's set_velocity_body sends one); MAV_FRAME_BODY_NED carries the
velocity in the heading-rotated frame and no position (PX4 sets a BODY_NED position to NaN).

Setpoints are stamped with the sender's time field (time_boot_ms * 1000 or time_usec); our
companion stamps with the sim time of the sample it answered, which the runner's
deterministic mode waits for. NaN/inf are dropped (counted invalid); per-axis type masks the
seam cannot express are dropped (counted unsupported).
"""

from __future__ import annotations

import math

from octo_sitl.autopilot.interface import ActuatorSetpoint, AttitudeSetpoint, PositionSetpoint
from octo_sitl.mavlink.gcs.core import Dispatch, finite
from octo_sitl.mavlink.gcs.ids import mavlink
from octo_sitl.mavlink.gcs.transport import Link

# SET_POSITION_TARGET / SET_ATTITUDE_TARGET type_mask bits
PT_POS = 0x7
PT_VEL = 0x38
PT_YAW = 1024
PT_YAW_RATE = 2048
_GLOBAL_INT_FRAMES = (mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                      mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)
_AT_RATES = 0x7
_AT_THROTTLE = 64
_AT_ATTITUDE = 128


class Offboard:
    """The offboard setpoint messages."""

    def __init__(self, ep: Dispatch) -> None:
        self.ep = ep
        ep.on(mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED, self._on_position_target)
        ep.on(mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT, self._on_global_target)
        ep.on(mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET, self._on_attitude_target)
        ep.on(mavlink.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET, self._on_actuator_target)

    def _setpoint(self, lk: Link,
                  setpoint: ActuatorSetpoint | AttitudeSetpoint | PositionSetpoint) -> None:
        """A valid setpoint to the core; `lk` becomes the link the setpoints come from
        (taking over: the state samples it was sent before are not owed an answer)."""
        ep = self.ep
        if ep.setpoint_link != lk.name:
            ep.setpoint_link = lk.name
            ep.sample_usec[lk.name] = -1
        ep.core.offboard_setpoint(setpoint)

    def _on_position_target(self, lk: Link, m: mavlink.MAVLink_message) -> None:
        ep = self.ep
        if not ep.for_us(lk, m):
            return
        mask = int(m.type_mask)
        frame = int(m.coordinate_frame)
        if frame not in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_NED):
            lk.stats.unsupported += 1
            return
        use_pos = not mask & PT_POS
        use_vel = not mask & PT_VEL
        use_yaw = not mask & PT_YAW
        use_rate = not mask & PT_YAW_RATE
        if frame == mavlink.MAV_FRAME_BODY_NED:
            use_pos = False  # PX4: BODY_NED carries velocity (and acceleration) only
        if ((mask & PT_POS) not in (0, PT_POS) or (mask & PT_VEL) not in (0, PT_VEL)
                or not (use_pos or use_vel or use_yaw)):
            lk.stats.unsupported += 1  # per-axis masks cannot be expressed in the seam
            return
        pos = (m.x, m.y, m.z) if use_pos else None
        vel = (m.vx, m.vy, m.vz) if use_vel else None
        yaw = m.yaw if use_yaw else None
        rate = m.yaw_rate if use_rate else None
        if ((pos is not None and not finite(*pos)) or (vel is not None and not finite(*vel))
                or (yaw is not None and not math.isfinite(yaw))
                or (rate is not None and not math.isfinite(rate))):
            lk.stats.invalid += 1
            return
        if frame == mavlink.MAV_FRAME_BODY_NED and vel is not None:
            # forward/right/down about the current heading -> NED (PX4 rotates by the yaw)
            psi = ep.vehicle().attitude[2]
            c, sn = math.cos(psi), math.sin(psi)
            vel = (c * vel[0] - sn * vel[1], sn * vel[0] + c * vel[1], vel[2])
        self._setpoint(lk, PositionSetpoint(int(m.time_boot_ms) * 1000, pos, vel, yaw, rate))

    def _on_global_target(self, lk: Link, m: mavlink.MAVLink_message) -> None:
        ep = self.ep
        if not ep.for_us(lk, m):
            return
        to_local = getattr(ep.core, "to_local", None)
        frame = int(m.coordinate_frame)
        if to_local is None or frame not in _GLOBAL_INT_FRAMES:
            lk.stats.unsupported += 1
            return
        mask = int(m.type_mask)
        use_pos, use_vel, use_yaw = not mask & PT_POS, not mask & PT_VEL, not mask & PT_YAW
        if ((mask & PT_POS) not in (0, PT_POS) or (mask & PT_VEL) not in (0, PT_VEL)
                or not (use_pos or use_vel or use_yaw)):
            lk.stats.unsupported += 1
            return
        pos = None
        if use_pos:
            lat, lon, alt = int(m.lat_int) * 1e-7, int(m.lon_int) * 1e-7, float(m.alt)
            if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and math.isfinite(alt)):
                lk.stats.invalid += 1
                return
            s = ep.vehicle()
            if frame != mavlink.MAV_FRAME_GLOBAL_INT:  # relative (terrain: as relative)
                if s.home is None:
                    lk.stats.invalid += 1
                    return
                alt += s.home[2]
            pos = to_local(lat, lon, alt)
            if pos is None:
                lk.stats.invalid += 1
                return
        vel = (m.vx, m.vy, m.vz) if use_vel else None
        yaw = m.yaw if use_yaw else None
        rate = m.yaw_rate if not mask & PT_YAW_RATE else None
        if ((vel is not None and not finite(*vel)) or (yaw is not None and not math.isfinite(yaw))
                or (rate is not None and not math.isfinite(rate))):
            lk.stats.invalid += 1
            return
        self._setpoint(lk, PositionSetpoint(int(m.time_boot_ms) * 1000, pos, vel, yaw, rate))

    def _on_attitude_target(self, lk: Link, m: mavlink.MAVLink_message) -> None:
        if not self.ep.for_us(lk, m):
            return
        mask = int(m.type_mask)
        if mask & _AT_THROTTLE or (mask & _AT_RATES) not in (0, _AT_RATES):
            lk.stats.unsupported += 1
            return
        q = None
        if not mask & _AT_ATTITUDE:
            w, x, y, z = (float(v) for v in m.q)
            norm = math.sqrt(w * w + x * x + y * y + z * z) if finite(w, x, y, z) else 0.0
            if not 0.5 < norm < 1.5:
                lk.stats.invalid += 1
                return
            q = (w / norm, x / norm, y / norm, z / norm)
        rates = None
        if not mask & _AT_RATES:
            rates = (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate)
            if not finite(*rates):
                lk.stats.invalid += 1
                return
        thrust = m.thrust
        if (q is None and rates is None) or not math.isfinite(thrust):
            lk.stats.invalid += 1
            return
        self._setpoint(lk, AttitudeSetpoint(
            int(m.time_boot_ms) * 1000, q, rates, min(1.0, max(0.0, thrust))))

    def _on_actuator_target(self, lk: Link, m: mavlink.MAVLink_message) -> None:
        if not self.ep.for_us(lk, m):
            return
        if int(m.group_mlx) != 0:
            lk.stats.unsupported += 1
            return
        motors = tuple(map(float, m.controls[:8]))
        if not all(map(math.isfinite, motors)):
            lk.stats.invalid += 1
            return
        self._setpoint(lk, ActuatorSetpoint(
            int(m.time_usec), tuple([min(1.0, max(0.0, v)) for v in motors])))
