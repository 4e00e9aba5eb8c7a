"""The fake autopilot's commander: arming, flight modes, missions, offboard, failsafes, and the
smooth references they fly. No MAVLink, no control law: it decides *what* to fly each step.

Arming (pre-arm checks; MAV_CMD_COMPONENT_ARM_DISARM param2 21196 = force bypasses them all):
healthy gyro, accelerometer, magnetometer and barometer, a good 3D GPS fix, home set, landed,
and a mode that can arm (not Land or Return; Offboard only with a setpoint stream; Mission
only with a mission). Disarming in the air needs force. Auto-disarm: COM_DISARM_LAND s after
a landing, COM_DISARM_PRFLT s after arming without taking off (PX4's parameters).

Modes (PX4 custom_mode values, `FlightMode`):
- AUTO.TAKEOFF: climb at MPC_TKO_SPEED to MIS_TAKEOFF_ALT (or the command's altitude) above
  home over the take-off point, then AUTO.LOITER there.
- AUTO.LOITER (Hold): hold the braking point (or the point a manoeuvre ended at); on the
  ground: stay landed, motors idle.
- AUTO.LAND: hold horizontally and descend at MPC_Z_VEL_MAX_DN, at MPC_LAND_SPEED below
  MPC_LAND_ALT2 above home; the land detector then idles the motors and auto-disarms.
- AUTO.RTL: as PX4 v1.15 (`rtl.py`): to the closest of home and the rally points, climbing
  to the return altitude (RTL_RETURN_ALT, lowered by the RTL_CONE_ANG cone within
  RTL_MIN_DIST, never below the current altitude), then down to RTL_DESCEND_ALT above it,
  then land.
- AUTO.MISSION: NAV_WAYPOINT (param1 hold s, param2 acceptance radius, 0: NAV_ACC_RAD; param4
  yaw deg, NaN: keep), NAV_LOITER_TIME, NAV_LOITER_UNLIM, NAV_TAKEOFF, NAV_LAND,
  NAV_RETURN_TO_LAUNCH; DO_CHANGE_SPEED (param2 m/s > 0: the horizontal speed limit until
  the mission ends) and DO_LAND_START (the landing sequence's marker, MAV_CMD_DO_LAND_START
  jumps there) are done at once, other commands are skipped with a notice, and each of these
  non-navigation items is reported reached as PX4 does. Before a mission starts, PX4's
  feasibility rules apply (`feasibility.py`: MIS_DIST_1WP, take-off/land items,
  MIS_TKO_LAND_REQ). An item is reached within
  its acceptance radius horizontally and NAV_MC_ALT_RAD vertically (after its hold time); the
  core then emits MissionReached and advances. Started on the ground without a take-off item,
  the vehicle first climbs vertically to the first item's altitude (at least MIS_TAKEOFF_ALT).
  After the last item: Hold (or landed, if it landed).
- OFFBOARD (as PX4 v1.15.4, offboardCheck.cpp): entering needs the latest setpoint to be
  younger than COM_OF_LOSS_T (sim time; one setpoint is enough); after COM_OF_LOSS_T s
  (sim time) without a setpoint the COM_OBL_RC_ACT action runs
  (PX4's values: 0 Position, 1 Altitude, 2 Stabilized, 3 Return, 4 Land, 5 Hold, 6 Terminate,
  7 Disarm; without RC the fake autopilot maps 0-2 to Hold; 6 and 7 stop the motors; our
  default is 4, Land) with a STATUSTEXT. Position setpoints: position only -> smoothed toward
  it like an auto target; velocity only -> the reference velocity follows it (acceleration
  limited) and the reference position integrates it; position and velocity -> PX4's position
  loop (MPC_XY_P / MPC_Z_P) with the velocity as feedforward, limited to MPC_XY_VEL_MAX /
  MPC_Z_VEL_MAX_* (PX4 PositionControl.cpp); a yaw rate without a yaw turns the yaw at that
  rate (up to MC_YAWRATE_MAX). Attitude and actuator setpoints bypass the references.
- MANUAL, STABILIZED, ALTCTL, POSCTL: flown from manual control input (MANUAL_CONTROL,
  RC_CHANNELS_OVERRIDE; `manual.py`): velocities in POSCTL/ALTCTL, attitude and thrust in
  MANUAL/STABILIZED; without fresh input (COM_RC_LOSS_T) they hold the position.
- Reposition (MAV_CMD_DO_REPOSITION, QGC's "go to location"): in the air, Hold at the new
  point (lat/lon, altitude, yaw; each optional), as PX4's navigator does.
- Geofence (`geofence.py`, uploaded as mission type 1): leaving it triggers GF_ACTION once
  (PX4's values: 0 none, 1 warning, 2 Hold (default), 3 Return, 4 Terminate, 5 Land);
  checked at 10 Hz in the air on the predicted stopping point (PX4's GF_PREDICT); a
  DO_REPOSITION to a point outside is not flown (Hold here, as PX4's navigator). Rally
  points (mission type 2) are RTL destinations.
- Failsafe: losing the position estimate (no good GPS fix for 1 s) in flight switches to
  AUTO.LAND (the horizontal estimate then dead-reckons; the barometer keeps the height).
  Low battery only warns (PX4's COM_LOW_BAT_ACT default).

References (`traj_step`, compiled): toward a target the reference velocity is limited by
MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP / MPC_Z_VEL_MAX_DN and a braking curve, its acceleration by
MPC_ACC_HOR / MPC_ACC_UP_MAX / MPC_ACC_DOWN_MAX and its jerk by MPC_JERK_AUTO; yaw slews at
MPC_YAWRAUTO_MAX. The cascade gets the reference position and velocity, and the reference
acceleration as feedforward.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numba as nb
import numpy as np

from octo_sitl.autopilot import feasibility, geofence, manual, rtl
from octo_sitl.autopilot.estimator import Estimator
from octo_sitl.autopilot.failure_detector import CBRK_FLIGHTTERM_ENGAGED, AttitudeFailure
from octo_sitl.autopilot.flight_control import FlightControl, quaternion_to_euler
from octo_sitl.autopilot.interface import (
    ActuatorSetpoint,
    AttitudeSetpoint,
    CommandResult,
    FlightMode,
    LandedState,
    MissionItem,
    MissionReached,
    OffboardSetpoint,
    ParamStore,
    PositionSetpoint,
    StatusText,
)

# MAV_SEVERITY
SEV_CRITICAL, SEV_ERROR, SEV_WARNING, SEV_NOTICE, SEV_INFO = 2, 3, 4, 5, 6

# MAV_CMD used in missions
NAV_WAYPOINT = 16
NAV_LOITER_UNLIM = 17
NAV_LOITER_TIME = 19
NAV_RETURN_TO_LAUNCH = 20
NAV_LAND = 21
NAV_TAKEOFF = 22
NAV_COMMANDS = (NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_LAND,
                NAV_TAKEOFF)
DO_CHANGE_SPEED = 178
DO_LAND_START = 189

# MAV_FRAME
FRAME_GLOBAL = (0, 5)  # altitude AMSL
FRAME_GLOBAL_RELATIVE = (3, 6, 10, 11)  # altitude above home (terrain frames treated alike)
FRAME_LOCAL_NED = (1, 7)  # x, y in m * 1e4 (MISSION_ITEM_INT), z down
FRAME_MISSION = 2

# COM_OBL_RC_ACT
OBL_POSITION, OBL_ALTITUDE, OBL_STABILIZED, OBL_RETURN, OBL_LAND, OBL_HOLD = range(6)
OBL_TERMINATE, OBL_DISARM = 6, 7
OBL_NAMES = ("Position (no RC: Hold)", "Altitude (no RC: Hold)", "Stabilized (no RC: Hold)",
             "Return", "Land", "Hold", "Terminate", "Disarm")

MANUAL_MODES = (FlightMode.MANUAL, FlightMode.STABILIZED, FlightMode.ALTCTL, FlightMode.POSCTL)
MODES_AS_HOLD = (FlightMode.MANUAL, FlightMode.ALTCTL, FlightMode.POSCTL, FlightMode.STABILIZED,
                 FlightMode.AUTO_READY)
POSITION_MODES = (FlightMode.AUTO_TAKEOFF, FlightMode.AUTO_LOITER, FlightMode.AUTO_MISSION,
                  FlightMode.AUTO_RTL, FlightMode.AUTO_LAND, *MODES_AS_HOLD)

# Land detector (PX4 land_detector analogues)
LAND_TRIGGER_TIME = 1.0  # s (LNDMC_TRIG_TIME)
LAND_VZ_MAX = 0.25  # m/s
LAND_VXY_MAX = 0.5  # m/s
LAND_THRUST_FRACTION = 0.8  # of hover thrust
LIFTOFF_HEIGHT = 0.25  # m above the landing point
LAND_LEAD = 0.5  # m: the descending reference stays at most this far below the estimate

# trajectory modes
T_GOTO, T_VELOCITY, T_TRACK, T_DESCEND = 0, 1, 2, 3
# trajectory state r: position (3), velocity (3), acceleration (3), yaw
R_P, R_V, R_A, R_PSI = 0, 3, 6, 9
N_R = 10
# limits
L_VXY, L_VUP, L_VDN, L_AXY, L_AUP, L_ADN, L_JERK, L_YAWRATE = range(8)
N_L = 8
K_POS = 1.0  # 1/s, position gain of the reference near its target
K_VEL = 3.0  # 1/s, velocity gain of the reference
PX4_XY_P = 0.95  # 1/s, PX4 MPC_XY_P (default): offboard position + velocity setpoints
PX4_Z_P = 1.0  # 1/s, PX4 MPC_Z_P (default)
BRAKE = 0.8  # fraction of the acceleration limit used by the braking curve

_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}


@nb.njit(**_JIT)
def _clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else (hi if v > hi else v)


@nb.njit(**_JIT)
def _brake_speed(d: float, v: float, a_now: float, a: float, jerk: float) -> float:
    """The speed toward a target d m away from which the reference still stops there: the
    braking curve sqrt(2 A d'), A = BRAKE a, where d' = d less the extra distance that turning
    the acceleration from a_now (toward the target) to -A at the jerk limit costs at speed v,
    and the velocity loop's lag v / K_VEL; linear (K_POS d) near the target."""
    A = BRAKE * a
    a0 = max(a_now, 0.0)
    t1 = (a0 + A) / jerk  # time to reach full braking
    d1 = v * t1 + 0.5 * a0 * t1 * t1 - jerk * t1 * t1 * t1 / 6.0
    v1 = max(v + a0 * t1 - 0.5 * jerk * t1 * t1, 0.0)
    extra = d1 + v1 * v1 / (2.0 * A) - v * v / (2.0 * A) + v / K_VEL
    de = max(d - max(extra, 0.0), 0.0)
    return min(math.sqrt(2.0 * A * de), K_POS * d)


@nb.njit(**_JIT)
def _constrain_xy(an: float, ae: float, bn: float, be: float, vmax: float
                  ) -> tuple[float, float]:
    """a + s b with the largest s in [0, 1] whose norm stays <= vmax; a alone scaled to
    vmax if it is already longer (PX4 ControlMath::constrainXY: the first vector has
    priority)."""
    sn, se = an + bn, ae + be
    if sn * sn + se * se <= vmax * vmax:
        return sn, se
    a2 = an * an + ae * ae
    if a2 >= vmax * vmax:
        k = vmax / math.sqrt(a2)
        return an * k, ae * k
    b2 = bn * bn + be * be
    if b2 <= 0.0:
        return an, ae
    # |a + s b| = vmax: s^2 b.b + 2 s a.b + a.a - vmax^2 = 0, the positive root
    ab = an * bn + ae * be
    s = (-ab + math.sqrt(max(ab * ab - b2 * (a2 - vmax * vmax), 0.0))) / b2
    return an + s * bn, ae + s * be


@nb.njit(**_JIT)
def traj_step(r, mode, tp, tv, tpsi, lim, dt, z_floor, ref, acc):
    """Advance the reference `r` by dt toward target position `tp` (T_GOTO), velocity `tv`
    (T_VELOCITY; T_DESCEND: horizontal go-to, vertical velocity tv[2]) or position with
    velocity feedforward (T_TRACK: PX4's offboard position + velocity, velocity-limited).
    `z_floor`: the reference z is kept <= it (NaN: no bound). Writes the cascade reference
    `ref` (x, y, z, psi, vx, vy, vz) and the acceleration feedforward `acc`."""
    # desired velocity
    vd = np.zeros(3)
    if mode == T_TRACK:
        # PX4 PositionControl::_positionControl: the position error through MPC_XY_P /
        # MPC_Z_P plus the velocity feedforward, limited to MPC_XY_VEL_MAX with the
        # position part first (ControlMath::constrainXY), vertically to the climb/descent
        # limits. The reference reaches it within the acceleration limits below, so the
        # position part also keeps to the braking curve (PX4's velocity loop brakes harder
        # than MPC_ACC_HOR and does not overshoot)
        dn, de = tp[0] - r[R_P], tp[1] - r[R_P + 1]
        d = math.sqrt(dn * dn + de * de)
        pn = pe = 0.0
        if d > 1e-9:
            a_now = (r[R_A] * dn + r[R_A + 1] * de) / d
            s = min(PX4_XY_P * d, _brake_speed(d, math.hypot(r[R_V], r[R_V + 1]), a_now,
                                               lim[L_AXY], lim[L_JERK]))
            pn, pe = dn / d * s, de / d * s
        vd[0], vd[1] = _constrain_xy(pn, pe, tv[0], tv[1], lim[L_VXY])
        dz = tp[2] - r[R_P + 2]
        a_brake = lim[L_ADN] if dz < 0.0 else lim[L_AUP]
        a_now = r[R_A + 2] if dz > 0.0 else -r[R_A + 2]
        s = min(PX4_Z_P * abs(dz), _brake_speed(abs(dz), abs(r[R_V + 2]), a_now, a_brake,
                                                lim[L_JERK]))
        vd[2] = _clamp(tv[2] + (s if dz > 0.0 else -s), -lim[L_VUP], lim[L_VDN])
    elif mode == T_VELOCITY:
        vd[0], vd[1] = tv[0], tv[1]
        h = math.sqrt(vd[0] * vd[0] + vd[1] * vd[1])
        if h > lim[L_VXY]:
            vd[0] *= lim[L_VXY] / h
            vd[1] *= lim[L_VXY] / h
        vd[2] = _clamp(tv[2], -lim[L_VUP], lim[L_VDN])
    else:
        dn, de = tp[0] - r[R_P], tp[1] - r[R_P + 1]
        d = math.sqrt(dn * dn + de * de)
        if d > 1e-9:
            a_now = (r[R_A] * dn + r[R_A + 1] * de) / d
            s = min(lim[L_VXY], _brake_speed(d, math.hypot(r[R_V], r[R_V + 1]), a_now,
                                             lim[L_AXY], lim[L_JERK]))
            vd[0], vd[1] = dn / d * s, de / d * s
        if mode == T_DESCEND:
            vd[2] = _clamp(tv[2], -lim[L_VUP], lim[L_VDN])
        else:
            dz = tp[2] - r[R_P + 2]
            a_brake = lim[L_ADN] if dz < 0.0 else lim[L_AUP]  # decelerating a climb: down
            a_now = r[R_A + 2] if dz > 0.0 else -r[R_A + 2]
            s = _brake_speed(abs(dz), abs(r[R_V + 2]), a_now, a_brake, lim[L_JERK])
            vd[2] = _clamp(s if dz > 0.0 else -s, -lim[L_VUP], lim[L_VDN])
    # desired acceleration, limited, then jerk-limited
    an = K_VEL * (vd[0] - r[R_V])
    ae = K_VEL * (vd[1] - r[R_V + 1])
    h = math.sqrt(an * an + ae * ae)
    if h > lim[L_AXY]:
        an *= lim[L_AXY] / h
        ae *= lim[L_AXY] / h
    ad = _clamp(K_VEL * (vd[2] - r[R_V + 2]), -lim[L_AUP], lim[L_ADN])
    dj = lim[L_JERK] * dt
    r[R_A] += _clamp(an - r[R_A], -dj, dj)
    r[R_A + 1] += _clamp(ae - r[R_A + 1], -dj, dj)
    r[R_A + 2] += _clamp(ad - r[R_A + 2], -dj, dj)
    for i in range(3):
        r[R_P + i] += r[R_V + i] * dt + 0.5 * r[R_A + i] * dt * dt
        r[R_V + i] += r[R_A + i] * dt
    if z_floor == z_floor and r[R_P + 2] > z_floor:
        r[R_P + 2] = z_floor
    # yaw slew
    e = tpsi - r[R_PSI]
    e = math.pi - (math.pi - e) % (2.0 * math.pi)
    step = lim[L_YAWRATE] * dt
    r[R_PSI] += _clamp(e, -step, step)
    r[R_PSI] = math.pi - (math.pi - r[R_PSI]) % (2.0 * math.pi)
    ref[0], ref[1], ref[2] = r[R_P], r[R_P + 1], r[R_P + 2]
    ref[3] = r[R_PSI]
    ref[4], ref[5], ref[6] = r[R_V], r[R_V + 1], r[R_V + 2]
    acc[0], acc[1], acc[2] = r[R_A], r[R_A + 1], r[R_A + 2]


@dataclass
class NavTarget:
    """Where a mission item wants the vehicle (local NED from home) and how to accept it."""

    seq: int
    command: int
    position: tuple[float, float, float] | None  # m, None: no position (RTL)
    radius: float  # m
    hold: float  # s
    yaw: float | None  # rad


class Commander:
    """Arming, modes, missions, offboard and failsafes; `update` once per control step."""

    def __init__(self, params: ParamStore, estimator: Estimator, fc: FlightControl,
                 emit: Callable[[StatusText | MissionReached], None]) -> None:
        self.p = params
        self.est = estimator
        self.fc = fc
        self.emit = emit
        self.hover_thrust = fc.hover_thrust
        self.r = np.zeros(N_R)
        self.lim = np.zeros(N_L)
        self.tp = np.zeros(3)
        self.tv = np.zeros(3)
        self.tpsi = 0.0
        self._yaw_rate_sp: float | None = None  # rad/s, an offboard yaw rate being flown
        self.tmode = T_GOTO
        self.z_floor = math.nan
        self.refresh_params()
        self.armed = False
        self.mode = FlightMode.AUTO_LOITER
        # PX4 UserModeIntention: the last mode the user asked for that does not prevent
        # arming (not Land or Return) is the mode after a disarm; AUTO.LOITER at boot
        self.mode_after_disarm = FlightMode.AUTO_LOITER
        self.landed = True
        self.has_flown = False
        self.landed_since_us = 0
        self.armed_since_us = 0
        self.ground_z = 0.0
        self._land_timer = 0.0
        self._kind_prev = FlightControl.OFF
        self.now_us = 0
        self.phase = ""  # sub-state of the mode (takeoff/climb/return/land/...)
        self.mission_items: list[MissionItem] = []
        self.mission_current = -1
        self._nav: NavTarget | None = None
        self._reached_since_us: int | None = None
        self._mission_takeoff = False
        self._last_arrival_us = -(10**12)
        self.offboard_sp: OffboardSetpoint | None = None
        self.offboard_att: tuple | None = None  # (euler | None, rates | None, thrust N)
        self.last_setpoint_stamp_usec = -1
        self.takeoff_altitude: float | None = None
        self._low_battery_warned = False
        self.rally_points: list[tuple[float, float, float]] = []  # NED from home, m
        self.sticks = manual.Sticks()
        self.manual_att: tuple | None = None  # (euler, None, thrust N) in MANUAL/STABILIZED
        self.fence = geofence.Geofence()
        self._fence_inside = True
        self._fence_countdown = 0
        self.rtl_target = (0.0, 0.0, 0.0)  # the destination of the RTL in progress
        self.attitude_failure = AttitudeFailure()
        self.takeoff_us = 0  # sim time of the last take-off detected

    # -- parameters

    def refresh_params(self) -> None:
        """Read the limits from the parameters (after any change)."""
        g = self.p.get
        lim = self.lim
        lim[L_VXY] = g("MPC_XY_VEL_MAX")
        lim[L_VUP] = g("MPC_Z_VEL_MAX_UP")
        lim[L_VDN] = g("MPC_Z_VEL_MAX_DN")
        lim[L_AXY] = g("MPC_ACC_HOR")
        lim[L_AUP] = g("MPC_ACC_UP_MAX")
        lim[L_ADN] = g("MPC_ACC_DOWN_MAX")
        lim[L_JERK] = g("MPC_JERK_AUTO")
        lim[L_YAWRATE] = math.radians(g("MPC_YAWRAUTO_MAX"))
        # horizontal acceleration at the tilt limit (OCT_TILT_MAX), m/s^2
        tilt = g("OCT_TILT_MAX") if "OCT_TILT_MAX" in self.p.params else 35.0
        self.acc_tilt = 9.81 * math.tan(math.radians(min(tilt, 60.0)))
        # the rate controller's yaw limit (PX4 mc_rate_control); absent: no limit
        self.yawrate_max = (math.radians(g("MC_YAWRATE_MAX")) if "MC_YAWRATE_MAX" in
                            self.p.params else math.inf)
        self.of_loss_t = g("COM_OF_LOSS_T")
        self.obl_action = int(g("COM_OBL_RC_ACT"))
        self.disarm_land = g("COM_DISARM_LAND")
        self.disarm_preflight = g("COM_DISARM_PRFLT")
        self.dist_1wp = g("MIS_DIST_1WP")
        self.takeoff_land_req = int(g("MIS_TKO_LAND_REQ"))
        self.gf_action = int(g("GF_ACTION"))
        self.rc_loss_t = g("COM_RC_LOSS_T")
        self.man = (g("MPC_VEL_MANUAL"), math.radians(g("MPC_MAN_Y_MAX")),
                    math.radians(g("MPC_MAN_TILT_MAX")), g("MAN_DEADZONE"))
        self.takeoff_alt = g("MIS_TAKEOFF_ALT")
        self.takeoff_speed = g("MPC_TKO_SPEED")
        self.land_speed = g("MPC_LAND_SPEED")
        self.land_alt2 = g("MPC_LAND_ALT2")
        self.acc_rad = g("NAV_ACC_RAD")
        self.alt_rad = g("NAV_MC_ALT_RAD")
        self.rtl_alt = g("RTL_RETURN_ALT")
        self.rtl_descend_alt = g("RTL_DESCEND_ALT")
        self.rtl_min_dist = g("RTL_MIN_DIST")
        self.rtl_cone = g("RTL_CONE_ANG")
        self.fd = (g("FD_FAIL_R"), g("FD_FAIL_R_TTRI"), g("FD_FAIL_P"), g("FD_FAIL_P_TTRI"))
        self.lockdown_after_takeoff = g("COM_LKDOWN_TKO")
        self.flight_termination = int(g("CBRK_FLIGHTTERM")) != CBRK_FLIGHTTERM_ENGAGED

    # -- checks

    def prearm_failure(self) -> str:
        """Why arming would be denied now ("" when armable)."""
        h = self.est.health(self.now_us)
        for name, ok in (("gyro", h.gyro), ("accelerometer", h.accel), ("magnetometer", h.mag),
                         ("barometer", h.baro)):
            if not ok:
                return f"{name} not healthy"
        g = self.est.last_gps
        if g is None or g.fix_type < 3:
            return "no 3D GPS fix"
        if not h.gps:
            return (f"GPS quality insufficient ({g.satellites} satellites, eph {g.eph:.1f} m, "
                    f"epv {g.epv:.1f} m)")
        if self.est.home is None:
            return "home position not set"
        if self.attitude_failure.failed:
            e = self.est.euler
            return f"attitude failure ({self.attitude_failure.describe(e[0], e[1])})"
        if not self.landed:
            return "vehicle not landed"
        if self.mode in (FlightMode.AUTO_LAND, FlightMode.AUTO_RTL):
            return f"not armable in {self.mode.name}"
        if self.mode == FlightMode.OFFBOARD and not self.offboard_stream_ok():
            return "no offboard setpoint stream"
        if self.mode == FlightMode.AUTO_MISSION:
            return self.mission_infeasible() or ("" if self.mission_items else "no mission")
        return ""

    def mission_infeasible(self) -> str:
        """PX4's feasibility verdict on the stored mission ("" when it may start)."""
        items = self.mission_items
        if not items:
            return "Mission denied: no mission"
        home = self.est.home
        proj = self.est.projection

        def distance(it: MissionItem) -> float:
            if it.frame in FRAME_LOCAL_NED:
                return math.hypot(it.x * 1e-4, it.y * 1e-4)
            if proj is None or home is None:
                return 0.0
            n, e, _ = proj.to_ned(it.x * 1e-7, it.y * 1e-7, home.altitude_m)
            return math.hypot(n, e)
        return feasibility.check(items, landed=self.landed,
                                 home_alt=home.altitude_m if home is not None else 0.0,
                                 acc_rad=self.acc_rad, dist_1wp=self.dist_1wp,
                                 takeoff_land_req=self.takeoff_land_req,
                                 distance_from_home=distance)

    def offboard_stream_ok(self) -> bool:
        """PX4 v1.15.4's rule (commander HealthAndArmingChecks/checks/offboardCheck.cpp): the
        latest offboard setpoint is younger than COM_OF_LOSS_T (sim time), and a position
        setpoint needs a valid position estimate. One setpoint just before the mode switch
        is enough (MAVSDK's examples rely on it)."""
        if self.offboard_sp is None or \
                (self.now_us - self._last_arrival_us) * 1e-6 >= self.of_loss_t:
            return False
        return not (isinstance(self.offboard_sp, PositionSetpoint) and not self._position_ok())

    def _position_ok(self) -> bool:
        return self.est.position_valid

    # -- commands

    def arm(self, force: bool) -> tuple[CommandResult, str]:
        if self.armed:
            return CommandResult.ACCEPTED, ""
        if not force:
            why = self.prearm_failure()
            if why:
                return CommandResult.DENIED, f"Arming denied: {why}"
        self.armed = True
        self.has_flown = False
        self.armed_since_us = self.now_us
        self.fc.reset()
        self.emit(StatusText(SEV_INFO, "Armed" + (" (forced)" if force else "")))
        if self.mode == FlightMode.AUTO_TAKEOFF:
            self._start_takeoff(self.takeoff_altitude)
        elif self.mode == FlightMode.AUTO_MISSION:
            self._start_mission()
        return CommandResult.ACCEPTED, ""

    def disarm(self, force: bool, why: str = "") -> tuple[CommandResult, str]:
        if not self.armed:
            return CommandResult.ACCEPTED, ""
        if not self.landed and not force:
            return CommandResult.DENIED, "Disarming denied: not landed"
        self.armed = False
        self.emit(StatusText(SEV_INFO if self.landed else SEV_CRITICAL,
                             "Disarmed" + (f" ({why})" if why else "")))
        # PX4 v1.15 Commander::disarm -> UserModeIntention::onDisarm: back to the user's mode
        # (after an AUTO.LAND or RTL landing: Hold, or the mode they flew before)
        if self.mode != self.mode_after_disarm:
            self.mode = self.mode_after_disarm
            self.phase = ""
        return CommandResult.ACCEPTED, ""

    def _intend(self, mode: FlightMode) -> None:
        """The user asked for `mode` (accepted): remember it for after the disarm unless it
        prevents arming (PX4 UserModeIntention::change, modePreventsArming)."""
        if mode not in (FlightMode.AUTO_LAND, FlightMode.AUTO_RTL):
            self.mode_after_disarm = mode

    def set_mode(self, custom_mode: int) -> tuple[CommandResult, str]:
        try:
            mode = FlightMode(int(custom_mode))
        except ValueError:
            return CommandResult.UNSUPPORTED, f"Mode {custom_mode} not supported"
        if mode == self.mode and mode != FlightMode.AUTO_MISSION:
            return CommandResult.ACCEPTED, ""
        if mode in POSITION_MODES and not self._position_ok():
            return CommandResult.DENIED, f"Mode {mode.name} denied: no valid position estimate"
        if mode == FlightMode.OFFBOARD:
            if self.offboard_sp is None or not self.offboard_stream_ok():
                if isinstance(self.offboard_sp, PositionSetpoint) and not self._position_ok():
                    return CommandResult.DENIED, "Offboard denied: no valid position estimate"
                return CommandResult.DENIED, (f"Offboard denied: no offboard setpoint within "
                                              f"COM_OF_LOSS_T ({self.of_loss_t:g} s)")
            self._enter(FlightMode.OFFBOARD)
            self._intend(mode)
            return CommandResult.ACCEPTED, ""
        if mode == FlightMode.AUTO_MISSION:
            why = self.mission_infeasible()
            if why:
                return CommandResult.DENIED, why
            self._enter(mode)
            self._intend(mode)
            if self.armed:
                self._start_mission()
            return CommandResult.ACCEPTED, ""
        if mode == FlightMode.AUTO_TAKEOFF:
            self.takeoff_altitude = None
            self._enter(mode)
            self._intend(mode)
            if self.armed:
                self._start_takeoff(None)
            return CommandResult.ACCEPTED, ""
        self._enter(mode)
        self._intend(mode)
        return CommandResult.ACCEPTED, ""

    def takeoff(self, altitude: float | None) -> tuple[CommandResult, str]:
        if altitude is not None and not (math.isfinite(altitude) and 0.5 <= altitude <= 500.0):
            return CommandResult.DENIED, f"Takeoff denied: altitude {altitude} m not in [0.5, 500]"
        if not self._position_ok():
            return CommandResult.DENIED, "Takeoff denied: no valid position estimate"
        self.takeoff_altitude = altitude
        self._enter(FlightMode.AUTO_TAKEOFF)
        self._intend(FlightMode.AUTO_TAKEOFF)
        if self.armed:
            self._start_takeoff(altitude)
        return CommandResult.ACCEPTED, ""

    def land(self) -> tuple[CommandResult, str]:
        if not self._position_ok():
            return CommandResult.DENIED, "Land denied: no valid position estimate"
        self._enter(FlightMode.AUTO_LAND)
        return CommandResult.ACCEPTED, ""

    def return_to_launch(self) -> tuple[CommandResult, str]:
        if not self._position_ok() or self.est.home is None:
            return CommandResult.DENIED, "Return denied: no home or position estimate"
        self._enter(FlightMode.AUTO_RTL)
        return CommandResult.ACCEPTED, ""

    def set_mission(self, items: list[MissionItem]) -> tuple[CommandResult, str]:
        for i, it in enumerate(items):
            if it.seq != i:
                return CommandResult.DENIED, f"Mission rejected: item {i} has seq {it.seq}"
            if it.command in (NAV_WAYPOINT, NAV_LOITER_TIME, NAV_LOITER_UNLIM, NAV_LAND,
                              NAV_TAKEOFF):
                if it.frame not in (*FRAME_GLOBAL, *FRAME_GLOBAL_RELATIVE, *FRAME_LOCAL_NED):
                    return CommandResult.DENIED, (f"Mission rejected: item {i}: frame "
                                                  f"{it.frame} not supported")
                if not math.isfinite(it.z):
                    return CommandResult.DENIED, f"Mission rejected: item {i}: altitude NaN"
        self.mission_items = list(items)
        self.mission_current = 0 if items else -1
        self._nav = None
        if self.mode == FlightMode.AUTO_MISSION:
            if items and self.armed:
                self._start_mission()
            elif not items:
                self._enter(FlightMode.AUTO_LOITER)
        return CommandResult.ACCEPTED, ""

    def set_current_mission_item(self, seq: int) -> tuple[CommandResult, str]:
        if not 0 <= seq < len(self.mission_items):
            return CommandResult.DENIED, f"Mission item {seq} does not exist"
        self.mission_current = seq
        self._nav = None
        if self.mode == FlightMode.AUTO_MISSION and self.armed:
            self._load_item()
        return CommandResult.ACCEPTED, ""

    def start_mission(self) -> tuple[CommandResult, str]:
        why = self.mission_infeasible()
        if why:
            return CommandResult.DENIED, why
        if not self._position_ok():
            return CommandResult.DENIED, "Mission denied: no valid position estimate"
        if self.mission_current < 0 or self.mission_current >= len(self.mission_items):
            self.mission_current = 0
        self._enter(FlightMode.AUTO_MISSION)
        self._intend(FlightMode.AUTO_MISSION)
        if self.armed:
            self._start_mission()
        return CommandResult.ACCEPTED, ""

    def _item_ned(self, it: MissionItem) -> tuple[float, float, float]:
        """A fence or rally item's position, local NED from home (altitude per frame)."""
        if it.frame in FRAME_LOCAL_NED:
            return it.x * 1e-4, it.y * 1e-4, it.z
        proj, home = self.est.projection, self.est.home
        if proj is None or home is None:
            raise ValueError("no home position yet")
        n, e, _ = proj.to_ned(it.x * 1e-7, it.y * 1e-7, home.altitude_m)
        d = -(it.z - home.altitude_m) if it.frame in FRAME_GLOBAL else -it.z
        return n, e, d

    def set_geofence(self, items: list[MissionItem]) -> tuple[CommandResult, str]:
        """Replace the geofence (mission type 1 items; empty: none)."""
        try:
            fence = geofence.from_items(items, lambda it: self._item_ned(it)[:2])
        except ValueError as e:
            return CommandResult.DENIED, f"Geofence rejected: {e}"
        self.fence = fence
        self._fence_inside = True
        return CommandResult.ACCEPTED, ""

    def set_rally(self, items: list[MissionItem]) -> tuple[CommandResult, str]:
        """Replace the rally points (mission type 2, MAV_CMD_NAV_RALLY_POINT 5100)."""
        try:
            points = [self._item_ned(it) for it in items if it.command == 5100]
        except ValueError as e:
            return CommandResult.DENIED, f"Rally points rejected: {e}"
        if len(points) != len(items):
            return CommandResult.DENIED, "Rally points rejected: only NAV_RALLY_POINT items"
        self.rally_points = points
        return CommandResult.ACCEPTED, ""

    def _geofence_check(self) -> None:
        """At 10 Hz in the air: GF_ACTION once when the vehicle leaves the fence."""
        self._fence_countdown -= 1
        if self._fence_countdown > 0 or self.fence.empty or self.landed:
            return
        self._fence_countdown = 25
        p, v = self.est.position, self.est.velocity
        # GF_PREDICT (PX4's default): test where the vehicle would stop, braking at MPC_ACC_HOR
        k = math.hypot(v[0], v[1]) / (2.0 * max(self.lim[L_AXY], 0.1))
        inside = self.fence.inside(p[0] + v[0] * k, p[1] + v[1] * k)
        breach = self._fence_inside and not inside
        self._fence_inside = inside
        if not breach or self.gf_action == geofence.GF_NONE:
            return
        act = self.gf_action if 0 <= self.gf_action < len(geofence.GF_NAMES) else 2
        self.emit(StatusText(SEV_CRITICAL, f"Geofence breached: {geofence.GF_NAMES[act]}"))
        if act == geofence.GF_HOLD:
            self._enter(FlightMode.AUTO_LOITER)
        elif act == geofence.GF_RETURN and self.est.home is not None:
            self._enter(FlightMode.AUTO_RTL)
        elif act == geofence.GF_LAND:
            self._enter(FlightMode.AUTO_LAND)
        elif act == geofence.GF_TERMINATE:
            self.disarm(True, "geofence: terminate")

    def manual_control(self, x: float, y: float, z: float, r: float) -> None:
        """Manual sticks (x, y, r in [-1, 1], z throttle in [0, 1]); non-finite ignored."""
        if not all(map(math.isfinite, (x, y, z, r))):
            return
        self.sticks = manual.Sticks(max(-1.0, min(1.0, x)), max(-1.0, min(1.0, y)),
                                    max(0.0, min(1.0, z)), max(-1.0, min(1.0, r)), self.now_us)

    def _manual_active(self) -> bool:
        return self.mode in MANUAL_MODES and self.sticks.fresh(self.now_us, self.rc_loss_t)

    def _manual_step(self, dt: float) -> bool:
        """Manual modes with fresh input: the velocity or attitude command of the sticks.
        True when the attitude layer flies (MANUAL/STABILIZED)."""
        s = self.sticks
        v_xy, yaw_rate, tilt, dz = self.man
        self.tpsi = self.tpsi + manual.deadzone(s.r, dz) * yaw_rate * dt
        if self.mode in (FlightMode.MANUAL, FlightMode.STABILIZED):
            euler = manual.attitude_command(s, self.tpsi, tilt)
            self.manual_att = (euler, None, s.z * self.fc.thrust_max)
            return True
        self.manual_att = None
        vel = manual.velocity_command(s, self.tpsi, v_xy, self.lim[L_VUP], self.lim[L_VDN], dz)
        if any(abs(v) > 1e-9 for v in vel):
            self.tmode = T_VELOCITY
            self.tv[:] = vel
        elif self.tmode == T_VELOCITY:
            self._hold_here()  # sticks centred: brake and hold
        return False

    @property
    def attitude_setpoint(self) -> tuple | None:
        """(euler | None, rates | None, thrust N) the attitude layer flies now."""
        return self.manual_att if self.mode in MANUAL_MODES else self.offboard_att

    def reposition(self, lat: float | None, lon: float | None, alt: float | None,
                   yaw: float | None) -> tuple[CommandResult, str]:
        """DO_REPOSITION: Hold at (lat, lon) deg, `alt` m above home, heading `yaw` rad (None:
        keep each). A point outside the geofence (GF_ACTION above warning) is not flown to:
        Hold here, "Reposition is outside geofence" (PX4)."""
        if not self.armed or self.landed:
            return CommandResult.DENIED, "Reposition denied: not in the air"
        if not self._position_ok() or self.est.projection is None or self.est.home is None:
            return CommandResult.DENIED, "Reposition denied: no valid position estimate"
        self._enter(FlightMode.AUTO_LOITER)
        self._intend(FlightMode.AUTO_LOITER)
        if lat is not None and lon is not None:
            n, e, _ = self.est.projection.to_ned(lat, lon, self.est.home.altitude_m)
            if self.gf_action not in (geofence.GF_NONE, geofence.GF_WARN) and \
                    not self.fence.inside(n, e):
                # PX4 navigator_main.cpp (geofence_allows_position): the point is ignored,
                # the vehicle holds where it is; Commander has switched to Hold and accepts
                self.emit(StatusText(SEV_CRITICAL, "Reposition is outside geofence"))
                return CommandResult.ACCEPTED, ""
            self.tp[0], self.tp[1] = n, e
        if alt is not None:
            self.tp[2] = -alt
        if yaw is not None:
            self.tpsi = yaw
        return CommandResult.ACCEPTED, ""

    def start_landing(self) -> tuple[CommandResult, str]:
        """MAV_CMD_DO_LAND_START: fly the mission from its DO_LAND_START item (else its first
        NAV_LAND, as PX4's mavlink_mission.cpp marks the landing sequence)."""
        items = self.mission_items
        start = next((it.seq for it in items if it.command == DO_LAND_START), None)
        if start is None:
            start = next((it.seq for it in items if it.command == NAV_LAND), None)
        if start is None:
            return CommandResult.DENIED, "Landing denied: the mission has no landing sequence"
        if not self.armed or self.landed:
            return CommandResult.DENIED, "Landing denied: not in the air"
        if not self._position_ok():
            return CommandResult.DENIED, "Landing denied: no valid position estimate"
        self.mission_current = start
        self._nav = None
        self._enter(FlightMode.AUTO_MISSION)
        self._intend(FlightMode.AUTO_MISSION)
        self._mission_takeoff = False
        self._load_item()
        return CommandResult.ACCEPTED, ""

    def offboard_setpoint(self, sp: OffboardSetpoint) -> None:
        """Store the latest setpoint (non-finite components dropped) and its arrival time."""
        if isinstance(sp, PositionSetpoint):
            pos = sp.position if sp.position and all(map(math.isfinite, sp.position)) else None
            vel = sp.velocity if sp.velocity and all(map(math.isfinite, sp.velocity)) else None
            yaw = sp.yaw if sp.yaw is not None and math.isfinite(sp.yaw) else None
            rate = (sp.yaw_rate if sp.yaw_rate is not None and math.isfinite(sp.yaw_rate)
                    else None)
            if pos is None and vel is None and yaw is None and rate is None:
                return
            sp = PositionSetpoint(sp.time_usec, pos, vel, yaw, rate)
        elif isinstance(sp, AttitudeSetpoint):
            euler = None
            if sp.quaternion is not None:
                try:
                    euler = quaternion_to_euler(sp.quaternion)
                except ValueError:
                    euler = None
            rates = (sp.body_rates if sp.body_rates is not None
                     and all(map(math.isfinite, sp.body_rates)) else None)
            if euler is None and rates is None:
                return
            self.offboard_att = (euler, rates, self.fc.thrust_from_normalised(sp.thrust))
        elif not isinstance(sp, ActuatorSetpoint):
            return
        if self.mode == FlightMode.OFFBOARD and \
                isinstance(self.offboard_sp, PositionSetpoint) != isinstance(sp, PositionSetpoint):
            self._kind_prev = -1  # re-initialise the reference on the next position step
        self.offboard_sp = sp
        now = self.now_us
        self._last_arrival_us = now
        if sp.time_usec > self.last_setpoint_stamp_usec:
            self.last_setpoint_stamp_usec = sp.time_usec

    # -- mode entry

    def _enter(self, mode: FlightMode) -> None:
        """Switch mode and set up its navigation from the current reference."""
        self.mode = mode
        self.phase = ""
        if self._kind_prev != FlightControl.POSITION and self.armed and not self.landed:
            self._reference_from_estimate()  # the reference was not being flown
        if mode in MODES_AS_HOLD or mode == FlightMode.AUTO_LOITER:
            self._hold_here()
        elif mode == FlightMode.AUTO_LAND:
            self.phase = "land"
            self._land_here()
        elif mode == FlightMode.AUTO_RTL:
            self.phase = "climb"
            self._rtl_climb()
        elif mode == FlightMode.OFFBOARD:
            self._kind_prev = -1

    def _hold_here(self) -> None:
        """Target = the braking point of the reference (the estimate when not flying)."""
        r = self.r
        if self.landed or not self.armed:
            self._reference_from_estimate()
        for i in range(3):
            v = r[R_V + i]
            a = self.lim[L_AXY] if i < 2 else (self.lim[L_ADN] if v > 0 else self.lim[L_AUP])
            self.tp[i] = r[R_P + i] + v * abs(v) / (2.0 * BRAKE * max(a, 0.1))
        self.tpsi = r[R_PSI]
        self.tmode = T_GOTO
        self.z_floor = math.nan

    def _land_here(self) -> None:
        r = self.r
        if self.landed or not self.armed:
            self._reference_from_estimate()
        self.tp[0], self.tp[1] = r[R_P], r[R_P + 1]
        self.tpsi = r[R_PSI]
        self.tmode = T_DESCEND

    def _rtl_climb(self) -> None:
        """Choose the destination and climb (never descend) to the return altitude."""
        r = self.r
        if self.landed or not self.armed:
            self._reference_from_estimate()
        p = self.est.position
        dest = self.rtl_target = rtl.destination(p, self.rally_points)
        alt = rtl.return_altitude(math.hypot(p[0] - dest[0], p[1] - dest[1]), dest[2] - p[2],
                                  self.rtl_alt, self.acc_rad, self.rtl_min_dist, self.rtl_cone)
        self.tp[0], self.tp[1] = r[R_P], r[R_P + 1]
        self.tp[2] = min(p[2], dest[2] - alt)
        self.tmode = T_GOTO
        self.z_floor = math.nan

    def _start_takeoff(self, altitude: float | None) -> None:
        alt = self.takeoff_alt if altitude is None else altitude
        self._reference_from_estimate()
        p = self.est.position
        self.tp[0], self.tp[1] = p[0], p[1]
        self.tp[2] = -alt
        self.tpsi = self.r[R_PSI]
        self.tmode = T_GOTO
        self.z_floor = math.nan
        self.phase = "takeoff"

    def _start_mission(self) -> None:
        if self.mission_current < 0 or self.mission_current >= len(self.mission_items):
            self.mission_current = 0
        self._mission_takeoff = False
        self._load_item()

    def _reference_from_estimate(self) -> None:
        """Restart the reference at the estimate (at rest when landed)."""
        r = self.r
        p, v = self.est.position, self.est.velocity
        still = self.landed or not self.armed
        for i in range(3):
            r[R_P + i] = p[i]
            r[R_V + i] = 0.0 if still else v[i]
            r[R_A + i] = 0.0
        r[R_PSI] = self.est.euler[2]

    # -- missions

    def _item_target(self, it: MissionItem) -> NavTarget:
        """The local target of a mission item (lat/lon 0 = here, as PX4 for takeoff/land)."""
        here = self.est.position
        pos: tuple[float, float, float] | None = None
        if it.command != NAV_RETURN_TO_LAUNCH:
            if it.frame in FRAME_LOCAL_NED:
                n, e, d = it.x * 1e-4, it.y * 1e-4, it.z
            else:
                proj = self.est.projection
                assert proj is not None and self.est.home is not None
                if it.x == 0 and it.y == 0:
                    n, e = here[0], here[1]
                else:
                    n, e, _ = proj.to_ned(it.x * 1e-7, it.y * 1e-7, self.est.home.altitude_m)
                if it.frame in FRAME_GLOBAL:
                    d = -(it.z - self.est.home.altitude_m)
                else:
                    d = -it.z
            pos = (n, e, d)
        radius = it.param2 if (it.command == NAV_WAYPOINT and it.param2 > 0) else self.acc_rad
        hold = it.param1 if it.command in (NAV_WAYPOINT, NAV_LOITER_TIME) else 0.0
        yaw = math.radians(it.param4) if math.isfinite(it.param4) else None
        return NavTarget(it.seq, it.command, pos, radius, max(0.0, hold), yaw)

    def _load_item(self) -> None:
        """Do the non-navigation items (each reported reached, as PX4's mission.cpp does), then
        fly to the current one (mission complete at the end)."""
        items = self.mission_items
        while 0 <= self.mission_current < len(items) and \
                items[self.mission_current].command not in NAV_COMMANDS:
            it = items[self.mission_current]
            if it.command == DO_CHANGE_SPEED:
                if math.isfinite(it.param2) and it.param2 > 0:
                    self.lim[L_VXY] = min(it.param2, self.p.get("MPC_XY_VEL_MAX"))
            elif it.command != DO_LAND_START:
                self.emit(StatusText(SEV_NOTICE, f"Mission item {it.seq}: command "
                                                 f"{it.command} not supported, skipped"))
            self.emit(MissionReached(it.seq))
            self.mission_current += 1
        if self.mission_current >= len(items):
            self._mission_done()
            return
        nav = self._item_target(items[self.mission_current])
        self._nav = nav
        self._reached_since_us = None
        if nav.yaw is not None:
            self.tpsi = nav.yaw
        if nav.command == NAV_RETURN_TO_LAUNCH:
            self.phase = "climb"
            self._rtl_climb()
            return
        if self.landed:
            self._reference_from_estimate()
            self.tpsi = self.r[R_PSI] if nav.yaw is None else nav.yaw
        assert nav.position is not None
        if nav.command == NAV_LAND:
            self.phase = "approach"
            self.tp[0], self.tp[1] = nav.position[0], nav.position[1]
            self.tp[2] = self.r[R_P + 2]
            self.tmode = T_GOTO
            return
        if self.landed and nav.command != NAV_TAKEOFF:
            # climb vertically first
            self._mission_takeoff = True
            self.phase = "takeoff"
            self.tp[0], self.tp[1] = self.r[R_P], self.r[R_P + 1]
            self.tp[2] = min(nav.position[2], -self.takeoff_alt)
            self.tmode = T_GOTO
            return
        if nav.command == NAV_TAKEOFF:
            self.tp[0], self.tp[1] = self.r[R_P], self.r[R_P + 1]
            self.tp[2] = nav.position[2]
            self.phase = "takeoff"
        else:
            self.tp[:] = nav.position
            self.phase = "waypoint"
        self.tmode = T_GOTO
        self.z_floor = math.nan

    def _mission_done(self) -> None:
        self._nav = None
        self.lim[L_VXY] = self.p.get("MPC_XY_VEL_MAX")  # DO_CHANGE_SPEED ends with it
        self.mission_current = len(self.mission_items) - 1 if self.mission_items else -1
        self.emit(StatusText(SEV_INFO, "Mission finished"))
        if self.landed or self.phase == "land":
            return
        self.mode = FlightMode.AUTO_LOITER
        self.phase = ""
        self.tmode = T_GOTO  # hold the last target

    def _mission_step(self) -> None:
        nav = self._nav
        if nav is None:
            return
        if self._mission_takeoff:
            if self._at(self.tp, 0.5, self.alt_rad):
                self._mission_takeoff = False
                self._load_item()
            return
        if nav.command == NAV_RETURN_TO_LAUNCH:
            self._rtl_step()
            if self.landed and self.phase == "landed":
                self._reached(nav)
            return
        if nav.command == NAV_LAND:
            if self.phase == "approach" and self._at(self.tp, nav.radius, 1e9):
                self.phase = "land"
                self.tmode = T_DESCEND
            if self.phase == "landed":
                self._reached(nav)
            return
        assert nav.position is not None
        if not self._at(self.tp, nav.radius, self.alt_rad):
            self._reached_since_us = None
            return
        if self._reached_since_us is None:
            self._reached_since_us = self.now_us
        if nav.command == NAV_LOITER_UNLIM:
            return
        if (self.now_us - self._reached_since_us) * 1e-6 >= nav.hold:
            self._reached(nav)

    def _reached(self, nav: NavTarget) -> None:
        self.emit(MissionReached(nav.seq))
        self.mission_current += 1
        self._load_item()

    def _at(self, target: np.ndarray, radius: float, alt_radius: float) -> bool:
        """The estimate is within `radius` (horizontal) and `alt_radius` of target."""
        p = self.est.position
        dn, de = target[0] - p[0], target[1] - p[1]
        return dn * dn + de * de <= radius * radius and abs(target[2] - p[2]) <= alt_radius

    # -- RTL

    def _rtl_step(self) -> None:
        if self.phase == "climb":
            if self.r[R_P + 2] <= self.tp[2] + 0.05 and self._at(self.tp, 1e9, self.alt_rad):
                self.phase = "return"
                self.tp[0], self.tp[1] = self.rtl_target[0], self.rtl_target[1]
        elif self.phase == "return":
            if self._at(self.tp, self.acc_rad, self.alt_rad) and \
                    math.hypot(self.r[R_V], self.r[R_V + 1]) < 0.2:
                descend_z = self.rtl_target[2] - self.rtl_descend_alt
                if self.tp[2] < descend_z - self.alt_rad:  # above RTL_DESCEND_ALT: go down
                    self.phase = "descend"
                    self.tp[2] = descend_z
                else:
                    self.phase = "land"
                    self.tmode = T_DESCEND
        elif self.phase == "descend":
            if self._at(self.tp, self.acc_rad, self.alt_rad):
                self.phase = "land"
                self.tmode = T_DESCEND

    # -- per step

    def update(self, now_us: int, dt: float) -> int:
        """Advance one control step; returns the FlightControl output kind and leaves the
        reference in fc.ref / fc.acc for POSITION."""
        self.now_us = now_us
        self._failure_detector()
        if self.armed and self.mode == FlightMode.OFFBOARD:
            self._offboard_loss()
        if not self.armed:
            self._land_detect(dt, FlightControl.OFF)
            self._kind_prev = FlightControl.OFF
            return FlightControl.OFF
        self._geofence_check()
        kind = self._navigate(dt)
        if kind == FlightControl.POSITION and not self.landed and not self.est.position_valid \
                and self.mode != FlightMode.AUTO_LAND:
            self.emit(StatusText(SEV_CRITICAL, "No position estimate (GPS lost): landing"))
            self._enter(FlightMode.AUTO_LAND)
        self._land_detect(dt, kind)
        self._auto_disarm()
        if not self.armed:
            kind = FlightControl.OFF
        self._kind_prev = kind
        return kind

    def _failure_detector(self) -> None:
        """PX4's attitude failure check and reaction (failure_detector.py)."""
        e = self.est.euler
        fd = self.attitude_failure
        if not fd.update(self.now_us, e[0], e[1], *self.fd):
            return
        what = fd.describe(e[0], e[1])
        if not self.armed:
            self.emit(StatusText(SEV_CRITICAL, f"Attitude failure ({what}): arming denied"))
            return
        just_up = not self.landed and (self.now_us - self.takeoff_us) * 1e-6 < \
            self.lockdown_after_takeoff
        if just_up:
            self.emit(StatusText(0, f"Critical failure detected ({what}): lockdown"))
            self.disarm(True, "lockdown")
        elif self.flight_termination:
            self.emit(StatusText(0, f"Critical failure detected ({what}): terminate flight"))
            self.disarm(True, "flight termination")
        else:
            self.emit(StatusText(0, f"Critical failure detected ({what}); flight termination "
                                    f"disabled (CBRK_FLIGHTTERM)"))

    def _wants_air(self) -> bool:
        """On the ground: does the mode want to take off?"""
        m = self.mode
        if m in MANUAL_MODES:
            return self._manual_active() and self.tmode == T_VELOCITY and self.tv[2] < -0.1
        if m == FlightMode.AUTO_TAKEOFF:
            return self.phase == "takeoff"
        if m == FlightMode.AUTO_MISSION:
            return self._nav is not None and self.phase in ("takeoff", "waypoint", "approach")
        if m == FlightMode.OFFBOARD:
            sp = self.offboard_sp
            if isinstance(sp, PositionSetpoint):
                if sp.position is not None:
                    return sp.position[2] < self.est.position[2] - LIFTOFF_HEIGHT
                return sp.velocity is not None and sp.velocity[2] < -0.1
            return sp is not None
        return False

    def _navigate(self, dt: float) -> int:
        m = self.mode
        if m == FlightMode.OFFBOARD:
            sp = self.offboard_sp
            if isinstance(sp, AttitudeSetpoint):
                return FlightControl.ATTITUDE
            if isinstance(sp, ActuatorSetpoint):
                return FlightControl.ACTUATORS
        manual_on = m in MANUAL_MODES and self._manual_active()
        if manual_on and self._manual_step(dt) and (not self.landed or self.sticks.z > 0.1):
            return FlightControl.ATTITUDE
        if m in MANUAL_MODES and not manual_on and self.tmode == T_VELOCITY:
            self._hold_here()  # input lost: hold
        if self.landed and not self._wants_air():
            return FlightControl.IDLE
        if self._kind_prev != FlightControl.POSITION:
            self._reference_from_estimate()
            if self._kind_prev == FlightControl.IDLE or self.landed:
                self.fc.reset()
            if m == FlightMode.OFFBOARD:
                self.tpsi = self.r[R_PSI]
        if m == FlightMode.AUTO_TAKEOFF:
            if self.phase == "takeoff" and self._at(self.tp, 1e9, 0.1) and \
                    abs(self.r[R_P + 2] - self.tp[2]) < 0.01:
                self.mode = FlightMode.AUTO_LOITER  # hold the take-off target
                self.phase = ""
                if self.mode_after_disarm == FlightMode.AUTO_TAKEOFF:
                    self._intend(FlightMode.AUTO_LOITER)  # PX4 Commander: takeoff done -> Hold
                self.emit(StatusText(SEV_INFO, "Takeoff complete"))
        elif m == FlightMode.AUTO_MISSION:
            self._mission_step()
        elif m == FlightMode.AUTO_RTL:
            self._rtl_step()
        elif m == FlightMode.OFFBOARD:
            self._offboard_position(dt)
        # vertical speed limits of the phase
        lim = self.lim
        vup, vdn, yawrate, axy = lim[L_VUP], lim[L_VDN], lim[L_YAWRATE], lim[L_AXY]
        if m == FlightMode.OFFBOARD:
            if self._yaw_rate_sp is not None:
                lim[L_YAWRATE] = abs(self._yaw_rate_sp)  # the companion's rate, not the slew's
            if self.tmode in (T_VELOCITY, T_TRACK):
                # PX4 flies offboard velocity setpoints with its velocity loop, bounded by the
                # tilt limit, not by MPC_ACC_HOR (which shapes its auto trajectories)
                lim[L_AXY] = max(axy, self.acc_tilt)
        if self.phase == "takeoff":
            lim[L_VUP] = min(vup, self.takeoff_speed)
        descending = self.tmode == T_DESCEND
        if descending:
            height = -self.est.position[2]
            self.tv[2] = self.land_speed if height < self.land_alt2 else vdn
            self.z_floor = self.est.position[2] + LAND_LEAD
        elif self.mode != FlightMode.OFFBOARD:
            self.z_floor = math.nan
        traj_step(self.r, self.tmode, self.tp, self.tv, self.tpsi, lim, dt, self.z_floor,
                  self.fc.ref, self.fc.acc)
        lim[L_VUP], lim[L_VDN], lim[L_YAWRATE], lim[L_AXY] = vup, vdn, yawrate, axy
        return FlightControl.POSITION

    # -- offboard

    def _offboard_position(self, dt: float) -> None:
        """The offboard position/velocity setpoint as PX4 v1.15 flies it (mc_pos_control
        PositionControl.cpp): a yaw angle is the yaw setpoint; a yaw rate without one turns
        the yaw reference at that rate (PX4 holds the current yaw and feeds the rate forward),
        limited to MC_YAWRATE_MAX; position + velocity: the velocity is a feedforward on the
        position loop, with the velocity limits (`traj_step`, T_TRACK)."""
        sp = self.offboard_sp
        self._yaw_rate_sp = None
        if not isinstance(sp, PositionSetpoint):
            return
        if sp.yaw is not None:
            self.tpsi = sp.yaw
        elif sp.yaw_rate is not None:
            lim = self.yawrate_max
            rate = max(-lim, min(lim, sp.yaw_rate))
            self._yaw_rate_sp = rate
            psi = self.r[R_PSI] + rate * dt
            self.tpsi = math.pi - (math.pi - psi) % (2.0 * math.pi)
        if sp.position is not None and sp.velocity is not None:
            self.tmode = T_TRACK
            self.tp[:] = sp.position
            self.tv[:] = sp.velocity
            if sp.yaw is not None:
                self.r[R_PSI] = sp.yaw
        elif sp.position is not None:
            self.tmode = T_GOTO
            self.tp[:] = sp.position
        elif sp.velocity is not None:
            self.tmode = T_VELOCITY
            self.tv[:] = sp.velocity
        # on the ground, never push the reference into it
        self.z_floor = self.ground_z + 0.05 if self.landed else math.nan

    def _offboard_loss(self) -> None:
        last = self._last_arrival_us if self.offboard_sp is not None else None
        if last is not None and (self.now_us - last) * 1e-6 <= self.of_loss_t:
            return
        act = self.obl_action if 0 <= self.obl_action < len(OBL_NAMES) else OBL_LAND
        lost = (self.now_us - last) * 1e-6 if last is not None else math.inf
        self.emit(StatusText(SEV_CRITICAL if act >= OBL_TERMINATE else SEV_WARNING,
                             f"Offboard setpoints lost ({lost:.1f} s > COM_OF_LOSS_T "
                             f"{self.of_loss_t:g} s): {OBL_NAMES[act]}"))
        self._kind_prev = -1 if not isinstance(self.offboard_sp, PositionSetpoint) \
            else self._kind_prev
        if act in (OBL_TERMINATE, OBL_DISARM):
            self.disarm(True, "offboard loss: " + OBL_NAMES[act].lower())
            self.mode = FlightMode.AUTO_LOITER
        elif act == OBL_RETURN and self.est.home is not None:
            self._enter_after_offboard(FlightMode.AUTO_RTL)
        elif act == OBL_LAND:
            self._enter_after_offboard(FlightMode.AUTO_LAND)
        else:
            self._enter_after_offboard(FlightMode.AUTO_LOITER)

    def _enter_after_offboard(self, mode: FlightMode) -> None:
        if not isinstance(self.offboard_sp, PositionSetpoint):
            self._reference_from_estimate()  # the reference was not driven
        self._enter(mode)

    # -- land detector and auto-disarm

    def _land_detect(self, dt: float, kind: int) -> None:
        v = self.est.velocity
        vz, vh = abs(v[2]), math.hypot(v[0], v[1])
        z = self.est.position[2]
        if not self.armed:
            if not self.landed:
                quiet = vz < LAND_VZ_MAX and vh < LAND_VXY_MAX
                self._land_timer = self._land_timer + dt if quiet else 0.0
                if self._land_timer >= 0.5:
                    self._set_landed(True, z)
            return
        if self.landed:
            if kind in (FlightControl.POSITION, FlightControl.ATTITUDE, FlightControl.ACTUATORS) \
                    and (z < self.ground_z - LIFTOFF_HEIGHT or v[2] < -LAND_VZ_MAX):
                self._set_landed(False, z)
            return
        thrust = self.fc.commanded_thrust
        low = thrust < LAND_THRUST_FRACTION * self.hover_thrust
        if not self.est.position_valid:
            vh = 0.0  # dead-reckoned horizontal velocity says nothing about ground contact
        quiet = vz < LAND_VZ_MAX and vh < LAND_VXY_MAX and low
        self._land_timer = self._land_timer + dt if quiet else 0.0
        if self._land_timer >= LAND_TRIGGER_TIME:
            self._set_landed(True, z)

    def _set_landed(self, landed: bool, z: float) -> None:
        self.landed = landed
        self._land_timer = 0.0
        if landed:
            self.ground_z = z
            self.landed_since_us = self.now_us
            if self.armed:
                self.emit(StatusText(SEV_INFO, "Landing detected"))
            if self.phase in ("land", "approach"):
                self.phase = "landed"
            if self.mode == FlightMode.AUTO_MISSION and self._nav is not None:
                self._mission_step()
        else:
            self.has_flown = True
            self.takeoff_us = self.now_us
            self.emit(StatusText(SEV_INFO, "Takeoff detected"))

    def _auto_disarm(self) -> None:
        if not (self.armed and self.landed):
            return
        now = self.now_us
        if self.has_flown:
            t = self.disarm_land
            if t > 0 and (now - self.landed_since_us) * 1e-6 >= t:
                self.disarm(False, "auto-disarm after landing")
        else:
            t = self.disarm_preflight
            if t > 0 and not self._wants_air() and (now - self.armed_since_us) * 1e-6 >= t:
                self.disarm(False, f"no takeoff within COM_DISARM_PRFLT {t:g} s")

    def landed_state(self) -> LandedState:
        """MAV_LANDED_STATE of now."""
        if self.landed:
            return LandedState.ON_GROUND
        if self.mode == FlightMode.AUTO_TAKEOFF or self.phase == "takeoff":
            return LandedState.TAKEOFF
        if self.tmode == T_DESCEND and self.phase in ("land", "landed"):
            return LandedState.LANDING
        return LandedState.IN_AIR
