"""MAV_CMD_INJECT_FAILURE for motors, as PX4 v1.15 takes it (SYS_FAILURE_EN gate; unit 101,
type OK/OFF, instance 1..8 or 0): over MAVLink to the GCS endpoints (real sockets on
127.0.0.1), and in our autopilot flying the plant, where an OFF motor's output goes to 0 in
HIL_ACTUATOR_CONTROLS and the plant's rotor runs down to its minimum speed."""

from __future__ import annotations

import math

import pytest
from gcs_helpers import FakeCore, Harness
from px4_helpers import PlantThread
from pymavlink.dialects.v20 import common as mavlink
from test_autopilot_core import Flight

from octo_sitl.autopilot.interface import CommandResult, FlightMode
from octo_sitl.physics import dynamics as dyn
from octo_sitl.sim.plant_runner import PlantConfig

MOTOR, OK, OFF = 101, 0, 1


class _InjectableCore(FakeCore):
    """The test core with a failure-injection entry that records what it was asked."""

    def __init__(self) -> None:
        super().__init__()
        self.asked: list[tuple[int, int, int]] = []

    def inject_failure(self, unit: int, kind: int, instance: int):
        self.asked.append((unit, kind, instance))
        return CommandResult.ACCEPTED, ""


def _ack(h: Harness, *params: float) -> int:
    start = len(h.gcs.inbox)
    h.gcs.send(mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_INJECT_FAILURE, 0, *params, 0, 0, 0, 0))
    m = h.wait(h.gcs, lambda m: m.get_type() == "COMMAND_ACK"
               and m.command == mavlink.MAV_CMD_INJECT_FAILURE, start=start)
    return m.result


def test_inject_failure_over_mavlink_reaches_the_core_rounded():
    core = _InjectableCore()
    h = Harness(core)
    try:
        assert _ack(h, 101.2, 0.6, 2.9) == mavlink.MAV_RESULT_ACCEPTED
        assert core.asked == [(MOTOR, OFF, 3)]
        assert _ack(h, float("nan"), 1, 1) == mavlink.MAV_RESULT_DENIED
        assert core.asked == [(MOTOR, OFF, 3)]
    finally:
        h.ep.close()
        h.gcs.close()
        h.api.close()


@pytest.fixture(scope="module")
def clean_plant():
    p = PlantThread(PlantConfig(noise=False, write_log=False))
    yield p
    p.stop()


def test_motor_off_in_flight_stops_that_rotor_in_the_plant(clean_plant):
    with Flight(clean_plant) as f:
        f.take_off(2.0)
        core = f.core
        assert core.params.get("SYS_FAILURE_EN") == 1  # PX4 SITL's (init.d-posix/rcS)
        core.params.set("SYS_FAILURE_EN", 0)
        assert core.inject_failure(MOTOR, OFF, 3)[0] == CommandResult.DENIED  # SYS_FAILURE_EN 0
        core.params.set("SYS_FAILURE_EN", 1)
        assert core.inject_failure(MOTOR, 2, 3)[0] == CommandResult.UNSUPPORTED  # stuck
        assert core.inject_failure(MOTOR, OFF, 9)[0] == CommandResult.DENIED
        assert core.inject_failure(MOTOR, OFF, 3) == (CommandResult.ACCEPTED, "")
        plant = clean_plant.runner.plant
        w_min = clean_plant.runner.airframe.rotor_speed_min
        assert f.run(1.0, lambda: plant.s[dyn.ROTOR + 2] < 1.05 * w_min)
        assert any("motor 3 off" in t for t in f.texts())
        assert plant.s[dyn.ROTOR + 3] > 5 * w_min  # the others still fly
        assert core.inject_failure(MOTOR, OK, 0)[0] == CommandResult.ACCEPTED
        assert f.run(1.0, lambda: plant.s[dyn.ROTOR + 2] > 5 * w_min)


def test_gps_off_in_flight_lands_blind(clean_plant):
    """MAVSDK's failure_injection: SYS_FAILURE_EN 1, GPS OFF (unit 4, instance 0) in Hold.
    PX4 v1.15 SITL accepts it (simulation/simulator_mavlink/SimulatorMavlink.cpp blocks the
    GPS publication); without a position the commander's failsafe lands on the barometer's
    height and a dead-reckoned horizontal estimate (commander/failsafe/framework.cpp mode
    fallback to Land/Descend) and the land detector disarms. Descend
    (flight_mode_manager/tasks/Descend/FlightTaskDescend.cpp) sinks at MPC_LAND_SPEED from any
    height (not at MPC_Z_VEL_MAX_DN above MPC_LAND_ALT2 as Land) and stays level. GPS OK
    restores the fix."""
    with Flight(clean_plant) as f:
        f.take_off(8.0)
        core = f.core
        assert core.params.get("SYS_FAILURE_EN") == 1  # PX4 SITL's (init.d-posix/rcS)
        core.params.set("SYS_FAILURE_EN", 0)
        assert core.inject_failure(4, OFF, 0)[0] == CommandResult.DENIED  # SYS_FAILURE_EN 0
        core.params.set("SYS_FAILURE_EN", 1)
        assert core.inject_failure(4, 2, 0)[0] == CommandResult.UNSUPPORTED  # stuck
        start = f.truth()[0]
        assert core.inject_failure(4, OFF, 0) == (CommandResult.ACCEPTED, "")
        t_off = f.t
        # the position stays valid EKF2_NOAID_TOUT (5 s; PX4 v1.15.4's ULog: 18.1 -> 23.1 s)
        assert f.run(8.0, lambda: core.status().mode == FlightMode.AUTO_LAND)
        assert 4.9 < f.t - t_off < 6.0, f.t - t_off
        assert any("GPS lost" in t for t in f.texts())
        sink = []
        f.run(4.0, lambda: sink.append(f.truth()[1][2]) and False)
        land_speed = core.params.get("MPC_LAND_SPEED")
        assert -f.truth()[0][2] > 5.0  # still above MPC_LAND_ALT2 (5 m)
        assert abs(sum(sink[-100:]) / len(sink[-100:]) - land_speed) < 0.15, sink[-1]
        assert f.run(30.0, lambda: not core.status().armed), "landed and disarmed"
        end = f.truth()[0]
        drift = math.dist(start[:2], end[:2])
        print(f"\nGPS off at 8 m: blind land, {drift:.2f} m from where it started")
        assert drift < 3.0 and not f.crashed()
        assert core.inject_failure(4, OK, 0)[0] == CommandResult.ACCEPTED
        assert f.run(3.0, lambda: core.estimator.position_valid)
