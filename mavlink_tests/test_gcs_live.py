"""The GCS endpoints on the real vehicle core flying the real plant (TCP lockstep), talked to
by a pymavlink ground station over UDP: the behaviours where the MAVLink side and the
commander meet, each against PX4 v1.15's documented or source behaviour (cited per test).
Waits are bounded in sim time; nothing sleeps.
"""

from __future__ import annotations

import math

import pytest
from gcs_helpers import GcsClient
from px4_helpers import TIMEOUT, PlantThread
from pymavlink.dialects.v20 import common as mavlink

from octo_sitl.autopilot.interface import FlightMode
from octo_sitl.mavlink.gcs_endpoint import GcsEndpoints
from octo_sitl.sim.autopilot_runner import AutopilotConfig, AutopilotRunner
from octo_sitl.sim.plant_runner import PlantConfig

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED


@pytest.fixture(scope="module")
def plant():
    p = PlantThread(PlantConfig(noise=True, write_log=False))
    yield p
    p.stop()


class Live:
    """AutopilotRunner (core + GcsEndpoints) on the plant, a GCS client, stepped here."""

    def __init__(self, plant: PlantThread, **params: float) -> None:
        self.gcs = GcsClient()
        self.api = GcsClient(sysid=245, compid=191)

        def endpoints(core):
            return GcsEndpoints(core, gcs_port=self.gcs.port, api_port=self.api.port,
                                gcs_local_port=0, api_local_port=0)
        self.runner = AutopilotRunner(AutopilotConfig(port=plant.port, quiet=True),
                                      endpoints=endpoints)
        assert self.runner.connect(TIMEOUT)
        self.core = self.runner.core
        for k, v in params.items():
            self.core.params.set(k, v)
        ep = self.runner.endpoints
        self.gcs.dest = ep.local_address("gcs")
        self.api.dest = ep.local_address("api")

    @property
    def t(self) -> float:
        return self.runner.time_usec * 1e-6

    def step(self) -> None:
        assert self.runner.step(TIMEOUT) is not None, "the plant stopped"
        self.gcs.poll()
        self.api.poll()

    def run(self, seconds: float, until=None) -> bool:
        end = self.t + seconds
        while self.t < end:
            self.step()
            if until is not None and until():
                return True
        return until is None

    def wait(self, client: GcsClient, pred, seconds: float = 5.0):
        start = len(client.inbox)
        found: list = []

        def seen() -> bool:
            found.extend(m for m in client.inbox[start:] if pred(m))
            return bool(found)
        assert self.run(seconds, seen), "expected message did not arrive"
        return found[0]

    def command(self, cmd: int, *p: float, client: GcsClient | None = None):
        c = client or self.gcs
        params = [float(v) for v in p] + [0.0] * (7 - len(p))
        c.send(mavlink.MAVLink_command_long_message(1, 1, cmd, 0, *params))
        return self.wait(c, lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd)

    def command_int(self, cmd: int, frame: int, p: tuple, x: int, y: int, z: float):
        self.gcs.send(mavlink.MAVLink_command_int_message(1, 1, frame, cmd, 0, 0, *p, x, y, z))
        return self.wait(self.gcs, lambda m: m.get_type() == "COMMAND_ACK" and
                         m.command == cmd)

    def take_off(self, alt: float = 3.0) -> None:
        assert self.run(10.0, lambda: self.core.status().armable)
        assert self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == ACCEPTED
        z = self.core.status().home[2] + alt
        assert self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan,
                            math.nan, z).result == ACCEPTED
        assert self.run(20.0, lambda: self.core.status().mode == FlightMode.AUTO_LOITER)

    def close(self) -> None:
        self.runner.close()
        self.gcs.close()
        self.api.close()

    def __enter__(self) -> Live:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def test_vfr_hud_throttle_is_the_collective_thrust(plant):
    """PX4 streams/VFR_HUD.hpp: throttle = |thrust setpoint| x 100 when armed, 0 disarmed.
    octo_mini hovers at 17.4 N of 51.0 N: ~34 %."""
    with Live(plant) as v:
        hud = v.wait(v.gcs, lambda m: m.get_type() == "VFR_HUD")
        assert hud.throttle == 0
        v.take_off(2.0)
        v.run(2.0)
        hud = v.wait(v.gcs, lambda m: m.get_type() == "VFR_HUD")
        assert 25 <= hud.throttle <= 45, hud.throttle


def _north_east(v: Live, n: float, e: float) -> tuple[int, int]:
    """degE7 of the point (n, e) m from home."""
    lat, lon, _ = v.core.estimator.projection.to_geodetic(n, e, 0.0)
    return round(lat * 1e7), round(lon * 1e7)


def _pos(v: Live) -> tuple[float, float, float]:
    return v.core.estimator.position


def test_do_reposition_holds_at_the_new_point(plant):
    """PX4 (Commander.cpp, navigator_main.cpp VEHICLE_CMD_DO_REPOSITION): in the air, Hold at
    the commanded lat/lon/alt (QGC's "go to location"; COMMAND_INT x/y degE7)."""
    with Live(plant) as v:
        v.take_off(2.0)
        x, y = _north_east(v, 4.0, -3.0)
        ack = v.command_int(mavlink.MAV_CMD_DO_REPOSITION,
                            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                            (-1, mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, math.nan),
                            x, y, 3.0)
        assert ack.result == ACCEPTED
        assert v.core.status().mode == FlightMode.AUTO_LOITER

        def there() -> bool:
            p = _pos(v)
            return math.hypot(p[0] - 4.0, p[1] + 3.0) < 0.3 and abs(p[2] + 3.0) < 0.3
        assert v.run(20.0, there)


def test_do_reposition_flies_at_its_ground_speed_or_mpc_xy_cruise(plant):
    """PX4 v1.15 navigator_main.cpp (VEHICLE_CMD_DO_REPOSITION): param1 > 0 is the triplet's
    cruising_speed, else -1; FlightTaskAuto.cpp (_evaluateTriplets) flies that speed, or
    MPC_XY_CRUISE (5 m/s) without one, either capped at MPC_XY_VEL_MAX (12 m/s)."""
    with Live(plant) as v:
        v.take_off(2.0)
        for speed, n, top in ((2.0, 15.0, 2.0), (-1.0, 0.0, 5.0)):
            x, y = _north_east(v, n, 0.0)
            ack = v.command_int(mavlink.MAV_CMD_DO_REPOSITION,
                                mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                (speed, mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0,
                                 math.nan), x, y, 2.0)
            assert ack.result == ACCEPTED
            fastest = [0.0]

            def there(n=n, fastest=fastest) -> bool:
                u = v.core.estimator.velocity
                fastest[0] = max(fastest[0], math.hypot(u[0], u[1]))
                p = _pos(v)
                return math.hypot(p[0] - n, p[1]) < 0.5 and math.hypot(u[0], u[1]) < 0.3
            assert v.run(30.0, there)
            print(f"\nreposition at param1 {speed:g}: fastest {fastest[0]:.2f} m/s")
            assert top - 0.6 < fastest[0] < top + 0.4


def test_do_reposition_on_the_ground_is_denied(plant):
    with Live(plant) as v:
        assert v.run(10.0, lambda: v.core.status().armable)
        x, y = _north_east(v, 4.0, 0.0)
        ack = v.command_int(mavlink.MAV_CMD_DO_REPOSITION,
                            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, (-1, 1, 0, math.nan),
                            x, y, 3.0)
        assert ack.result == mavlink.MAV_RESULT_DENIED


def test_set_position_target_global_int_in_offboard(plant):
    """PX4 mavlink_receiver.cpp handle_message_set_position_target_global_int: lat/lon degE7
    and the altitude of the frame (relative here) as a position setpoint in offboard."""
    with Live(plant) as v:
        v.take_off(2.0)
        x, y = _north_east(v, -3.0, 2.0)
        sp = mavlink.MAVLink_set_position_target_global_int_message(
            0, 1, 1, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0b0000_1111_1111_1000, x, y,
            2.5, 0, 0, 0, 0, 0, 0, 0, 0)
        for _ in range(3):
            v.api.send(sp)
            v.run(0.1)
        v.api.send(mavlink.MAVLink_command_long_message(
            1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0))
        done = []

        def there() -> bool:
            if len(done) % 10 == 0:
                v.api.send(sp)  # keep the stream alive (COM_OF_LOSS_T)
            done.append(1)
            p = _pos(v)
            return math.hypot(p[0] + 3.0, p[1] - 2.0) < 0.3 and abs(p[2] + 2.5) < 0.3
        assert v.run(20.0, there)
        assert v.core.status().mode == FlightMode.OFFBOARD


def test_manual_control_flies_posctl_and_rc_override_too(plant):
    """PX4 mavlink_receiver.cpp handle_message_manual_control (x forward, z throttle 0..1000)
    in POSCTL: full forward stick flies north at MPC_VEL_MANUAL; centred sticks hold.
    RC_CHANNELS_OVERRIDE (MAVProxy `rc`) maps channels 1-4 as PX4 SITL's RC_MAP. As PX4
    v1.15 (commander UserModeIntention, rcAndDataLinkCheck.cpp, failsafe.cpp): armed, POSCTL
    is refused without manual input; input lost in POSCTL: NAV_RCL_ACT (2: Return)."""
    with Live(plant) as v:
        v.take_off(2.0)
        v.gcs.send(mavlink.MAVLink_command_long_message(
            1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 3, 0, 0, 0, 0, 0))  # POSCTL
        ack = v.wait(v.gcs, lambda m: m.get_type() == "COMMAND_ACK")
        assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED  # no manual input yet
        v.gcs.send(mavlink.MAVLink_manual_control_message(1, 0, 0, 500, 0, 0))
        v.run(0.1)
        v.gcs.send(mavlink.MAVLink_command_long_message(
            1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 3, 0, 0, 0, 0, 0))
        v.run(0.2)
        assert v.core.status().mode == FlightMode.POSCTL
        p0 = _pos(v)
        n = []

        def moved(msg) -> bool:
            if len(n) % 5 == 0:
                v.gcs.send(msg)
            n.append(1)
            return _pos(v)[0] - p0[0] > 3.0
        assert v.run(10.0, lambda: moved(mavlink.MAVLink_manual_control_message(
            1, 1000, 0, 500, 0, 0)))
        assert abs(_pos(v)[1] - p0[1]) < 0.5  # straight north (heading 0)
        v.run(5.0, lambda: moved(mavlink.MAVLink_manual_control_message(1, 0, 0, 500, 0, 0))
              and False)  # centred: brake (MPC_ACC_HOR) and hold
        held = _pos(v)
        # the input goes stale (COM_RC_LOSS_T 0.5 s): NAV_RCL_ACT 2, Return, COM_FAIL_ACT_T
        # (5 s) later; holding meanwhile
        assert v.run(7.0, lambda: v.core.status().mode == FlightMode.AUTO_RTL)
        assert "Manual control lost: Return" in _texts(v)
        assert math.hypot(_pos(v)[0] - held[0], _pos(v)[1] - held[1]) < 1.0
        # RC override: channel 1 (roll) right -> east, back in POSCTL
        rc = mavlink.MAVLink_rc_channels_override_message(1, 1, 2000, 1500, 1500, 1500,
                                                          0, 0, 0, 0)
        v.gcs.send(rc)
        v.run(0.1)
        v.gcs.send(mavlink.MAVLink_command_long_message(
            1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 3, 0, 0, 0, 0, 0))
        e0 = _pos(v)[1]
        n.clear()

        def east() -> bool:
            if len(n) % 5 == 0:
                v.gcs.send(rc)
            n.append(1)
            return _pos(v)[1] - e0 > 3.0
        assert v.run(10.0, east)


def _upload_fence(v: Live, pts: list[tuple[float, float]]) -> None:
    """An inclusion polygon (mission type 1) of (north, east) m from home."""
    items = []
    for k, (n, e) in enumerate(pts):
        x, y = _north_east(v, n, e)
        items.append(mavlink.MAVLink_mission_item_int_message(
            1, 1, k, mavlink.MAV_FRAME_GLOBAL, 5001, 0, 1, len(pts), 0, 0, 0, x, y, 0.0, 1))
    v.gcs.send(mavlink.MAVLink_mission_count_message(1, 1, len(pts), 1))
    for _ in range(len(pts)):
        req = v.wait(v.gcs, lambda m: m.get_type() == "MISSION_REQUEST_INT")
        v.gcs.send(items[req.seq])
    ack = v.wait(v.gcs, lambda m: m.get_type() == "MISSION_ACK")
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and ack.mission_type == 1


def _texts(v: Live) -> list[str]:
    return [t.text for t in v.gcs.of("STATUSTEXT")]


def test_geofence_breach_runs_gf_action_hold(plant):
    """PX4 geofence.cpp / navigator: leaving the uploaded inclusion polygon triggers GF_ACTION
    (2: Hold) once, with a message. Flown out with the sticks in POSCTL (a reposition out of
    the fence is not flown at all: the next test). COM_RCL_EXCEPT 2: Hold stays Hold when the
    sticks stop (PX4's default would then run the manual-control-loss Return). Full stick is
    MPC_VEL_MANUAL, 5 m/s here (PX4's 10 m/s stops ~20 m out, past this 6 m fence)."""
    with Live(plant, COM_RCL_EXCEPT=2, MPC_VEL_MANUAL=5.0) as v:
        v.take_off(2.0)
        _upload_fence(v, [(6.0, 6.0), (6.0, -6.0), (-6.0, -6.0), (-6.0, 6.0)])
        v.gcs.send(mavlink.MAVLink_manual_control_message(1, 0, 0, 500, 0, 0))
        v.run(0.1)  # manual input first: PX4 refuses POSCTL without it
        v.gcs.send(mavlink.MAVLink_command_long_message(
            1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 3, 0, 0, 0, 0, 0))  # POSCTL
        n = []

        def breached() -> bool:
            if len(n) % 5 == 0:
                v.gcs.send(mavlink.MAVLink_manual_control_message(1, 1000, 0, 500, 0, 0))
            n.append(1)
            return any("Geofence breached" in t for t in _texts(v))
        assert v.run(20.0, breached)
        v.run(5.0)
        p = _pos(v)
        assert 3.0 < p[0] < 10.0, p  # held near the fence
        assert v.core.status().mode == FlightMode.AUTO_LOITER


def test_reposition_outside_the_geofence_is_not_flown(plant):
    """PX4 v1.15 navigator_main.cpp (DO_REPOSITION, geofence_allows_position): with GF_ACTION
    above warning a reposition outside the fence is ignored with "Reposition is outside
    geofence" (critical); Commander acknowledges the command (ACCEPTED, Hold). Issue 20: 40 m
    outside a 12 m fence was flown until the breach. One inside is flown."""
    with Live(plant) as v:
        v.take_off(2.0)
        _upload_fence(v, [(6.0, 6.0), (6.0, -6.0), (-6.0, -6.0), (-6.0, 6.0)])
        p0 = _pos(v)
        x, y = _north_east(v, 46.0, 0.0)  # 40 m beyond the fence
        ack = v.command_int(mavlink.MAV_CMD_DO_REPOSITION,
                            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, (-1, 1, 0, math.nan),
                            x, y, 2.0)
        assert ack.result == ACCEPTED
        v.run(0.5)
        assert "Reposition is outside geofence" in _texts(v)
        v.run(5.0)
        p = _pos(v)
        assert math.hypot(p[0] - p0[0], p[1] - p0[1]) < 1.0, p  # held where it was
        assert not any("Geofence breached" in t for t in _texts(v))
        assert v.core.status().mode == FlightMode.AUTO_LOITER
        x, y = _north_east(v, 4.0, 0.0)
        assert v.command_int(mavlink.MAV_CMD_DO_REPOSITION,
                             mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, (-1, 1, 0, math.nan),
                             x, y, 2.0).result == ACCEPTED
        assert v.run(15.0, lambda: abs(_pos(v)[0] - 4.0) < 0.3)


def test_do_reposition_without_a_position_keeps_it_and_applies_the_altitude(plant):
    """PX4 v1.15 navigator_main.cpp DO_REPOSITION: lat/lon NaN with an altitude keeps the
    position and applies the altitude; mavlink_receiver.cpp handle_message_command_int:
    x = y = INT32_MAX means NaN ("ignore it"), x = y = 0x7ff80000 ("NAN was by accident sent
    as int") is DENIED. Issue 20: NaN lat/lon with an altitude was DENIED."""
    with Live(plant) as v:
        v.take_off(2.0)
        p0 = _pos(v)
        big = 2**31 - 1
        ack = v.command_int(mavlink.MAV_CMD_DO_REPOSITION,
                            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, (-1, 1, 0, math.nan),
                            big, big, 4.0)
        assert ack.result == ACCEPTED
        assert v.run(15.0, lambda: abs(_pos(v)[2] + 4.0) < 0.2)
        p = _pos(v)
        assert math.hypot(p[0] - p0[0], p[1] - p0[1]) < 0.5, (p0, p)
        home_amsl = v.core.status().home[2]  # COMMAND_LONG: NaN lat/lon, AMSL altitude
        ack = v.command(mavlink.MAV_CMD_DO_REPOSITION, -1, 1, 0, math.nan, math.nan,
                        math.nan, home_amsl + 3.0)
        assert ack.result == ACCEPTED
        assert v.run(15.0, lambda: abs(_pos(v)[2] + 3.0) < 0.2)
        p = _pos(v)
        assert math.hypot(p[0] - p0[0], p[1] - p0[1]) < 0.5, (p0, p)
        nan_bits = 0x7FF80000
        ack = v.command_int(mavlink.MAV_CMD_DO_REPOSITION,
                            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, (-1, 1, 0, math.nan),
                            nan_bits, nan_bits, 4.0)
        assert ack.result == mavlink.MAV_RESULT_DENIED


def _upload(v: Live, items: list) -> int:
    v.gcs.send(mavlink.MAVLink_mission_count_message(1, 1, len(items), 0))
    while True:
        m = v.wait(v.gcs, lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK"))
        if m.get_type() == "MISSION_ACK":
            return m.type
        v.gcs.send(items[m.seq])


def test_mission_non_nav_items_reached_land_start_and_feasibility(plant):
    """PX4 mission.cpp reports DO_* items reached; MAV_CMD_DO_LAND_START jumps to the
    mission's DO_LAND_START (mavlink_mission.cpp marks it); FeasibilityChecker.cpp refuses a
    first waypoint beyond MIS_DIST_1WP at mission start."""
    with Live(plant, MIS_DIST_1WP=50.0) as v:
        assert v.run(10.0, lambda: v.core.status().armable)

        def wp(seq, n, e, alt, cmd=16, p1=0.0, p2=0.0):
            x, y = _north_east(v, n, e)
            return mavlink.MAVLink_mission_item_int_message(
                1, 1, seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, cmd, 0, 1, p1, p2, 0,
                math.nan, x, y, alt, 0)
        far = [wp(0, 80.0, 0.0, 3.0)]
        assert _upload(v, far) == mavlink.MAV_MISSION_ACCEPTED
        ack = v.command(mavlink.MAV_CMD_MISSION_START)
        assert ack.result == mavlink.MAV_RESULT_DENIED
        assert any("first waypoint too far" in t.text for t in v.gcs.of("STATUSTEXT"))
        items = [wp(0, 0.0, 0.0, 3.0, cmd=22),
                 wp(1, 0.0, 0.0, 0.0, cmd=178, p1=1.0, p2=2.0),  # DO_CHANGE_SPEED 2 m/s
                 wp(2, 4.0, 0.0, 3.0),
                 wp(3, 40.0, 0.0, 3.0),  # far away: DO_LAND_START skips it
                 wp(4, 0.0, 0.0, 0.0, cmd=189),  # DO_LAND_START
                 wp(5, 0.0, 2.0, 3.0),
                 wp(6, 0.0, 2.0, 0.0, cmd=21)]
        assert _upload(v, items) == mavlink.MAV_MISSION_ACCEPTED
        assert v.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == ACCEPTED
        assert v.command(mavlink.MAV_CMD_MISSION_START).result == ACCEPTED

        def reached(seq):
            return lambda: any(m.seq == seq for m in v.gcs.of("MISSION_ITEM_REACHED"))
        assert v.run(30.0, reached(2))
        assert any(m.seq == 1 for m in v.gcs.of("MISSION_ITEM_REACHED"))  # the DO item
        assert v.command(mavlink.MAV_CMD_DO_LAND_START).result == ACCEPTED
        assert v.run(40.0, lambda: not v.core.armed)
        seqs = {m.seq for m in v.gcs.of("MISSION_ITEM_REACHED")}
        assert {4, 5, 6} <= seqs and 3 not in seqs
        p = _pos(v)
        assert math.hypot(p[0], p[1] - 2.0) < 1.0 and p[0] < 10.0


def test_mission_and_return_fly_at_mpc_xy_cruise(plant):
    """PX4 v1.15 FlightTaskAuto.cpp (_evaluateTriplets): an auto leg without a cruising speed
    of its own flies MPC_XY_CRUISE (5 m/s), not MPC_XY_VEL_MAX (12 m/s); navigator's mission
    items and RTL set none (mission_block.cpp, rtl_direct.cpp: the navigator's cruising speed,
    -1 unless DO_CHANGE_SPEED). Here MPC_XY_CRUISE 4: a 30 m leg, then Return from 30 m out."""
    with Live(plant, MPC_XY_CRUISE=4.0, RTL_RETURN_ALT=3.0, RTL_DESCEND_ALT=3.0) as v:
        assert v.run(10.0, lambda: v.core.status().armable)
        x, y = _north_east(v, 30.0, 0.0)
        items = [mavlink.MAVLink_mission_item_int_message(
            1, 1, 0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 16, 0, 1, 0.0, 0.0, 0,
            math.nan, x, y, 3.0, 0)]
        assert _upload(v, items) == mavlink.MAV_MISSION_ACCEPTED
        assert v.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == ACCEPTED
        assert v.command(mavlink.MAV_CMD_MISSION_START).result == ACCEPTED
        fastest = [0.0]

        def track(done):
            def f() -> bool:
                u = v.core.estimator.velocity
                fastest[0] = max(fastest[0], math.hypot(u[0], u[1]))
                return done()
            return f
        assert v.run(40.0, track(lambda: any(m.seq == 0 for m in
                                             v.gcs.of("MISSION_ITEM_REACHED"))))
        mission_top = fastest[0]
        fastest[0] = 0.0
        assert v.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == ACCEPTED
        assert v.run(60.0, track(lambda: math.hypot(*_pos(v)[:2]) < 1.0))
        print(f"\nmission leg fastest {mission_top:.2f} m/s, return {fastest[0]:.2f} m/s")
        assert 3.5 < mission_top < 4.4
        assert 3.5 < fastest[0] < 4.4
