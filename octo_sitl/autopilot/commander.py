"""The fake autopilot's commander, as PX4 v1.15's (src/modules/commander): arming, mode switching
and failsafes. No MAVLink, no control law: it decides *what* to fly each step; how each mode
flies is its navigation module's (`navigation/`: takeoff, loiter (Hold, reposition), land,
rtl, mission, offboard, manual_flight, on one `NavigationMode` interface; the references
`navigation/trajectory.py`).

Arming (pre-arm checks; MAV_CMD_COMPONENT_ARM_DISARM param2 21196 = force bypasses them all):
healthy gyro, accelerometer, magnetometer and barometer, a good 3D GPS fix (unless
SYS_HAS_GPS 0), a valid position estimate (GPS or external vision), home set, landed,
and a mode that can arm (not Land or Return; Offboard only with a setpoint stream; Mission
only with a feasible mission, `feasibility.py`). Disarming in the air needs force.
Auto-disarm and the land detector: `land_detector.py`. Failsafes: `failsafe.py`. Spool-up
and the take-off ramp (COM_SPOOLUP_TIME, MPC_TKO_RAMP_T): `takeoff_ramp.py`.

Modes (PX4 custom_mode values, `FlightMode`): AUTO.TAKEOFF, AUTO.LOITER, AUTO.LAND, AUTO.RTL,
AUTO.MISSION; OFFBOARD (entering needs the latest setpoint younger than COM_OF_LOSS_T, sim
time, as PX4 v1.15.4 offboardCheck.cpp; attitude and actuator setpoints bypass the
references); MANUAL, STABILIZED, ALTCTL, POSCTL from manual control input (armed, a switch to
one without fresh input, COM_RC_LOSS_T, is refused; input lost in flight: NAV_RCL_ACT,
`failsafe.py`; until then they hold the position). A DO_REPOSITION to a point outside the
geofence is not flown (Hold here, as PX4's navigator). Low battery only warns (PX4's
COM_LOW_BAT_ACT default).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from octo_sitl.autopilot import (
    air_commands,
    commander_params,
    failsafe,
    geofence,
    land_detector,
    manual,
    plan_commands,
    prearm,
    takeoff_ramp,
)
from octo_sitl.autopilot.estimator import Estimator
from octo_sitl.autopilot.failure_detector import AttitudeFailure
from octo_sitl.autopilot.flight_control import FlightControl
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
from octo_sitl.autopilot.land_detector import LIFTOFF_HEIGHT
from octo_sitl.autopilot.navigation.base import (  # noqa: F401 (SEV_WARNING: re-exported)
    SEV_CRITICAL,
    SEV_INFO,
    SEV_WARNING,
    fly_reference,
    reference_from_estimate,
)
from octo_sitl.autopilot.navigation.follow_target import FollowTarget, TargetFix
from octo_sitl.autopilot.navigation.land import Land
from octo_sitl.autopilot.navigation.loiter import Loiter
from octo_sitl.autopilot.navigation.manual_flight import ManualFlight
from octo_sitl.autopilot.navigation.mission import (
    Mission,
    infeasible,
)
from octo_sitl.autopilot.navigation.offboard import Offboard, clean_setpoint
from octo_sitl.autopilot.navigation.orbit import Orbit, OrbitStatus
from octo_sitl.autopilot.navigation.rtl import Rtl
from octo_sitl.autopilot.navigation.takeoff import Takeoff
from octo_sitl.autopilot.navigation.trajectory import (
    L_VXY,
    N_L,
    N_R,
    R_PSI,
    T_GOTO,
    T_VELOCITY,
)
from octo_sitl.autopilot.prearm import MANUAL_MODES, NOT_ARMABLE

MODES_AS_HOLD = (FlightMode.MANUAL, FlightMode.ALTCTL, FlightMode.POSCTL, FlightMode.STABILIZED,
                 FlightMode.AUTO_READY)
POSITION_MODES = (FlightMode.AUTO_TAKEOFF, FlightMode.AUTO_LOITER, FlightMode.AUTO_MISSION,
                  FlightMode.AUTO_RTL, FlightMode.AUTO_LAND, FlightMode.ORBIT,
                  FlightMode.AUTO_FOLLOW_TARGET, *MODES_AS_HOLD)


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
        self.land_timer = 0.0
        self._kind_prev = FlightControl.OFF
        self.now_us = 0
        self.phase = ""  # sub-state of the mode (takeoff/climb/return/land/...)
        self.mission_items: list[MissionItem] = []
        self.mission_current = -1
        # the navigation modes (navigation/), each on the NavigationMode interface
        self._takeoff = Takeoff()
        self._loiter = Loiter()
        self._land = Land()
        self._rtl = Rtl()
        self.mission_mode = Mission()
        self._offboard = Offboard()
        self._manual = ManualFlight()
        self._orbit = Orbit()
        self.follow = FollowTarget()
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
        self.ramp_start_us: int | None = None  # the take-off ramp's start (takeoff_ramp.py)
        self.climb_limit = math.inf  # m/s, the take-off ramp's climb-rate limit
        self.manual_lost_at_arming = True  # no manual input at arming: no RC-loss failsafe

    # -- parameters

    def refresh_params(self) -> None:
        """Read the limits from the parameters (after any change)."""
        commander_params.read(self)

    # -- checks

    def prearm_failure(self) -> str:
        """Why arming would be denied now ("" when armable; `prearm.py`)."""
        return prearm.prearm_failure(self)

    def mission_infeasible(self) -> str:
        """PX4's feasibility verdict on the stored mission ("" when it may start)."""
        return infeasible(self)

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
            if why:  # PX4 v1.15.4 answers a failed pre-arm check so (measured)
                return CommandResult.TEMPORARILY_REJECTED, f"Arming denied: {why}"
        self.armed = True
        self.has_flown = False
        self.armed_since_us = self.now_us
        self.ramp_start_us = None
        self.manual_lost_at_arming = not self.sticks.fresh(self.now_us, self.rc_loss_t)
        self.fc.reset()
        self.emit(StatusText(SEV_INFO, "Armed" + (" (forced)" if force else "")))
        if self.mode == FlightMode.AUTO_TAKEOFF:
            self._takeoff.on_activation(self)
        elif self.mode == FlightMode.AUTO_MISSION:
            self.mission_mode.on_activation(self)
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
        if mode not in NOT_ARMABLE:
            self.mode_after_disarm = mode

    def set_mode(self, custom_mode: int) -> tuple[CommandResult, str]:
        try:
            mode = FlightMode(int(custom_mode))
        except ValueError:
            return CommandResult.UNSUPPORTED, f"Mode {custom_mode} not supported"
        if mode == self.mode and mode != FlightMode.AUTO_MISSION:
            return CommandResult.ACCEPTED, ""
        if mode in MANUAL_MODES and self.armed and not self._sticks_valid():
            # PX4 v1.15 UserModeIntention::change: armed, a mode that cannot run is refused
            # (rcAndDataLinkCheck.cpp: "No manual control input"); disarmed it is taken
            return CommandResult.TEMPORARILY_REJECTED, \
                f"Mode {mode.name} denied: no manual control input"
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
                self.mission_mode.on_activation(self)
            return CommandResult.ACCEPTED, ""
        if mode == FlightMode.AUTO_TAKEOFF:
            self.takeoff_altitude = None
            self._enter(mode)
            self._intend(mode)
            if self.armed:
                self._takeoff.on_activation(self)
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
            self._takeoff.on_activation(self)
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
        """See `plan_commands.py`."""
        return plan_commands.set_mission(self, items)

    def set_current_mission_item(self, seq: int) -> tuple[CommandResult, str]:
        """See `plan_commands.py`."""
        return plan_commands.set_current_mission_item(self, seq)

    def start_mission(self) -> tuple[CommandResult, str]:
        """See `plan_commands.py`."""
        return plan_commands.start_mission(self)

    def set_geofence(self, items: list[MissionItem]) -> tuple[CommandResult, str]:
        """See `plan_commands.py`."""
        return plan_commands.set_geofence(self, items)

    def set_rally(self, items: list[MissionItem]) -> tuple[CommandResult, str]:
        """See `plan_commands.py`."""
        return plan_commands.set_rally(self, items)

    def manual_control(self, x: float, y: float, z: float, r: float) -> None:
        """Manual sticks (x, y, r in [-1, 1], z throttle in [0, 1]); non-finite ignored."""
        if not all(map(math.isfinite, (x, y, z, r))):
            return
        since = self.sticks.since_us if self._sticks_fresh() else self.now_us
        self.sticks = manual.Sticks(max(-1.0, min(1.0, x)), max(-1.0, min(1.0, y)),
                                    max(0.0, min(1.0, z)), max(-1.0, min(1.0, r)), self.now_us,
                                    since)

    def _sticks_fresh(self) -> bool:
        return self.sticks.fresh(self.now_us, self.rc_loss_t)

    def _sticks_valid(self) -> bool:
        """Fresh, and seen by one of PX4's 10 Hz health checks (`manual.seen_by_checks`): an
        input sent together with the mode switch, as MAVSDK's manual_control example does, is
        refused by PX4 v1.15.4 unless a check falls between them (Commander.cpp)."""
        return self._sticks_fresh() and manual.seen_by_checks(self.sticks.since_us, self.now_us)

    def _manual_active(self) -> bool:
        return self.mode in MANUAL_MODES and self._sticks_fresh()

    @property
    def attitude_setpoint(self) -> tuple | None:
        """(euler | None, rates | None, thrust N) the attitude layer flies now."""
        return self.manual_att if self.mode in MANUAL_MODES else self.offboard_att

    def reposition(self, lat: float | None, lon: float | None, alt: float | None,
                   yaw: float | None, speed: float | None = None) -> tuple[CommandResult, str]:
        """DO_REPOSITION (`air_commands.py`)."""
        return air_commands.reposition(self, lat, lon, alt, yaw, speed)

    def orbit(self, radius: float, velocity: float, yaw_behaviour: float, lat: float,
              lon: float, alt: float | None) -> tuple[CommandResult, str]:
        """MAV_CMD_DO_ORBIT (`air_commands.py`)."""
        return air_commands.orbit(self, radius, velocity, yaw_behaviour, lat, lon, alt)

    @property
    def orbit_status(self) -> OrbitStatus | None:
        """The orbit being flown (None: not in ORBIT)."""
        return self._orbit.status() if self.mode == FlightMode.ORBIT else None

    def follow_target_fix(self, position: tuple[float, float, float],
                          velocity: tuple[float, float, float] | None) -> None:
        """A FOLLOW_TARGET fix: position NED m from home, velocity NED m/s (None: none)."""
        self.follow.fix(self, TargetFix(position, velocity, self.now_us))

    def start_landing(self) -> tuple[CommandResult, str]:
        """MAV_CMD_DO_LAND_START (`air_commands.py`)."""
        return air_commands.start_landing(self)


    def offboard_setpoint(self, sp: OffboardSetpoint) -> None:
        """Store the latest setpoint (non-finite components dropped) and its arrival time."""
        sp, att = clean_setpoint(sp, self.fc)
        if sp is None:
            return
        if att is not None:
            self.offboard_att = att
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
        self.lim[L_VXY] = self.p.get("MPC_XY_VEL_MAX")  # the auto modes set their cruise
        if self._kind_prev != FlightControl.POSITION and self.armed and not self.landed:
            reference_from_estimate(self)  # the reference was not being flown
        if mode in MODES_AS_HOLD or mode == FlightMode.AUTO_LOITER:
            self._loiter.on_activation(self)
        elif mode == FlightMode.AUTO_LAND:
            self._land.on_activation(self)
        elif mode == FlightMode.AUTO_RTL:
            self._rtl.on_activation(self)
        elif mode == FlightMode.ORBIT:
            self._orbit.on_activation(self)
        elif mode == FlightMode.AUTO_FOLLOW_TARGET:
            self.follow.on_activation(self)
        elif mode == FlightMode.OFFBOARD:
            self._kind_prev = -1

    # -- per step

    def update(self, now_us: int, dt: float) -> int:
        """Advance one control step; returns the FlightControl output kind and leaves the
        reference in fc.ref / fc.acc for POSITION."""
        self.now_us = now_us
        failsafe.attitude_failure(self)
        if self.armed and self.mode == FlightMode.OFFBOARD:
            failsafe.offboard_loss(self)
        if not self.armed:
            land_detector.update(self, dt, FlightControl.OFF)
            self._kind_prev = FlightControl.OFF
            return FlightControl.OFF
        failsafe.geofence_breach(self)
        failsafe.manual_loss(self, failsafe.rc_loss_applies(self))
        kind = self._navigate(dt)
        if kind == FlightControl.POSITION:
            failsafe.position_loss(self)
        land_detector.update(self, dt, kind)
        land_detector.auto_disarm(self)
        if not self.armed:
            kind = FlightControl.OFF
        self._kind_prev = kind
        return kind

    def wants_air(self) -> bool:
        """On the ground: does the mode want to take off?"""
        m = self.mode
        if m in MANUAL_MODES:
            return self._manual_active() and self.tmode == T_VELOCITY and self.tv[2] < -0.1
        if m == FlightMode.AUTO_TAKEOFF:
            return self.phase == "takeoff"
        if m == FlightMode.AUTO_MISSION:
            return self.mission_mode.nav is not None and \
                self.phase in ("takeoff", "waypoint", "approach")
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
        if manual_on and self._manual.step(self, dt) and (not self.landed or self.sticks.z > 0.1):
            return FlightControl.ATTITUDE
        if m in MANUAL_MODES and not manual_on and self.tmode == T_VELOCITY:
            self._loiter.on_activation(self)  # input lost: hold
        if self.landed and not self.wants_air():
            takeoff_ramp.reset(self)
            return FlightControl.IDLE
        climb = takeoff_ramp.climb_limit(self)
        if climb is None:
            return FlightControl.IDLE  # spooling up, or the take-off ramp still presses down
        self.climb_limit = climb
        if self._kind_prev != FlightControl.POSITION:
            reference_from_estimate(self)
            if self._kind_prev == FlightControl.IDLE or self.landed:
                self.fc.reset()
            if m == FlightMode.OFFBOARD:
                self.tpsi = self.r[R_PSI]
        if m == FlightMode.AUTO_TAKEOFF:
            if self._takeoff.step(self, dt):
                self.mode = FlightMode.AUTO_LOITER  # hold the take-off target
                self.phase = ""
                if self.mode_after_disarm == FlightMode.AUTO_TAKEOFF:
                    self._intend(FlightMode.AUTO_LOITER)  # PX4 Commander: takeoff done -> Hold
                self.emit(StatusText(SEV_INFO, "Takeoff complete"))
        elif m == FlightMode.AUTO_MISSION:
            self.mission_mode.step(self, dt)
        elif m == FlightMode.AUTO_RTL:
            self._rtl.step(self, dt)
        elif m == FlightMode.ORBIT:
            self._orbit.step(self, dt)
        elif m == FlightMode.AUTO_FOLLOW_TARGET:
            self.follow.step(self, dt)
        elif m == FlightMode.OFFBOARD:
            self._offboard.step(self, dt)
        fly_reference(self, dt, m == FlightMode.OFFBOARD)
        return FlightControl.POSITION

    def landed_state(self) -> LandedState:
        """MAV_LANDED_STATE of now."""
        return land_detector.landed_state(self)
