"""The autopilot's parameter definitions (names, defaults, bounds, descriptions; PX4 v1.15's
names and meanings where PX4 has the parameter) and the live store that counts changes."""

from __future__ import annotations

from dataclasses import dataclass

from octo_sitl.autopilot import commander_params
from octo_sitl.autopilot.interface import PARAM_INT32, ParamStore
from octo_sitl.autopilot.logger import define_params as define_logger_params
from octo_sitl.control import px4_multicopter as px4
from octo_sitl.physics.sensors import SensorConfig
from octo_sitl.px4.airframe_files import px4_params
from octo_sitl.vehicle.airframe import Airframe

# per-axis gain scale parameters: name prefix -> systems (SYSTEMS indices)
SCALE_GROUPS = {"XY": (0, 1), "Z": (2,), "RP": (3, 4), "YAW": (5,)}
# Defaults other than 1: the gain set's x/y kp (a ~6 rad/s position loop, designed on truth)
# turns the GPS noise of the estimate into ~0.8 deg of attitude jitter; half of it keeps the
# tracking (with the acceleration feedforward) and halves the jitter.
DEFAULT_SCALES = {"XY_KP": 0.5}


@dataclass
class LiveParams(ParamStore):
    """A ParamStore that counts its changes, so that the core re-reads it only when needed."""

    revision: int = 0

    def set(self, name: str, value: float):  # type: ignore[override]
        p = super().set(name, value)
        self.revision += 1
        return p

    def load(self) -> list[str]:
        w = super().load()
        self.revision += 1
        return w


def define(params: ParamStore, airframe: Airframe, tilt_deg: float, gain_set_names: list[str]
           ) -> list[str]:
    """Define the autopilot's parameters (PX4's names where PX4 has them) in their listing
    order; returns the names of the PX4 attitude-level parameters (`_define_px4`).
    `tilt_deg`: the automatic gain set's tilt limit."""
    d = params.define
    i = PARAM_INT32
    commander_params.define(params)  # the commander's (commander_params.TABLE)
    gps_delay_ms = SensorConfig.from_airframe(airframe).gps_delay * 1e3
    d("EKF2_GPS_DELAY", gps_delay_ms, minimum=0.0, maximum=500.0,
      description="GPS measurement delay, ms (default: the airframe's sensors.gps.delay_s)")
    # the aiding sources (PX4 v1.15 EKF2 / commander names; Estimator.AidingSettings)
    d("EKF2_GPS_CTRL", 7, kind=i, minimum=0, maximum=15,
      description="GNSS aiding: 0 none, else GPS fused (horizontal position, 3D velocity)")
    d("EKF2_EV_CTRL", 15, kind=i, minimum=0, maximum=15,
      description="external vision aiding bits: 1 horizontal position, 2 vertical position, "
      "4 velocity (not fused), 8 yaw")
    d("EKF2_HGT_REF", 0, kind=i, minimum=0, maximum=3,
      description="height reference: 3 vision, 2 the range finder, else the barometer (PX4's "
      "default 1, GPS, is flown as 0: the SITL airframe file's value)")
    d("EKF2_MAG_TYPE", 0, kind=i, minimum=0, maximum=6,
      description="magnetometer fusion: 5 none (heading from vision), else heading fused")
    d("EKF2_EV_DELAY", 0.0, minimum=0.0, maximum=300.0,
      description="vision delay relative to the IMU, ms")
    # optical flow + range finder (autopilot/flow_fusion.py: FlowSettings)
    d("EKF2_OF_CTRL", 0, kind=i, minimum=0, maximum=1,
      description="optical flow aiding: 1 the flow's velocity is fused")
    d("EKF2_OF_QMIN", 1, kind=i, minimum=0, maximum=255,
      description="minimum flow quality in the air")
    d("EKF2_OF_QMIN_GND", 0, kind=i, minimum=0, maximum=255,
      description="minimum flow quality on the ground")
    d("EKF2_OF_N_MIN", 0.15, minimum=0.05, maximum=1.0,
      description="flow noise at the best quality, rad/s")
    d("EKF2_OF_N_MAX", 0.5, minimum=0.05, maximum=10.0,
      description="flow noise at EKF2_OF_QMIN, rad/s")
    d("EKF2_OF_DELAY", 20.0, minimum=0.0, maximum=300.0,
      description="flow delay relative to the IMU, ms")
    d("EKF2_OF_GYR_SRC", 0, kind=i, minimum=0, maximum=1,
      description="flow gyro compensation: 0 the sensor's gyro when it sends one, 1 the IMU")
    d("EKF2_RNG_CTRL", 1, kind=i, minimum=0, maximum=2,
      description="range finder height aiding: 0 off, 1 conditional (slow and low), 2 on")
    d("EKF2_RNG_DELAY", 5.0, minimum=0.0, maximum=300.0,
      description="range finder delay relative to the IMU, ms")
    d("EKF2_RNG_A_HMAX", 5.0, minimum=1.0, maximum=10.0,
      description="conditional range aiding: maximum height above the terrain, m")
    d("EKF2_RNG_A_VMAX", 1.0, minimum=0.1, maximum=2.0,
      description="conditional range aiding: maximum horizontal speed, m/s")
    d("EKF2_MIN_RNG", 0.1, minimum=0.01, maximum=0.5,
      description="range finder reading on the ground (ground clearance), m")
    d("EKF2_NOAID_TOUT", 5_000_000, kind=i, minimum=500_000, maximum=10_000_000,
      description="dead reckoning after the last aiding before the position is invalid, us")
    d("SYS_HAS_GPS", 1, kind=i, minimum=0, maximum=1,
      description="the vehicle has a GPS (0: no GPS pre-arm checks)")
    d("OCT_GAIN_SET", 0, kind=i, minimum=0, maximum=len(gain_set_names) - 1,
      description="gain set: " + ", ".join(f"{k} {n}" for k, n in
                                           enumerate(gain_set_names))
      + " (auto: chosen for the 250 Hz loop and the motor lag)")
    d("OCT_FUZZY", 1, kind=i, minimum=0, maximum=1,
      description="1: fuzzy gain scheduling, 0: the fixed gains of the set")
    d("OCT_TILT_MAX", tilt_deg, minimum=1.0, maximum=60.0,
      description="tilt limit of the cascade, deg")
    d("OCT_ACC_FF", 1.0, minimum=0.0, maximum=1.5,
      description="weight of the reference acceleration feedforward")
    for group in SCALE_GROUPS:
        for k in ("KP", "KV", "KI"):
            d(f"OCT_{group}_{k}", DEFAULT_SCALES.get(f"{group}_{k}", 1.0), minimum=0.0,
              maximum=10.0,
              description=f"factor on the scheduled {k.lower()} of the {group.lower()} axes")
    # PX4's multicopter attitude level (the `attitude` output), values of our PX4 airframe
    px4_names = _define_px4(params, airframe)
    d("BAT1_N_CELLS", 4, kind=i, minimum=1, maximum=14, description="battery cells (LiPo)")
    d("BAT1_CAPACITY", 5000.0, minimum=100.0, maximum=100000.0,
      description="battery capacity, mAh")
    d("BAT1_R_INTERNAL", 0.02, minimum=0.0, maximum=1.0,
      description="battery internal resistance, ohm")
    define_logger_params(params)  # SDLOG_MODE (autopilot/logger.py), last
    return px4_names


def _define_px4(params: ParamStore, airframe: Airframe) -> list[str]:
    """MC_* / IMU_*GYRO_CUTOFF / THR_MDL_FAC / CA_ROTOR* with the values of our generated
    PX4 SITL airframe file (PX4 v1.15.4 defaults where the file sets none): the
    attitude level runs PX4's law on them (octo_sitl/control/px4_multicopter.py)."""
    d = params.define
    values = px4_params(airframe)
    names = []
    for name, (lo, hi, text) in px4.PARAM_INFO.items():
        d(name, values[name], minimum=lo, maximum=hi, description=text + " (PX4)")
        names.append(name)
    n = int(values["CA_ROTOR_COUNT"])
    d("CA_ROTOR_COUNT", n, kind=PARAM_INT32, minimum=n, maximum=n,
      description="rotor count of PX4's allocation (fixed: the airframe's)")
    names.append("CA_ROTOR_COUNT")
    what = {"PX": ("x position, m FRD", -5.0, 5.0), "PY": ("y position, m FRD", -5.0, 5.0),
            "PZ": ("z position, m FRD", -5.0, 5.0),
            "KM": ("moment coefficient, m (+ CCW from above)", -1.0, 1.0),
            "CT": ("thrust at full command, N", 0.0, 1000.0)}
    for name in px4.rotor_param_names(n):
        text, lo, hi = what[name[-2:]]
        d(name, values[name], minimum=lo, maximum=hi,
          description=f"rotor {name[8:-3]} {text} (PX4 allocation)")
        names.append(name)
    return names

