"""PX4 v1.15 rules of the fake autopilot's commander against the real plant over TCP:
return-to-launch geometry (src/modules/navigator/rtl.cpp), the attitude failure detector
(src/modules/commander/failure_detector/FailureDetector.cpp) and the plant's crash reports.
Waits are bounded in sim time; nothing sleeps.
"""

from __future__ import annotations

import math

from test_autopilot_core import Flight, local_item, plant  # noqa: F401 - fixture

from octo_sitl.autopilot.interface import (
    AttitudeSetpoint,
    CommandResult,
    FlightMode,
    PositionSetpoint,
)
from octo_sitl.autopilot.rtl import destination, return_altitude


def test_return_altitude_rules_as_px4_rtl_cpp():
    """calculate_return_alt_from_cone_half_angle with small values (RTL_RETURN_ALT 15,
    NAV_ACC_RAD 1, RTL_MIN_DIST 10, RTL_CONE_ANG 45) and PX4's parameter defaults (60, 10, 10,
    45; a multicopter's rc.mc_defaults sets RTL_RETURN_ALT 30, NAV_ACC_RAD 2)."""
    assert return_altitude(0.5, 3.0, 15.0, 1.0, 10.0, 45.0) == 3.0  # near: never descends
    assert return_altitude(0.5, 0.2, 15.0, 1.0, 10.0, 45.0) == 1.0  # 2 x distance
    assert math.isclose(return_altitude(6.0, 2.0, 15.0, 1.0, 10.0, 45.0), 6.0)  # the cone
    assert return_altitude(12.0, 2.0, 15.0, 1.0, 10.0, 45.0) == 15.0  # beyond RTL_MIN_DIST
    assert return_altitude(12.0, 20.0, 15.0, 1.0, 10.0, 45.0) == 20.0
    assert return_altitude(6.0, 2.0, 15.0, 1.0, 10.0, 0.0) == 15.0  # no cone
    # PX4's defaults, 10 m from home: 10 m, not 60 m
    assert math.isclose(return_altitude(10.0, 3.0, 60.0, 10.0, 10.0, 45.0), 20.0)
    assert math.isclose(return_altitude(10.0, 3.0, 60.0, 1.0, 10.0, 45.0), 10.0)
    assert destination((9.0, 0.0, -3.0), [(10.0, 1.0, 0.0)]) == (10.0, 1.0, 0.0)
    assert destination((1.0, 0.0, -3.0), [(10.0, 1.0, 0.0)]) == (0.0, 0.0, 0.0)


def test_rtl_climbs_to_the_cone_then_descends_and_lands(plant):  # noqa: F811
    """~6 m from home at 2 m: the cone gives ~6 m (not RTL_RETURN_ALT 15), then down to
    RTL_DESCEND_ALT (3 m here) over home and land. The waypoint's acceptance radius is 0.5 m
    (param2; NAV_ACC_RAD's 2 m would stop the vehicle ~4 m out)."""
    with Flight(plant, RTL_DESCEND_ALT=3.0) as f:
        f.take_off(2.0)
        f.core.set_mission([local_item(0, f, 6.0, 0.0, 2.0, param2=0.5)])
        assert f.core.start_mission()[0] == CommandResult.ACCEPTED
        assert f.run(20.0, lambda: f.reached() == [0])
        assert f.run(3.0, lambda: f.core.status().mode == FlightMode.AUTO_LOITER)
        f.max_truth_alt = -math.inf
        est = f.core.estimator.position
        cone = math.hypot(est[0], est[1])  # / tan(45 deg): the return altitude, m
        assert 4.5 < cone < 7.5
        assert f.core.return_to_launch() == (CommandResult.ACCEPTED, "")
        phases = []

        def track() -> bool:
            ph = f.core.commander.phase
            if not phases or phases[-1] != ph:
                phases.append(ph)
            return not f.core.armed
        assert f.run(60.0, track)
        p = f.truth()[0]
        assert abs(f.max_truth_alt - cone) < 0.4, (f.max_truth_alt, cone)
        assert phases[:4] == ["climb", "return", "descend", "land"], phases
        assert math.hypot(p[0], p[1]) < 1.0 and not f.crashed()


def test_rtl_near_home_does_not_climb(plant):  # noqa: F811
    with Flight(plant) as f:
        f.take_off(3.0)
        f.max_truth_alt = -math.inf
        assert f.core.return_to_launch() == (CommandResult.ACCEPTED, "")
        assert f.run(30.0, lambda: not f.core.armed)
        assert f.max_truth_alt < 3.3 and not f.crashed()


def test_every_crash_is_reported_and_the_vehicle_flies_again(plant):  # noqa: F811
    """A forced disarm at 2.5 m hits the ground at ~7 m/s: a crash event each time, and the
    vehicle takes off again in between (the plant simulates on after a crash)."""
    with Flight(plant) as f:
        for k in (1, 2):
            f.take_off(2.5)
            before = plant.events.count("crash")
            assert f.core.disarm(True) == (CommandResult.ACCEPTED, "")
            assert f.run(5.0, lambda b=before: plant.events.count("crash") > b), k
            assert f.run(20.0, lambda: f.core.status().landed_state == 1)  # estimate settles
        crashes = [text for kind, text, _ in plant.events.records if kind == "crash"]
        assert len(crashes) >= 2 and all("hit the ground at" in c for c in crashes[-2:])
        assert "can take off again" in crashes[-1]


def test_attitude_failure_detected_as_fd_fail_r(plant):  # noqa: F811
    """An offboard roll-rate command that rolls the vehicle over: FD_FAIL_R (60 deg) for
    FD_FAIL_R_TTRI (0.3 s) -> 'Critical failure detected'; later than COM_LKDOWN_TKO after
    take-off and with the flight-termination breaker disengaged (CBRK_FLIGHTTERM 0) PX4
    terminates (motors off); arming is denied while the failure lasts."""
    with Flight(plant, COM_OF_LOSS_T=5.0, CBRK_FLIGHTTERM=0) as f:
        f.take_off(3.0)
        roll = (3.0, 0.0, 0.0)  # rad/s
        f.setpoint = lambda t: AttitudeSetpoint(int(t * 1e6), None, roll, 0.5)
        f.core.offboard_setpoint(f.setpoint(f.t))
        assert f.core.set_mode(int(FlightMode.OFFBOARD))[0] == CommandResult.ACCEPTED
        assert f.run(5.0, lambda: any("Critical failure detected" in t for t in f.texts()))
        text = next(t for t in f.texts() if "Critical failure detected" in t)
        assert "roll" in text or "pitch" in text
        assert "terminate flight" in text and not f.core.armed
        f.setpoint = None
        f.run(5.0)
        e = f.core.estimator.euler
        if abs(e[0]) > math.radians(60) or abs(e[1]) > math.radians(60):  # lies on its side
            assert f.core.arm()[0] == CommandResult.TEMPORARILY_REJECTED
            assert "attitude failure" in f.core.status().prearm_failure


def test_manual_modes_need_manual_input_and_fail_safe_without_it(plant):  # noqa: F811
    """PX4 v1.15 commander: armed, a switch to POSCTL without manual input is refused
    (UserModeIntention::change, HealthAndArmingChecks/checks/rcAndDataLinkCheck.cpp "No
    manual control input"; disarmed it is taken and arming is denied: test_px4_compare.py on
    real PX4 v1.15.4); new input counts from the next of Commander.cpp's 10 Hz health checks
    (commands are handled after them); with input it flies, and the input lost for
    COM_RC_LOSS_T in POSCTL runs NAV_RCL_ACT (2: Return; commander/failsafe/failsafe.cpp
    manual_control_signal_lost) COM_FAIL_ACT_T (5 s) later, once."""
    with Flight(plant) as f:
        f.take_off(2.5)
        result, why = f.core.set_mode(int(FlightMode.POSCTL))
        assert result == CommandResult.TEMPORARILY_REJECTED and "manual control" in why
        assert f.core.status().mode == FlightMode.AUTO_LOITER
        f.core.manual_control(0.0, 0.0, 0.5, 0.0)  # one input with the switch: refused
        assert f.core.set_mode(int(FlightMode.POSCTL))[0] == CommandResult.TEMPORARILY_REJECTED
        f.run(0.1)  # seen by a 10 Hz health check (MAVSDK's manual_control example: PX4 denies)
        assert f.core.set_mode(int(FlightMode.POSCTL))[0] == CommandResult.ACCEPTED
        f.run(0.4)
        assert f.core.status().mode == FlightMode.POSCTL  # within COM_RC_LOSS_T (0.5 s)
        assert f.run(4.0, lambda: f.core.status().mode != FlightMode.POSCTL) is False
        assert f.run(2.0, lambda: f.core.status().mode == FlightMode.AUTO_RTL)  # COM_FAIL_ACT_T
        assert f.texts().count("Manual control lost: Return") == 1
        assert f.run(40.0, lambda: not f.core.armed) and not f.crashed()
        p = f.truth()[0]
        assert math.hypot(p[0], p[1]) < 1.0


def test_reposition_during_the_take_off_spool_up_holds_on_the_ground(plant):  # noqa: F811
    """MAVSDK's goto example as PX4 v1.15.4 answers it (measured with the example on our
    plant): arm, take off, and at once DO_REPOSITION, while the motors still spool up
    (COM_SPOOLUP_TIME): ACCEPTED, Hold, and the vehicle never lifts off (then the pre-flight
    auto-disarm). Ours denied it ("not in the air"), so the example failed another way."""
    with Flight(plant) as f:
        f.ready()
        assert f.core.arm()[0] == CommandResult.ACCEPTED
        assert f.core.takeoff(5.0)[0] == CommandResult.ACCEPTED
        f.run(0.3)
        assert f.core.status().mode == FlightMode.AUTO_TAKEOFF
        lat, lon, _ = f.core.estimator.projection.to_geodetic(-15.0, -190.0, 0.0)
        assert f.core.reposition(lat, lon, 10.0, None) == (CommandResult.ACCEPTED, "")
        assert f.core.status().mode == FlightMode.AUTO_LOITER
        f.run(5.0)
        assert -f.truth()[0][2] < 0.05 and f.core.status().mode == FlightMode.AUTO_LOITER
        assert f.run(10.0, lambda: not f.core.armed)  # COM_DISARM_PRFLT
        assert not f.crashed()


def test_offboard_descent_into_the_ground_then_hold_stays_armed(plant):  # noqa: F811
    """MAVSDK's offboard_velocity_ned example as PX4 v1.15.4 ends it (measured with the example
    on our plant, tools/mavsdk_examples.py): climb at 2 m/s, descend at 1 m/s into the ground,
    `offboard.stop()` (Hold): PX4 stays armed on the ground. Its land detector
    (src/modules/land_detector/MulticopterLandDetector.cpp, _get_ground_contact_state) finds
    ground contact in a climb-rate controlled mode only while the trajectory setpoint commands
    a descent (`_in_descend`: vz >= 1.1 LNDMC_Z_VEL_MAX) until maybe-landed; Hold's setpoint
    does not, so no landing and no COM_DISARM_LAND. Back in offboard with the descent
    setpoint it lands and auto-disarms. The take-off ramp in offboard ends at MPC_Z_VEL_MAX_UP
    (mc_pos_control/MulticopterPositionControl.cpp overrides speed_up with it), not at
    MPC_TKO_SPEED, so the 2 m/s climb is flown within the ramp."""
    with Flight(plant) as f:
        f.ready()
        vel = [(0.0, 0.0, 0.0)]
        f.setpoint = lambda t: PositionSetpoint(f.runner.time_usec, None, vel[0], 0.0)
        f.run(0.1)
        assert f.core.arm()[0] == CommandResult.ACCEPTED
        t_arm = f.t
        assert f.core.set_mode(FlightMode.OFFBOARD) == (CommandResult.ACCEPTED, "")
        vel[0] = (0.0, 0.0, -2.0)
        ramp_end = t_arm + f.core.params.get("COM_SPOOLUP_TIME") + \
            f.core.params.get("MPC_TKO_RAMP_T")
        climb = [0.0]

        def climbing() -> bool:
            if f.t < ramp_end:
                climb[0] = max(climb[0], -f.core.estimator.velocity[2])
            return False

        f.run(4.0, climbing)
        assert climb[0] > 1.8, f"climb rate {climb[0]:.2f} m/s within the take-off ramp"
        vel[0] = (0.0, 0.0, 1.0)
        assert f.run(10.0, lambda: -f.truth()[0][2] < 0.03)
        f.run(0.3)  # on the ground, still descending in offboard (PX4: ~0.5 s in the example)
        f.setpoint = None
        assert f.core.set_mode(FlightMode.AUTO_LOITER)[0] == CommandResult.ACCEPTED
        # LNDMC_TRIG_TIME 1 s + COM_DISARM_LAND 2 s, twice over: still armed, not landed
        assert f.run(6.0, lambda: not f.core.armed or f.core.commander.landed) is False
        assert f.core.status().mode == FlightMode.AUTO_LOITER and -f.truth()[0][2] < 0.5
        vel[0] = (0.0, 0.0, 1.0)
        f.setpoint = lambda t: PositionSetpoint(f.runner.time_usec, None, vel[0], 0.0)
        f.run(0.1)
        assert f.core.set_mode(FlightMode.OFFBOARD) == (CommandResult.ACCEPTED, "")
        assert f.run(4.0, lambda: f.core.commander.landed)
        assert f.run(4.0, lambda: not f.core.armed)
        assert "Disarmed (auto-disarm after landing)" in f.texts() and not f.crashed()
