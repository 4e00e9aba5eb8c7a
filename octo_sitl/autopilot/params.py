"""The autopilot's parameter definitions (names, defaults, bounds, descriptions; PX4 v1.15's
names and meanings where PX4 has the parameter) and the live store that counts changes."""

from __future__ import annotations

from dataclasses import dataclass

from octo_sitl.autopilot.interface import PARAM_INT32, ParamStore
from octo_sitl.autopilot.logger import define_params as define_logger_params
from octo_sitl.control import px4_multicopter as px4
from octo_sitl.physics.sensors import SensorConfig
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
    d("MIS_TAKEOFF_ALT", 2.5, minimum=0.5, maximum=100.0,
      description="take-off altitude above home, m")
    d("MPC_TKO_SPEED", 1.5, minimum=0.2, maximum=5.0, description="take-off climb rate, m/s")
    d("COM_SPOOLUP_TIME", 1.0, minimum=0.0, maximum=30.0,
      description="motor spool-up after arming before a take-off may start, s")
    d("MPC_TKO_RAMP_T", 3.0, minimum=0.1, maximum=10.0,
      description="take-off ramp: the climb-rate limit ramps to MPC_TKO_SPEED in this time, s")
    d("MPC_Z_VEL_P_ACC", 12.1, minimum=2.0, maximum=15.0,
      description="here only the take-off ramp's start, -g / this value, m/s (PX4's vertical "
      "velocity gain, 12.1 in the project's PX4 airframe)")
    d("SYS_FAILURE_EN", 0, kind=i, minimum=0, maximum=1,
      description="accept MAV_CMD_INJECT_FAILURE (failure injection for testing)")
    d("COM_OF_LOSS_T", 1.0, minimum=0.0, maximum=60.0,
      description="offboard setpoint loss timeout, s (sim time)")
    d("COM_OBL_RC_ACT", 4, kind=i, minimum=0, maximum=7,
      description="offboard loss action: 0 Position, 1 Altitude, 2 Stabilized (no RC: "
      "Hold), 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm")
    d("COM_DISARM_LAND", 2.0, minimum=-1.0, maximum=20.0,
      description="auto-disarm after landing, s (<= 0: off)")
    d("COM_DISARM_PRFLT", 10.0, minimum=-1.0, maximum=60.0,
      description="auto-disarm when not taking off after arming, s (<= 0: off)")
    d("MIS_DIST_1WP", 200.0, minimum=-1.0, maximum=10000.0,
      description="maximum horizontal distance of the first waypoint from home, m (<= 0: "
      "off; PX4 900)")
    d("MIS_TKO_LAND_REQ", 0, kind=i, minimum=0, maximum=4,
      description="mission take-off/land items required: 0 none, 1 take-off, 2 land, "
      "3 both, 4 both or neither")
    d("COM_RC_LOSS_T", 0.5, minimum=0.0, maximum=35.0,
      description="manual control loss timeout, s (sim time; PX4 0.5)")
    d("NAV_RCL_ACT", 2, kind=i, minimum=0, maximum=6,
      description="manual control loss action in a manual mode: 0 none, 1 Hold, 2 Return, "
      "3 Land, 5 Terminate, 6 Disarm")
    d("COM_FAIL_ACT_T", 5.0, minimum=0.0, maximum=25.0,
      description="delay of the manual control loss action after the loss, s")
    d("COM_RCL_EXCEPT", 0, kind=i, minimum=0, maximum=7,
      description="modes without the manual control loss failsafe: bit 0 Mission, 1 Hold, "
      "2 Offboard")
    d("MPC_VEL_MANUAL", 5.0, minimum=0.5, maximum=20.0,
      description="horizontal speed at full stick in POSCTL, m/s (PX4 10)")
    d("MPC_MAN_Y_MAX", 150.0, minimum=0.0, maximum=400.0,
      description="yaw rate at full stick, deg/s (PX4 150)")
    d("MPC_MAN_TILT_MAX", 35.0, minimum=0.0, maximum=90.0,
      description="tilt at full stick in MANUAL/STABILIZED, deg (PX4 35)")
    d("MAN_DEADZONE", 0.1, minimum=0.0, maximum=0.5,
      description="stick dead zone around the centres, fraction (PX4 0.1)")
    d("GF_ACTION", 2, kind=i, minimum=0, maximum=5,
      description="geofence breach action: 0 none, 1 warning, 2 Hold, 3 Return, "
      "4 Terminate, 5 Land")
    d("NAV_ACC_RAD", 1.0, minimum=0.05, maximum=200.0,
      description="mission acceptance radius, m (PX4 default 10 m: too coarse here)")
    d("NAV_MC_ALT_RAD", 0.8, minimum=0.05, maximum=10.0,
      description="mission altitude acceptance, m")
    d("MPC_XY_VEL_MAX", 5.0, minimum=0.1, maximum=20.0,
      description="horizontal speed limit of the references, m/s (PX4 12)")
    d("MPC_Z_VEL_MAX_UP", 3.0, minimum=0.1, maximum=8.0, description="climb rate limit, m/s")
    d("MPC_Z_VEL_MAX_DN", 1.5, minimum=0.1, maximum=4.0,
      description="descent rate limit, m/s")
    d("MPC_ACC_HOR", 2.0, minimum=0.2, maximum=10.0,
      description="horizontal acceleration limit of the references, m/s^2 (PX4 3)")
    d("MPC_ACC_UP_MAX", 4.0, minimum=0.2, maximum=10.0,
      description="upward acceleration limit, m/s^2")
    d("MPC_ACC_DOWN_MAX", 3.0, minimum=0.2, maximum=10.0,
      description="downward acceleration limit, m/s^2")
    d("MPC_JERK_AUTO", 4.0, minimum=0.5, maximum=80.0,
      description="jerk limit of the references, m/s^3")
    d("MC_ORBIT_RAD_MAX", 1000.0, minimum=1.0, maximum=10000.0,
      description="maximum radius of an orbit (MAV_CMD_DO_ORBIT), m")
    d("MPC_YAWRAUTO_MAX", 45.0, minimum=5.0, maximum=360.0,
      description="yaw rate limit of the references, deg/s")
    d("MPC_LAND_SPEED", 0.7, minimum=0.1, maximum=2.0,
      description="final descent rate when landing, m/s")
    d("MPC_LAND_ALT2", 5.0, minimum=0.0, maximum=100.0,
      description="height above home below which landing descends at MPC_LAND_SPEED, m")
    d("RTL_RETURN_ALT", 15.0, minimum=0.0, maximum=500.0,
      description="return altitude above the destination, m (PX4 60: for this small "
      "vehicle 15)")
    d("RTL_DESCEND_ALT", 5.0, minimum=0.0, maximum=500.0,
      description="altitude above the destination to descend to before landing, m "
      "(PX4 30)")
    d("RTL_MIN_DIST", 10.0, minimum=0.0, maximum=500.0,
      description="horizontal distance from the destination within which the return "
      "altitude follows the cone RTL_CONE_ANG, m (PX4 10)")
    d("RTL_CONE_ANG", 45, kind=i, minimum=0, maximum=90,
      description="half angle of the return cone, deg (0: always RTL_RETURN_ALT; PX4 45)")
    d("FD_FAIL_R", 60, kind=i, minimum=0, maximum=180,
      description="roll failure threshold, deg (0: off; PX4 60)")
    d("FD_FAIL_P", 60, kind=i, minimum=0, maximum=180,
      description="pitch failure threshold, deg (0: off; PX4 60)")
    d("FD_FAIL_R_TTRI", 0.3, minimum=0.02, maximum=5.0,
      description="roll failure trigger time, s (PX4 0.3)")
    d("FD_FAIL_P_TTRI", 0.3, minimum=0.02, maximum=5.0,
      description="pitch failure trigger time, s (PX4 0.3)")
    d("COM_LKDOWN_TKO", 3.0, minimum=-1.0, maximum=5.0,
      description="after take-off, an attitude failure within this time locks the motors "
      "down, s (PX4 3)")
    d("CBRK_FLIGHTTERM", 121212, kind=i, minimum=0, maximum=121212,
      description="flight termination circuit breaker: 121212 engaged (an attitude "
      "failure is only reported), other values terminate (motors off)")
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
    values = px4.px4_params(airframe)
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

