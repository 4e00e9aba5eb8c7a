"""The fake autopilot's vehicle core against the real plant over TCP (no mocks).

Each test connects a fresh `AutopilotRunner` (estimator + commander + cascade, no GCS
endpoints) to a plant serving in a thread on a free port, drives the core with Python calls
between lockstep steps, and checks the flight against the plant's ground truth
(HIL_STATE_QUATERNION). Waits are bounded in sim time; nothing sleeps.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest
from px4_helpers import TIMEOUT, PlantThread

from octo_sitl.autopilot.flight_control import quaternion_to_euler
from octo_sitl.autopilot.interface import (
    ActuatorSetpoint,
    AttitudeSetpoint,
    CommandResult,
    FlightMode,
    LandedState,
    MissionItem,
    MissionReached,
    OffboardSetpoint,
    PositionSetpoint,
    StatusText,
)
from octo_sitl.autopilot.navigation.mission import NAV_RETURN_TO_LAUNCH, NAV_WAYPOINT
from octo_sitl.physics import dynamics as dyn
from octo_sitl.physics.environment import PX4_HOME, LocalProjection
from octo_sitl.sim.autopilot_runner import AutopilotConfig, AutopilotRunner
from octo_sitl.sim.plant_runner import PlantConfig

SETPOINT_EVERY = 10  # steps: a 25 Hz offboard stream


@pytest.fixture(scope="module")
def plant():
    p = PlantThread(PlantConfig(noise=True, write_log=False))
    yield p
    p.stop()


@pytest.fixture(scope="module")
def clean_plant():
    p = PlantThread(PlantConfig(noise=False, write_log=False))
    yield p
    p.stop()


class Flight:
    """One autopilot connection to the plant, stepped from the test."""

    def __init__(self, plant: PlantThread, **params: float) -> None:
        self.plant = plant
        self.crashes0 = plant.events.count("crash")
        self.events: list[StatusText | MissionReached] = []
        self.runner = AutopilotRunner(AutopilotConfig(port=plant.port, quiet=True),
                                      endpoints=None)
        self.runner.on_event = self.events.append
        assert self.runner.connect(TIMEOUT)
        self.core = self.runner.core
        for k, v in params.items():
            self.core.params.set(k, v)
        self.proj = LocalProjection(PX4_HOME)
        self.setpoint: Callable[[float], OffboardSetpoint | None] | None = None
        self.samples: list[tuple] = []  # (t, estimate pos, vel, euler, truth pos, vel, euler)
        self.max_truth_alt = -math.inf
        self.last_setpoint_t = math.nan  # sim time of the last setpoint sent

    @property
    def t(self) -> float:
        """Sim time, s."""
        return self.runner.time_usec * 1e-6

    def truth(self) -> tuple[tuple[float, float, float], tuple[float, float, float],
                             tuple[float, float, float]]:
        """Ground truth position (NED from the plant's home), velocity, Euler angles."""
        s = self.runner.truth
        assert s is not None, "no HIL_STATE_QUATERNION received"
        return (self.proj.to_ned(s.latitude_deg, s.longitude_deg, s.altitude_m), s.velocity,
                quaternion_to_euler(s.quaternion))

    def run(self, seconds: float, until: Callable[[], bool] | None = None,
            record: bool = False) -> bool:
        """Step up to `seconds` of sim time; True as soon as `until()` holds."""
        end = self.t + seconds
        n = 0
        while self.t < end:
            if self.setpoint is not None and n % SETPOINT_EVERY == 0:
                sp = self.setpoint(self.t)
                if sp is not None:
                    self.core.offboard_setpoint(sp)
                    self.last_setpoint_t = self.t
            n += 1
            step = self.runner.step(TIMEOUT)
            assert step is not None, "the plant stopped sending HIL_SENSOR"
            if step.truth is not None:
                p, v, e = self.truth()
                self.max_truth_alt = max(self.max_truth_alt, -p[2])
                if record:
                    est = self.core.estimator
                    self.samples.append((self.t, est.position, est.velocity, est.euler, p, v,
                                         e, self.plant.runner.sensors.gps_slow_error))
            if until is not None and until():
                return True
        return until is None

    def texts(self) -> list[str]:
        return [e.text for e in self.events if isinstance(e, StatusText)]

    def reached(self) -> list[int]:
        return [e.seq for e in self.events if isinstance(e, MissionReached)]

    def crashed(self) -> bool:
        return self.plant.events.count("crash") > self.crashes0

    def ready(self) -> None:
        """Wait for an armable vehicle (GPS fix, home, healthy sensors)."""
        assert self.run(5.0, lambda: self.core.status().armable), \
            self.core.status().prearm_failure

    def take_off(self, altitude: float | None = None) -> None:
        self.ready()
        assert self.core.arm() == (CommandResult.ACCEPTED, "")
        assert self.core.takeoff(altitude)[0] == CommandResult.ACCEPTED
        assert self.run(15.0, lambda: self.core.status().mode == FlightMode.AUTO_LOITER)

    def close(self) -> None:
        self.runner.close()

    def __enter__(self) -> Flight:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def local_item(seq: int, flight: Flight, n: float, e: float, alt: float,
               command: int = NAV_WAYPOINT, **kw) -> MissionItem:
    """A MISSION_ITEM_INT in MAV_FRAME_GLOBAL_RELATIVE_ALT_INT at (n, e) m from home."""
    proj = flight.core.estimator.projection
    assert proj is not None
    lat, lon, _ = proj.to_geodetic(n, e, 0.0)
    return MissionItem(seq, 6, command, x=round(lat * 1e7), y=round(lon * 1e7), z=alt, **kw)


def errors(samples: list[tuple]) -> dict[str, np.ndarray]:
    """RMS and max estimate-minus-truth errors: position, velocity (m, m/s), attitude (deg)."""
    a = np.array([(*s[1], *s[2], *s[3], *s[4], *s[5], *s[6]) for s in samples])
    d = a[:, :9] - a[:, 9:]
    d[:, 6:] = np.degrees((d[:, 6:] + np.pi) % (2 * np.pi) - np.pi)
    return {"rms": np.sqrt((d ** 2).mean(0)), "max": np.abs(d).max(0)}


def _fly_pattern(f: Flight) -> None:
    """Take off, then fly a 6 m x 4 m box with altitude and yaw changes (recorded)."""
    f.take_off()
    f.core.set_mission([
        local_item(0, f, 6.0, 0.0, 3.5),
        local_item(1, f, 6.0, 4.0, 2.5, param4=90.0),
        local_item(2, f, 0.0, 0.0, 3.0, param4=0.0),
    ])
    assert f.core.start_mission()[0] == CommandResult.ACCEPTED
    assert f.run(40.0, lambda: f.reached() == [0, 1, 2], record=True), f.reached()
    f.run(3.0, record=True)


@pytest.mark.parametrize("noise", [False, True], ids=["clean", "noisy"])
def test_estimator_error_against_truth(plant, clean_plant, noise):
    with Flight(plant if noise else clean_plant) as f:
        _fly_pattern(f)
        err = errors(f.samples)
        print(f"\nestimator ({'noise' if noise else 'no noise'}), {len(f.samples)} samples:"
              f"\n  rms pos {err['rms'][0:3].round(3)} m, vel {err['rms'][3:6].round(3)} m/s, "
              f"att {err['rms'][6:9].round(2)} deg"
              f"\n  max pos {err['max'][0:3].round(3)} m, vel {err['max'][3:6].round(3)} m/s, "
              f"att {err['max'][6:9].round(2)} deg")
        assert not f.crashed()
    if noise:
        # GPS: 0.05 m white + 0.2 m (h) / 0.3 m (v) Gauss-Markov error; the barometer leads z
        assert np.all(err["max"][0:2] < 0.8) and err["max"][2] < 0.25
        assert np.all(err["rms"][3:6] < 0.1) and np.all(err["max"][3:6] < 0.35)
        assert np.all(err["max"][6:8] < 2.5) and err["max"][8] < 4.0
    else:
        assert np.all(err["max"][0:3] < 0.06)
        assert np.all(err["max"][3:6] < 0.08)
        assert np.all(err["max"][6:9] < 1.5) and np.all(err["rms"][6:9] < 0.4)


def test_prearm_refusal_without_gps_fix(plant):
    sensors = plant.runner.sensors
    good = sensors.config
    sensors.config = replace(good, gps_fix_type=0)  # the plant's GPS loses its fix
    try:
        with Flight(plant) as f:
            f.run(1.0)
            st = f.core.status()
            assert st.gps_fix_type == 0 and st.home is None
            assert not st.armable and st.prearm_failure == "no 3D GPS fix"
            assert f.core.arm() == (CommandResult.TEMPORARILY_REJECTED,
                                    "Arming denied: no 3D GPS fix")
            res, why = f.core.takeoff()
            assert res == CommandResult.DENIED and "position" in why
            assert f.core.set_mode(FlightMode.AUTO_MISSION)[0] == CommandResult.DENIED
            assert f.core.set_mode(0x12345)[0] == CommandResult.UNSUPPORTED
            assert not f.core.armed
            sensors.config = good  # the fix comes back: home is set, arming allowed
            f.ready()
            st = f.core.status()
            assert st.home is not None and st.gps_fix_type == 3
            assert abs(st.home[0] - PX4_HOME.latitude_deg) < 1e-5
            assert f.core.arm() == (CommandResult.ACCEPTED, "")
            assert f.core.disarm()[0] == CommandResult.ACCEPTED
            # force-arm (param2 21196) bypasses the checks
            sensors.config = replace(good, gps_fix_type=0)
            f.run(1.5)
            assert f.core.status().prearm_failure == "no 3D GPS fix"
            assert f.core.arm(force=True)[0] == CommandResult.ACCEPTED and f.core.armed
            assert f.core.disarm()[0] == CommandResult.ACCEPTED
    finally:
        sensors.config = good


def test_takeoff_hold_land_auto_disarm(plant):
    """Arm then MAV_CMD_NAV_TAKEOFF at once (as MAVSDK's takeoff_and_land): the motors spool
    up for COM_SPOOLUP_TIME, then the take-off ramp (MPC_TKO_RAMP_T, from -g/MPC_Z_VEL_P_ACC)
    lifts the vehicle off as PX4 v1.15's Takeoff.cpp does. PX4 v1.15.4 on this plant, same
    sequence (tools/liftoff_timing.py): the estimate 0.1 m up 2.39 s and 1 m up 3.77 s after
    the arm. Then Hold at MIS_TAKEOFF_ALT, land, COM_DISARM_LAND."""
    with Flight(plant) as f:
        f.ready()
        assert f.core.status().landed_state == LandedState.ON_GROUND
        z0 = f.core.estimator.position[2]
        assert f.core.arm() == (CommandResult.ACCEPTED, "")
        t_arm = f.t
        assert f.core.takeoff() == (CommandResult.ACCEPTED, "")
        assert f.run(1.0, lambda: abs(f.truth()[0][2]) > 0.01) is False  # spooling up
        assert f.run(4.0, lambda: f.core.estimator.position[2] < z0 - 0.1)
        t_lift = f.t - t_arm
        assert f.core.status().landed_state == LandedState.TAKEOFF
        assert f.run(4.0, lambda: f.core.estimator.position[2] < z0 - 1.0)
        t_1m = f.t - t_arm
        print(f"\nlift-off {t_lift:.2f} s, 1 m {t_1m:.2f} s after the arm (PX4 2.39, 3.77)")
        # ours 2.81 / 3.98 s (was 0.63 / 1.38 before the spool-up and ramp): PX4's law, but
        # our reference starts the climb jerk-limited where PX4's velocity loop jumps to it
        assert abs(t_lift - 2.39) < 0.6 and abs(t_1m - 3.77) < 0.5
        assert f.run(15.0, lambda: f.core.status().mode == FlightMode.AUTO_LOITER)
        assert "Takeoff complete" in f.texts()
        assert f.core.disarm() == (CommandResult.DENIED, "Disarming denied: not landed")
        f.run(2.0)
        alts = []
        f.run(5.0, lambda: alts.append(-f.truth()[0][2]) and False)
        alts = np.array(alts)
        print(f"\nhold: truth altitude {alts.mean():.3f} m, range [{alts.min():.3f}, "
              f"{alts.max():.3f}] (MIS_TAKEOFF_ALT 2.5)")
        assert np.all(np.abs(alts - 2.5) < 0.10)
        st = f.core.status()
        assert st.landed_state == LandedState.IN_AIR and st.armed
        assert 14.0 < st.battery_voltage < 16.9 and 0.9 < st.battery_remaining < 1.0
        # parameters take effect in flight
        from octo_sitl.control import cascade as ctl
        fz_before = f.core.fc._fz_out.copy()
        f.core.params.set("OCT_TILT_MAX", 15.0)
        f.core.params.set("OCT_RP_KV", 1.2)
        f.run(2.0)
        assert f.core.fc.model.params[ctl.C_TILT_MAX] == pytest.approx(math.radians(15.0))
        assert np.allclose(f.core.fc._fz_out[3:5, 1], 1.2 * fz_before[3:5, 1])
        assert abs(-f.truth()[0][2] - 2.5) < 0.1
        assert f.core.land() == (CommandResult.ACCEPTED, "")
        assert f.run(2.0, lambda: f.core.status().landed_state == LandedState.LANDING)
        assert f.run(15.0, lambda: "Landing detected" in f.texts())
        t_landed = f.t
        assert f.core.status().landed_state == LandedState.ON_GROUND
        assert f.run(5.0, lambda: not f.core.armed)
        assert 1.9 <= f.t - t_landed <= 2.2  # COM_DISARM_LAND 2 s
        assert abs(f.truth()[0][2]) < 0.01 and not f.crashed()


def test_return_to_launch(plant):
    with Flight(plant, RTL_RETURN_ALT=5.0) as f:
        f.take_off()
        f.core.set_mission([local_item(0, f, 8.0, -4.0, 3.0)])
        assert f.core.start_mission()[0] == CommandResult.ACCEPTED
        assert f.run(20.0, lambda: f.reached() == [0])
        assert f.run(2.0, lambda: f.core.status().mode == FlightMode.AUTO_LOITER)
        f.max_truth_alt = -math.inf
        assert f.core.return_to_launch() == (CommandResult.ACCEPTED, "")
        assert f.core.status().mode == FlightMode.AUTO_RTL
        assert f.run(40.0, lambda: not f.core.armed)
        p = f.truth()[0]
        print(f"\nRTL: top {f.max_truth_alt:.2f} m, landed at ({p[0]:.2f}, {p[1]:.2f}) m")
        assert abs(f.max_truth_alt - 5.0) < 0.3
        assert math.hypot(p[0], p[1]) < 1.0 and abs(p[2]) < 0.01
        assert "Landing detected" in f.texts() and not f.crashed()


def test_three_waypoint_mission(plant):
    """Three waypoints without a yaw (param4 NaN), then RETURN_TO_LAUNCH, as PX4 v1.15.4 flies
    them (measured with the same items on real PX4): the vehicle heads toward each waypoint
    (FlightTaskAuto.cpp _set_heading_from_mode, MPC_YAW_MODE 0); the RTL item hands over to
    the Return mode (mission_block.cpp issue_command): AUTO.RTL, never reported reached, still
    the current item; after the landing's disarm the mode is the user's Mission again. The
    items give a 1 m acceptance radius (param2; NAV_ACC_RAD, 2 m, when 0), so each 5 m leg
    is flown long enough to see its heading."""
    with Flight(plant, RTL_RETURN_ALT=0.0) as f:
        f.ready()
        items = [local_item(0, f, 5.0, 0.0, 3.0, param1=1.0, param2=1.0, param4=math.nan),
                 local_item(1, f, 5.0, 5.0, 4.0, param2=1.0, param4=math.nan),
                 local_item(2, f, 0.0, 5.0, 3.0, param2=1.0, param4=math.nan),
                 MissionItem(3, 2, NAV_RETURN_TO_LAUNCH)]
        assert f.core.set_mission(items) == (CommandResult.ACCEPTED, "")
        assert f.core.mission() == items and f.core.status().mission_count == 4
        assert f.core.arm()[0] == CommandResult.ACCEPTED
        assert f.core.start_mission()[0] == CommandResult.ACCEPTED
        seen: list[tuple[int, tuple]] = []
        legs: dict[int, list[float]] = {1: [], 2: []}  # item -> yaw (deg) late in its leg
        modes: list[FlightMode] = []

        def progress() -> bool:
            for e in f.events[len(seen):]:
                seen.append((e.seq if isinstance(e, MissionReached) else -1, f.truth()[0]))
            p, _, euler = f.truth()
            cur, mode = f.core.status().mission_current, f.core.status().mode
            if not modes or modes[-1] != mode:
                modes.append(mode)
            if cur in legs and mode == FlightMode.AUTO_MISSION and \
                    3.0 < (p[1] if cur == 1 else 5.0 - p[0]) < 4.0:
                legs[cur].append(math.degrees(euler[2]))
            return not f.core.armed

        assert f.run(90.0, progress), f.reached()
        assert f.reached() == [0, 1, 2]
        assert modes[:2] == [FlightMode.AUTO_MISSION, FlightMode.AUTO_RTL], modes
        assert f.core.status().mission_current == 3
        assert f.core.status().mode == FlightMode.AUTO_MISSION  # the user's mode after disarm
        # east to (5, 5), south to (0, 5); the 90 deg turns slew at MPC_YAWRAUTO_MAX (45 deg/s)
        for cur, heading in ((1, 90.0), (2, 180.0)):
            yaw = np.array(legs[cur])
            err = (yaw - heading + 180.0) % 360.0 - 180.0
            print(f"leg to item {cur}: yaw {yaw.min():.0f}..{yaw.max():.0f} deg")
            assert len(yaw) > 10 and np.abs(err).max() < 10.0, (cur, yaw)
        at = {seq: p for seq, p in seen if seq >= 0}
        for seq, (n, e, alt) in enumerate([(5, 0, 3), (5, 5, 4), (0, 5, 3)]):
            p = at[seq]
            assert math.hypot(p[0] - n, p[1] - e) < 1.0 + 0.5  # param2 + GPS error
            assert abs(-p[2] - alt) < 0.8 + 0.2  # NAV_MC_ALT_RAD
        p = f.truth()[0]
        assert math.hypot(p[0], p[1]) < 1.0 and not f.crashed()


def test_offboard_entry_follows_px4_v1_15(plant):
    """PX4 v1.15.4 commander (HealthAndArmingChecks/checks/offboardCheck.cpp): OFFBOARD needs
    the latest setpoint younger than COM_OF_LOSS_T; no stream rate is asked, so one setpoint
    just before the switch is enough (MAVSDK's offboard examples rely on it)."""
    with Flight(plant) as f:
        f.take_off()
        res, why = f.core.set_mode(FlightMode.OFFBOARD)
        assert res == CommandResult.DENIED and "COM_OF_LOSS_T" in why
        hold = f.core.status().position
        f.setpoint = None
        f.core.offboard_setpoint(PositionSetpoint(f.runner.time_usec, hold, None, None))
        f.run(1.2)  # older than COM_OF_LOSS_T (1 s) by now
        res, why = f.core.set_mode(FlightMode.OFFBOARD)
        assert res == CommandResult.DENIED and "COM_OF_LOSS_T" in why
        assert f.core.status().mode == FlightMode.AUTO_LOITER
        f.core.offboard_setpoint(PositionSetpoint(f.runner.time_usec, hold, None, None))
        f.run(0.5)  # one setpoint, 0.5 s old: accepted, as on PX4
        assert f.core.set_mode(FlightMode.OFFBOARD) == (CommandResult.ACCEPTED, "")
        f.run(0.6)  # then no more setpoints: lost after COM_OF_LOSS_T; COM_OBL_RC_ACT 0
        assert f.core.status().mode == FlightMode.AUTO_LOITER  # (Position) without RC: Hold
        assert any("Offboard setpoints lost" in t for t in f.texts())


def test_offboard_position_setpoint(plant):
    with Flight(plant) as f:
        f.take_off()
        target = (3.0, -2.0, -4.0)
        f.setpoint = lambda t: PositionSetpoint(f.runner.time_usec, target, None, 0.5)
        f.run(1.2)
        assert f.core.set_mode(FlightMode.OFFBOARD) == (CommandResult.ACCEPTED, "")

        def there() -> bool:
            p = f.core.status().position
            return math.dist(p, target) < 0.1

        assert f.run(15.0, there)
        f.run(2.0)
        p, _, e = f.truth()
        assert math.dist(p, target) < 0.6 and abs(e[2] - 0.5) < math.radians(3)
        assert f.core.status().mode == FlightMode.OFFBOARD
        # velocity setpoints move the reference: 1 m/s east for 2 s
        f.setpoint = lambda t: PositionSetpoint(f.runner.time_usec, None, (0.0, 1.0, 0.0), 0.5)
        f.run(2.0)
        f.setpoint = lambda t: PositionSetpoint(f.runner.time_usec, None, (0.0, 0.0, 0.0), 0.5)
        f.run(3.0)
        p = f.core.status().position
        assert 1.5 < p[1] - target[1] < 3.0 and not f.crashed()


def test_offboard_loss_lands(plant):
    with Flight(plant, COM_OBL_RC_ACT=4) as f:  # Land (PX4's default 0: Hold, below)
        f.take_off()
        hold = f.core.status().position
        f.setpoint = lambda t: PositionSetpoint(f.runner.time_usec, hold, None, None)
        f.run(1.2)
        assert f.core.set_mode(FlightMode.OFFBOARD)[0] == CommandResult.ACCEPTED
        f.run(2.0)
        assert f.core.status().mode == FlightMode.OFFBOARD
        f.setpoint = None  # the companion dies
        t_lost = f.last_setpoint_t
        assert f.run(1.0 + 0.5, lambda: f.core.status().mode == FlightMode.AUTO_LAND)
        dt = f.t - t_lost
        print(f"\noffboard loss: Land after {dt:.3f} s (COM_OF_LOSS_T 1.0)")
        assert 1.0 <= dt <= 1.0 + 0.5
        assert any("Offboard setpoints lost" in t for t in f.texts())
        assert f.run(20.0, lambda: not f.core.armed)
        assert abs(f.truth()[0][2]) < 0.01 and not f.crashed()


def test_offboard_loss_hold_for_rc_actions(plant):
    with Flight(plant, COM_OF_LOSS_T=0.5) as f:  # COM_OBL_RC_ACT 0 (PX4's default): Position,
        assert f.core.params.get("COM_OBL_RC_ACT") == 0  # which without RC is Hold
        f.take_off()
        hold = f.core.status().position
        f.setpoint = lambda t: PositionSetpoint(f.runner.time_usec, hold, None, None)
        f.run(1.2)
        assert f.core.set_mode(FlightMode.OFFBOARD)[0] == CommandResult.ACCEPTED
        f.setpoint = None
        t_lost = f.last_setpoint_t
        assert f.run(1.0, lambda: f.core.status().mode == FlightMode.AUTO_LOITER)
        assert 0.5 <= f.t - t_lost <= 1.0
        f.run(2.0)
        assert f.core.armed and abs(-f.truth()[0][2] - 2.5) < 0.3


def test_offboard_attitude_and_rates(plant):
    with Flight(plant) as f:
        f.take_off()
        hover = f.core.fc.hover_thrust / f.core.fc.thrust_max  # 0.34 for octo_mini
        phi = math.radians(5.0)
        q = (math.cos(phi / 2), math.sin(phi / 2), 0.0, 0.0)
        f.setpoint = lambda t: AttitudeSetpoint(f.runner.time_usec, q, None,
                                                hover / math.cos(phi))
        f.run(1.2)
        assert f.core.set_mode(FlightMode.OFFBOARD)[0] == CommandResult.ACCEPTED
        f.run(1.0)
        e = f.truth()[2]
        v0 = f.truth()[1]
        f.run(1.0)
        v1 = f.truth()[1]
        print(f"\nattitude setpoint: roll {math.degrees(e[0]):.2f} deg (5), east acceleration "
              f"{v1[1] - v0[1]:.2f} m/s^2")
        assert abs(e[0] - phi) < math.radians(1.0) and abs(e[1]) < math.radians(1.0)
        assert 0.5 < v1[1] - v0[1] < 1.2  # g tan(5 deg) = 0.86 m/s^2 east
        # body rates: yaw at 0.5 rad/s, level
        f.setpoint = lambda t: AttitudeSetpoint(f.runner.time_usec, None, (0.0, 0.0, 0.5),
                                                hover)
        f.run(1.5)
        r = f.runner.truth.body_rates
        assert abs(r[2] - 0.5) < 0.08 and abs(r[0]) < 0.2
        # back to Hold from attitude control: stops and holds
        f.setpoint = None
        assert f.core.set_mode(FlightMode.AUTO_LOITER)[0] == CommandResult.ACCEPTED
        f.run(5.0)
        _, v, e = f.truth()
        assert math.hypot(*v) < 0.3 and abs(e[0]) < math.radians(3) and not f.crashed()


def test_offboard_actuators_direct(plant):
    with Flight(plant) as f:
        f.ready()
        amap = f.core.amap
        motors = (0.2, 0.25, 0.3, float("nan"), 1.5, -1.0, 0.2, 0.2)
        f.setpoint = lambda t: ActuatorSetpoint(f.runner.time_usec, motors)
        f.run(1.2)
        assert f.core.set_mode(FlightMode.OFFBOARD)[0] == CommandResult.ACCEPTED
        assert f.core.arm() == (CommandResult.ACCEPTED, "")
        f.run(0.5)
        sent = f.core._controls  # what went into HIL_ACTUATOR_CONTROLS
        assert sent == (0.2, 0.25, 0.3, 0.0, 1.0, 0.0, 0.2, 0.2)
        f.run(0.3)
        w = f.plant.runner.plant.s[dyn.ROTOR:dyn.ROTOR + 8]
        want = [amap.speed(u) for u in sent]
        assert np.allclose(w, want, rtol=0.01)  # motor lag settled
        assert f.core.disarm()[0] == CommandResult.ACCEPTED
        f.run(0.1)
        assert f.core._controls == (0.0,) * 8
        assert abs(f.truth()[0][2]) < 1e-6  # all of this well below hover: still on the ground


# -- the simulator link and the runner ---------------------------------------------------------


def test_link_handshake_garbage_and_drop():
    """The autopilot side of the protocol against a bare simulator socket: PX4's opening,
    one answer per HIL_SENSOR, garbage and forged frames skipped, a close reported."""
    from octo_sitl.actuators import ActuatorCommand
    from octo_sitl.mavlink.autopilot_link import AutopilotLink, LinkClosed
    from octo_sitl.mavlink.simulator_link import (
        Heartbeat,
        MessageIntervalRequest,
        SimulatorServer,
        hil_gps_message,
        hil_sensor_message,
    )
    from octo_sitl.physics.sensors import GpsSample, SensorSample

    server = SimulatorServer("127.0.0.1", 0)
    link = AutopilotLink("127.0.0.1", server.port)
    try:
        assert link.connect(TIMEOUT)
        conn = server.accept(TIMEOUT)
        assert conn is not None
        link.handshake()
        hb = conn.next_event(TIMEOUT)
        assert isinstance(hb, Heartbeat) and hb.autopilot == 12
        req = conn.next_event(TIMEOUT)
        assert isinstance(req, MessageIntervalRequest)
        assert (req.message_id, req.interval_us) == (115.0, 5000.0)

        def sensor(t: int) -> SensorSample:
            return SensorSample(t, (0.1, -0.2, -9.8), (0.01, 0.02, -0.03), (2e-5, 1e-6, 4e-5),
                                95460.0, 488.0, 285.0, t % 8000 == 0, True)

        gps = GpsSample(4000, 47.397742, 8.545594, 488.0, (0.1, -0.2, 0.3), 0.5, 0.8, 3, 10)
        forged = bytes([0xFD, 200, 0, 0, 1, 1, 1, 107, 0, 0])  # claims 200 bytes of payload
        junk = bytes(range(0, 0xFD)) * 4
        data = (junk + conn.pack(hil_gps_message(gps)) + conn.pack(hil_sensor_message(sensor(4000)))
                + forged + conn.pack(hil_sensor_message(sensor(8000)))
                + conn.pack(hil_sensor_message(sensor(12000))))
        conn.send(data)
        steps = [link.next_step(TIMEOUT) for _ in range(3)]
        assert [s.sensor.time_usec for s in steps] == [4000, 8000, 12000]
        s0 = steps[0]
        assert s0.gps is not None and s0.gps.fix_type == 3 and abs(s0.gps.eph - 0.5) < 1e-9
        assert abs(s0.gps.latitude_deg - 47.397742) < 1e-7 and s0.gps.velocity == (0.1, -0.2, 0.3)
        s = s0.sensor
        assert abs(s.mag[0] - 2e-5) < 1e-9 and abs(s.pressure - 95460.0) < 0.01
        assert abs(s.temperature - 285.0) < 1e-3 and s.baro_updated and not s.mag_updated
        assert steps[1].sensor.mag_updated and steps[1].gps is None
        assert link.stats.bad_frames > 0
        for st in steps:
            link.send_controls(st.sensor.time_usec, (0.5,) * 8, True)
        answers = [conn.next_event(TIMEOUT) for _ in range(3)]
        assert all(isinstance(a, ActuatorCommand) for a in answers)
        assert [a.time_usec for a in answers] == [4000, 8000, 12000]
        assert answers[0].mode == 129 and answers[0].flags == 1
        assert answers[0].controls[:8] == (0.5,) * 8 and answers[0].controls[8:] == (0.0,) * 8
        link.send_controls(16000, (0.0,) * 8, False)
        assert conn.next_event(TIMEOUT).mode == 1
        conn.close()
        with pytest.raises(LinkClosed):
            link.next_step(TIMEOUT)
    finally:
        link.close()
        server.close()


def test_runner_reconnects_or_exits_when_the_plant_drops():
    import threading

    for on_drop in ("reconnect", "exit"):
        p = PlantThread(PlantConfig(write_log=False, duration=0.5))  # drops after 0.5 s
        try:
            runner = AutopilotRunner(AutopilotConfig(port=p.port, quiet=True, on_drop=on_drop,
                                                     connect_timeout=TIMEOUT), endpoints=None)
            rc: list[int] = []
            th = threading.Thread(target=lambda r=runner, out=rc: out.append(r.serve()),
                                  daemon=True)
            th.start()
            if on_drop == "reconnect":  # a fresh vehicle on every connection, until stopped
                assert p.events.wait_for("connected", TIMEOUT, count=3)
                runner.stop()
            th.join(TIMEOUT)
            assert not th.is_alive() and rc == [0] and runner.link.closed
            if on_drop == "exit":
                assert runner.connections == 1 and runner.steps >= 125
            else:
                assert runner.connections >= 3
        finally:
            p.stop()


class _UdpEndpoints:
    """A minimal endpoints object over real UDP: per step it sends the sim time to a companion
    and feeds the position setpoints that come back (stamped with the time they answer)."""

    def __init__(self, core) -> None:
        import socket
        self.core = core
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.peer: tuple | None = None

    def sockets(self) -> list:
        return [self.sock]

    def service(self, time_usec: int) -> None:
        import struct
        while True:
            try:
                data, addr = self.sock.recvfrom(256)
            except BlockingIOError:
                break
            if data == b"hello":
                self.peer = addr
                continue
            stamp, n, e, d = struct.unpack("<q3d", data)
            self.core.offboard_setpoint(PositionSetpoint(stamp, (n, e, d), None, None))
        if self.peer is not None and getattr(self, "_sent", -1) != time_usec:
            self._sent = time_usec
            self.sock.sendto(struct.pack("<q", time_usec), self.peer)

    def heartbeat_now(self) -> None:
        """Nothing to announce on this bare link."""

    def close(self) -> None:
        self.sock.close()


def _companion(port: int, stop) -> None:
    """Answers every sim time it is told with a setpoint: hold, then a circle from 4 s."""
    import socket
    import struct
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.settimeout(0.05)
    s.sendto(b"hello", ("127.0.0.1", port))
    while not stop.is_set():
        try:
            data = s.recv(64)
        except TimeoutError:
            continue
        t = struct.unpack("<q", data)[0]
        a = 0.5 * max(0.0, t * 1e-6 - 4.0)  # hold, then a circle from 4 s of sim time
        s.sendto(struct.pack("<q3d", t, 2.0 * math.sin(a), 2.0 - 2.0 * math.cos(a), -3.0),
                 ("127.0.0.1", port))
    s.close()


def test_deterministic_mode_gives_identical_runs(plant):
    """With a companion tied to sim time, two deterministic runs send identical controls."""
    import threading

    runs = []
    for _ in range(2):
        runner = AutopilotRunner(AutopilotConfig(port=plant.port, quiet=True,
                                                 deterministic=True, sync_timeout=2.0),
                                 endpoints=_UdpEndpoints)
        stop = threading.Event()
        comp = threading.Thread(target=_companion, args=(runner.endpoints.sock.getsockname()[1],
                                                         stop), daemon=True)
        comp.start()
        controls = []
        try:
            assert runner.connect(TIMEOUT)
            core = runner.core
            todo = [1_000_000, 6_000_000]  # sim times of the commands
            while runner.time_usec < 10_000_000:
                t = runner.time_usec
                if len(todo) == 2 and t >= todo[0]:
                    assert core.arm()[0] == CommandResult.ACCEPTED
                    assert core.takeoff(3.0)[0] == CommandResult.ACCEPTED
                    todo.pop(0)
                if len(todo) == 1 and t >= todo[0]:
                    assert core.set_mode(FlightMode.OFFBOARD) == (CommandResult.ACCEPTED, "")
                    todo.pop(0)
                runner.step(TIMEOUT)
                if runner.time_usec >= 3_000_000:
                    controls.append(core._controls)
            assert core.status().mode == FlightMode.OFFBOARD
            assert runner.sync_timeouts == 0
            p = core.status().position
            assert math.dist(p, (2 * math.sin(3.0), 2 - 2 * math.cos(3.0), -3.0)) < 1.0
            if runs:  # the companion dies: one bounded wait, then sim-time loss handling
                stop.set()
                comp.join(TIMEOUT)
                t0 = time.monotonic()
                while core.status().mode == FlightMode.OFFBOARD and runner.time_usec < 13e6:
                    runner.step(TIMEOUT)
                # COM_OBL_RC_ACT 0 (PX4's default, Position) without RC: Hold
                assert core.status().mode == FlightMode.AUTO_LOITER
                # one wait of sync_timeout (2 s), not one per step; generous for a loaded machine
                assert runner.sync_timeouts == 1 and time.monotonic() - t0 < 2.0 + 10.0
        finally:
            stop.set()
            comp.join(TIMEOUT)
            runner.close()
        runs.append(controls)
    assert len(runs[0]) == len(runs[1]) > 1000
    assert runs[0] == runs[1]


def test_gps_loss_in_flight_lands(plant):
    sensors = plant.runner.sensors
    good = sensors.config
    try:
        with Flight(plant) as f:
            f.take_off()
            sensors.config = replace(good, gps_fix_type=0)
            t_lost = f.t
            # EKF2 dead-reckons EKF2_NOAID_TOUT (5 s) before the position is invalid
            # (ekf_helper.cpp; PX4 v1.15.4 measured 5.0 s: docs/mavsdk_examples.md)
            assert f.run(8.0, lambda: f.core.status().mode == FlightMode.AUTO_LAND)
            assert 4.9 < f.t - t_lost < 6.0, f.t - t_lost
            assert any("GPS lost" in t for t in f.texts())
            assert f.run(20.0, lambda: not f.core.armed) and not f.crashed()
    finally:
        sensors.config = good
