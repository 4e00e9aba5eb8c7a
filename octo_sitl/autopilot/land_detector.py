"""The land detector and auto-disarm (PX4 v1.15 src/modules/land_detector/
MulticopterLandDetector.cpp, commander auto-disarm with COM_DISARM_LAND / COM_DISARM_PRFLT) on
the commander's state: landed after LNDMC_TRIG_TIME s quiet (|vz| < LAND_VZ_MAX, horizontal
speed < LAND_VXY_MAX, thrust below LAND_THRUST_FRACTION of hover); lifted off LIFTOFF_HEIGHT m
above the landing point or climbing.

In the climb-rate controlled modes (every mode flown by the position layer) PX4 finds ground
contact only while a descent is commanded: MulticopterLandDetector::_get_ground_contact_state
requires the trajectory setpoint's vz >= 1.1 LNDMC_Z_VEL_MAX (`_in_descend`) until its
maybe-landed stage (LNDMC_TRIG_TIME / 3 for ground contact, as much again for maybe-landed).
So a vehicle on the ground in Hold, or under an offboard position setpoint (velocity NaN),
stays armed, and a Land or an offboard descent into the ground lands."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from octo_sitl.autopilot.flight_control import FlightControl
from octo_sitl.autopilot.interface import FlightMode, LandedState, PositionSetpoint, StatusText
from octo_sitl.autopilot.navigation.base import SEV_INFO
from octo_sitl.autopilot.navigation.trajectory import R_V, T_DESCEND

if TYPE_CHECKING:
    from octo_sitl.autopilot.commander import Commander

# Land detector (PX4 land_detector analogues)
LAND_TRIGGER_TIME = 1.0  # s (LNDMC_TRIG_TIME)
LAND_VZ_MAX = 0.25  # m/s
LAND_VXY_MAX = 0.5  # m/s
LAND_THRUST_FRACTION = 0.8  # of hover thrust
LIFTOFF_HEIGHT = 0.25  # m above the landing point
IN_DESCEND_VZ = 1.1 * LAND_VZ_MAX  # m/s down: a commanded descent (PX4 `_in_descend`)
MAYBE_LANDED_TIME = 2.0 * LAND_TRIGGER_TIME / 3.0  # s: ground contact + maybe-landed stages


def update(c: Commander, dt: float, kind: int) -> None:
    """One step of the land detector (dt s; kind: the FlightControl output flown)."""
    v = c.est.velocity
    vz, vh = abs(v[2]), math.hypot(v[0], v[1])
    z = c.est.position[2]
    if not c.armed:
        if not c.landed:
            quiet = vz < LAND_VZ_MAX and vh < LAND_VXY_MAX
            c.land_timer = c.land_timer + dt if quiet else 0.0
            if c.land_timer >= 0.5:
                set_landed(c, True, z)
        return
    if c.landed:
        if kind in (FlightControl.POSITION, FlightControl.ATTITUDE, FlightControl.ACTUATORS) \
                and (z < c.ground_z - LIFTOFF_HEIGHT or v[2] < -LAND_VZ_MAX):
            set_landed(c, False, z)
        return
    thrust = c.fc.commanded_thrust
    low = thrust < LAND_THRUST_FRACTION * c.hover_thrust
    if not c.est.position_valid:
        vh = 0.0  # dead-reckoned horizontal velocity says nothing about ground contact
    quiet = vz < LAND_VZ_MAX and vh < LAND_VXY_MAX and low
    if kind == FlightControl.POSITION and c.land_timer < MAYBE_LANDED_TIME:
        quiet = quiet and descent_commanded(c)
    c.land_timer = c.land_timer + dt if quiet else 0.0
    if c.land_timer >= LAND_TRIGGER_TIME:
        set_landed(c, True, z)


def descent_commanded(c: Commander) -> bool:
    """Does the setpoint flown command a descent (PX4's trajectory_setpoint vz, m/s down)?
    OFFBOARD: the companion's velocity setpoint (a position-only one has none: PX4 gets NaN);
    the other modes: the reference velocity (PX4's flight task trajectory)."""
    if c.mode == FlightMode.OFFBOARD:
        sp = c.offboard_sp
        return isinstance(sp, PositionSetpoint) and sp.velocity is not None \
            and sp.velocity[2] >= IN_DESCEND_VZ
    return c.r[R_V + 2] >= IN_DESCEND_VZ


def set_landed(c: Commander, landed: bool, z: float) -> None:
    """Landed (at height z, NED m) or lifted off: the events and the modes' reactions."""
    c.landed = landed
    c.land_timer = 0.0
    if landed:
        c.ground_z = z
        c.landed_since_us = c.now_us
        if c.armed:
            c.emit(StatusText(SEV_INFO, "Landing detected"))
        if c.phase in ("land", "approach"):
            c.phase = "landed"
        if c.mode == FlightMode.AUTO_MISSION and c.mission_mode.nav is not None:
            c.mission_mode.step(c, 0.0)
    else:
        c.has_flown = True
        c.takeoff_us = c.now_us
        c.emit(StatusText(SEV_INFO, "Takeoff detected"))


def auto_disarm(c: Commander) -> None:
    """COM_DISARM_LAND s after a landing, COM_DISARM_PRFLT s after arming without a take-off."""
    if not (c.armed and c.landed):
        return
    now = c.now_us
    if c.has_flown:
        t = c.disarm_land
        if t > 0 and (now - c.landed_since_us) * 1e-6 >= t:
            c.disarm(False, "auto-disarm after landing")
    else:
        t = c.disarm_preflight
        if t > 0 and not c.wants_air() and (now - c.armed_since_us) * 1e-6 >= t:
            c.disarm(False, f"no takeoff within COM_DISARM_PRFLT {t:g} s")


def landed_state(c: Commander) -> LandedState:
    """MAV_LANDED_STATE of now."""
    if c.landed:
        return LandedState.ON_GROUND
    if c.mode == FlightMode.AUTO_TAKEOFF or c.phase == "takeoff":
        return LandedState.TAKEOFF
    if c.tmode == T_DESCEND and c.phase in ("land", "landed"):
        return LandedState.LANDING
    return LandedState.IN_AIR
