"""HIGHRES_IMU (105), as PX4 v1.15.4 streams it (src/modules/mavlink/streams/HIGHRES_IMU.hpp;
measured on the API link with our plant, mavlink_tests/test_highres_imu.py): 50 Hz by default
on an onboard (API) link, off on a normal (GCS) link; SET_MESSAGE_INTERVAL honoured up to the
rate of PX4's integrated IMU (vehicle_imu: IMU_INTEG_RATE 200 Hz in whole gyro samples, 125 Hz
on a 250 Hz sensor), 0 back to the default, -1 off; REQUEST_MESSAGE sends one (PX4 v1.15.4
answered it ACCEPTED in one run, DENIED in another).

The fields are the latest sensor sample the core estimated from (its `last_sample`, FRD): accel
m/s^2, gyro rad/s, mag gauss, abs_pressure in Pa (PX4 v1.15 sends sensor_baro's Pa, not the
hPa of the message's definition), pressure_alt m, temperature degC; fields_updated: accel, gyro
(bits 0-5), mag (6-8) and baro (9, 11, 12) when those sensors had a new reading."""

from __future__ import annotations

import math

from octo_sitl.autopilot.interface import VehicleStatus
from octo_sitl.mavlink.gcs.core import Dispatch, f32
from octo_sitl.mavlink.gcs.ids import mavlink
from octo_sitl.mavlink.gcs.telemetry import Telemetry

HIGHRES_IMU = mavlink.MAVLINK_MSG_ID_HIGHRES_IMU
RATES = {"api": 50.0, "gcs": 0.0}  # Hz, PX4 mavlink_main.cpp defaults (onboard / normal)
IMU_INTEG_RATE = 200.0  # Hz, PX4's default
GAUSS_PER_TESLA = 1e4
ACCEL_GYRO_BITS = 0x3F
MAG_BITS = 0x1C0
BARO_BITS = (1 << 9) | (1 << 11) | (1 << 12)  # abs_pressure, pressure_alt, temperature


def min_interval_us(sensor_rate_hz: float) -> int:
    """The shortest HIGHRES_IMU interval: PX4 integrates whole gyro samples up to
    IMU_INTEG_RATE, so its IMU topic (and this stream) runs at sensor_rate / ceil(sensor_rate /
    IMU_INTEG_RATE)."""
    n = max(1, math.ceil(sensor_rate_hz / IMU_INTEG_RATE - 1e-9))
    return int(round(n * 1e6 / sensor_rate_hz))


class HighresImu:
    """Adds the HIGHRES_IMU stream to the telemetry."""

    def __init__(self, ep: Dispatch, telemetry: Telemetry) -> None:
        self.ep = ep
        rate = float(getattr(ep.core, "control_rate", 250.0))
        telemetry.add_stream(HIGHRES_IMU, self.message, RATES, min_interval_us(rate),
                             needs_status=False)

    def message(self, s: VehicleStatus | None = None) -> mavlink.MAVLink_message | None:
        """The latest sample as HIGHRES_IMU (None before the first one)."""
        smp = getattr(self.ep.core, "last_sample", None)
        if smp is None:
            return None
        a, g, m = smp.accel, smp.gyro, smp.mag
        bits = ACCEL_GYRO_BITS | (MAG_BITS if smp.mag_updated else 0) | \
            (BARO_BITS if smp.baro_updated else 0)
        k = GAUSS_PER_TESLA
        return mavlink.MAVLink_highres_imu_message(
            smp.time_usec, f32(a[0]), f32(a[1]), f32(a[2]), f32(g[0]), f32(g[1]), f32(g[2]),
            f32(m[0] * k), f32(m[1] * k), f32(m[2] * k), f32(smp.pressure), 0.0,
            f32(smp.pressure_altitude), f32(smp.temperature - 273.15), bits, 0)
