"""The simulator link's messages (SPEC §7): the typed samples of `physics` and `actuators`
to the field values of HIL_SENSOR, HIL_GPS, HIL_STATE_QUATERNION, ODOMETRY, DISTANCE_SENSOR and
HIL_OPTICAL_FLOW (and their pymavlink messages). Units change here and only here: SI in,
MAVLink units (gauss, hPa, degC, degE7, mm, cm, cm/s, cdeg, mG) on the wire. No sockets
(`simulator_link.py`), no codec (`fast_codec.py`)."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from octo_sitl.physics.environment import GAUSS_PER_TESLA  # noqa: E402
from octo_sitl.physics.mocap import MocapSample  # noqa: E402
from octo_sitl.physics.optical_flow import FlowSample  # noqa: E402
from octo_sitl.physics.rangefinder import RangeSample  # noqa: E402
from octo_sitl.physics.sensors import GpsSample, SensorSample  # noqa: E402

# HIL_SENSOR.fields_updated groups as PX4 reads them (SPEC §7).
FIELDS_ACCEL = 0x7
FIELDS_GYRO = 0x38
FIELDS_MAG = 0x1C0
FIELDS_BARO = 0x1A00  # abs_pressure (bit 9), pressure_alt (bit 11), temperature (bit 12)
FIELDS_DIFF_PRESSURE = 0x400
FIELDS_IMU = FIELDS_ACCEL | FIELDS_GYRO

MSG_ID_HIL_STATE_QUATERNION = mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION  # 115
MSG_ID_HIL_SENSOR = mavlink.MAVLINK_MSG_ID_HIL_SENSOR  # 107
MSG_ID_HIL_GPS = mavlink.MAVLINK_MSG_ID_HIL_GPS  # 113
MSG_ID_ODOMETRY = mavlink.MAVLINK_MSG_ID_ODOMETRY  # 331
# ODOMETRY's estimator types as PX4 v1.15's simulator_mavlink routes them
# (src/modules/simulation/simulator_mavlink/SimulatorMavlink.cpp, handle_message_odometry):
# VISION -> vehicle_visual_odometry (EKF2's external vision input); MOCAP ->
# vehicle_mocap_odometry (which EKF2 v1.15 does not subscribe to).
ESTIMATOR_TYPES = {"vision": mavlink.MAV_ESTIMATOR_TYPE_VISION,  # 2
                   "mocap": mavlink.MAV_ESTIMATOR_TYPE_MOCAP}  # 6
MAV_CMD_SET_MESSAGE_INTERVAL = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL  # 511
MAV_RESULT_ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
MAV_RESULT_DENIED = mavlink.MAV_RESULT_DENIED
MAV_RESULT_UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED

SIM_SYSTEM_ID = 1
SIM_COMPONENT_ID = mavlink.MAV_COMP_ID_IMU  # 200: we are the vehicle's sensors
PX4_SIM_PORT = 4560  # + instance

_G_MG = 9.80665e-3  # m/s^2 per mG



@dataclass(frozen=True, slots=True)
class StateSample:
    """Ground truth for HIL_STATE_QUATERNION (SI): body->NED quaternion (w, x, y, z), FRD
    rates, geodetic position (deg, m AMSL), NED velocity and acceleration, airspeed."""

    time_usec: int
    quaternion: tuple[float, float, float, float]
    body_rates: tuple[float, float, float]  # rad/s
    latitude_deg: float
    longitude_deg: float
    altitude_m: float
    velocity: tuple[float, float, float]  # m/s, NED
    acceleration: tuple[float, float, float]  # m/s^2, NED
    airspeed: float  # m/s



# ---------------------------------------------------------------------------- encoding
#
# Field values are computed once (in the generated class's constructor order) and then either
# handed to pymavlink's class (`*_message`, the reference) or packed by `FastPacker` with the
# class's own generated struct, crc_extra and wire order: the same bytes (proven by
# mavlink_tests/test_plant_link.py), without pymavlink's pure-Python CRC loop.


def clamp_int(v: float, lo: int, hi: int) -> int:
    """round(v) clamped to [lo, hi]; NaN -> 0 (MAVLink integer fields cannot hold NaN)."""
    if v != v:
        return 0
    if v <= lo:
        return lo
    if v >= hi:
        return hi
    return int(round(v))


def hil_sensor_values(s: SensorSample, sensor_id: int = 0) -> tuple:
    """HIL_SENSOR fields: FRD m/s^2, rad/s, gauss, hPa, m, degC; fields_updated groups."""
    fields = FIELDS_IMU
    if s.mag_updated:
        fields |= FIELDS_MAG
    if s.baro_updated:
        fields |= FIELDS_BARO
    a, g, m = s.accel, s.gyro, s.mag
    k = GAUSS_PER_TESLA
    return (max(0, s.time_usec), a[0], a[1], a[2], g[0], g[1], g[2], m[0] * k, m[1] * k,
            m[2] * k, s.pressure * 0.01, 0.0, s.pressure_altitude, s.temperature - 273.15,
            fields, sensor_id)


def hil_gps_values(gps: GpsSample, gps_id: int = 0) -> tuple:
    """HIL_GPS fields: degE7, mm AMSL, eph/epv cm, velocities cm/s, cog cdeg (65535 when
    slower than 0.1 m/s), fix type, satellites."""
    vn, ve, vd = gps.velocity
    ground = math.hypot(vn, ve)
    if ground >= 0.1:
        cog = clamp_int((math.degrees(math.atan2(ve, vn)) % 360.0) * 100.0, 0, 35999)
    else:
        cog = 65535
    return (max(0, gps.time_usec), max(0, min(255, gps.fix_type)),
            clamp_int(gps.latitude_deg * 1e7, -900000000, 900000000),
            clamp_int(gps.longitude_deg * 1e7, -1800000000, 1800000000),
            clamp_int(gps.altitude_m * 1000.0, -2**31, 2**31 - 1),
            clamp_int(gps.eph * 100.0, 0, 65534), clamp_int(gps.epv * 100.0, 0, 65534),
            clamp_int(ground * 100.0, 0, 65534),
            clamp_int(vn * 100.0, -32767, 32767), clamp_int(ve * 100.0, -32767, 32767),
            clamp_int(vd * 100.0, -32767, 32767), cog, max(0, min(255, gps.satellites)),
            gps_id, 0)


def hil_state_values(s: StateSample) -> tuple:
    """HIL_STATE_QUATERNION fields (ground truth): degE7, mm, cm/s, NED acceleration in mG."""
    v, acc = s.velocity, s.acceleration
    speed = clamp_int(s.airspeed * 100.0, 0, 65535)
    return (max(0, s.time_usec), tuple(s.quaternion), s.body_rates[0], s.body_rates[1],
            s.body_rates[2],
            clamp_int(s.latitude_deg * 1e7, -900000000, 900000000),
            clamp_int(s.longitude_deg * 1e7, -1800000000, 1800000000),
            clamp_int(s.altitude_m * 1000.0, -2**31, 2**31 - 1),
            clamp_int(v[0] * 100.0, -32767, 32767), clamp_int(v[1] * 100.0, -32767, 32767),
            clamp_int(v[2] * 100.0, -32767, 32767), speed, speed,
            clamp_int(acc[0] / _G_MG, -32767, 32767), clamp_int(acc[1] / _G_MG, -32767, 32767),
            clamp_int(acc[2] / _G_MG, -32767, 32767))


_NAN = float("nan")


def odometry_values(m: MocapSample, estimator: int = mavlink.MAV_ESTIMATOR_TYPE_VISION,
                    quality: int = 100) -> tuple:
    """ODOMETRY fields of one motion-capture pose: frame_id MAV_FRAME_LOCAL_FRD (position m,
    body->local quaternion), child_frame_id MAV_FRAME_BODY_FRD (velocity m/s), body rates
    unknown (NaN), variances on the diagonals (pose: x, y, z at 0, 6, 11; roll, pitch, yaw at
    15, 18, 20 of the upper triangle; velocity: 0, 6, 11)."""
    pv, av, vv = m.position_sigma ** 2, m.attitude_sigma ** 2, m.velocity_sigma ** 2
    pose = [0.0] * 21
    pose[0] = pose[6] = pose[11] = pv
    pose[15] = pose[18] = pose[20] = av
    vel = [0.0] * 21
    vel[0] = vel[6] = vel[11] = vv
    p, v = m.position, m.velocity_body
    return (max(0, m.time_usec), mavlink.MAV_FRAME_LOCAL_FRD, mavlink.MAV_FRAME_BODY_FRD,
            p[0], p[1], p[2], tuple(m.quaternion), v[0], v[1], v[2], _NAN, _NAN, _NAN,
            tuple(pose), tuple(vel), 0, estimator, max(-1, min(100, quality)))


def distance_sensor_values(r: RangeSample) -> tuple:
    """DISTANCE_SENSOR fields (cm): a laser (type 0) with its id and orientation, covariance
    the noise variance in cm^2; no object in range: max + 1 cm and signal quality 1 (PX4's 0 %;
    0 would mean "unknown"), else quality 100."""
    c = r.config
    lo, hi = clamp_int(c.min_m * 100.0, 0, 65534), clamp_int(c.max_m * 100.0, 0, 65534)
    if r.distance is None:
        cur, quality = hi + 1, 1
    else:
        cur, quality = clamp_int(r.distance * 100.0, 0, 65535), 100
    cov = clamp_int((c.noise_m * 100.0) ** 2, 0, 254)
    return (max(0, r.time_usec) // 1000 & 0xFFFFFFFF, lo, hi, cur,
            mavlink.MAV_DISTANCE_SENSOR_LASER, r.sensor_id, r.orientation, cov, 0.0, 0.0,
            (0.0, 0.0, 0.0, 0.0), quality)


def hil_optical_flow_values(f: FlowSample) -> tuple:
    """HIL_OPTICAL_FLOW fields of one flow sample: sensor 0, the integration time, the flow
    and gyro integrals (rad), temperature 20 degC (cdegC), quality, distance m (-1 unknown)."""
    return (max(0, f.time_usec), 0, max(0, min(2**32 - 1, f.integration_us)), f.flow[0],
            f.flow[1], f.gyro[0], f.gyro[1], f.gyro[2], 2000, max(0, min(255, f.quality)), 0,
            f.distance)


def odometry_message(m: MocapSample, estimator: int = mavlink.MAV_ESTIMATOR_TYPE_VISION
                     ) -> mavlink.MAVLink_odometry_message:
    """ODOMETRY as a pymavlink message."""
    v = odometry_values(m, estimator)
    return mavlink.MAVLink_odometry_message(*v[:6], list(v[6]), *v[7:13], list(v[13]),
                                            list(v[14]), *v[15:])


def hil_sensor_message(s: SensorSample) -> mavlink.MAVLink_hil_sensor_message:
    """HIL_SENSOR as a pymavlink message."""
    return mavlink.MAVLink_hil_sensor_message(*hil_sensor_values(s))


def hil_gps_message(g: GpsSample) -> mavlink.MAVLink_hil_gps_message:
    """HIL_GPS as a pymavlink message."""
    return mavlink.MAVLink_hil_gps_message(*hil_gps_values(g))


def hil_state_message(s: StateSample) -> mavlink.MAVLink_hil_state_quaternion_message:
    """HIL_STATE_QUATERNION as a pymavlink message."""
    v = hil_state_values(s)
    return mavlink.MAVLink_hil_state_quaternion_message(v[0], list(v[1]), *v[2:])
