"""MAVSDK's own `examples/offboard_position_ned.py` flow flies our autopilot and real PX4.

The example (MAVSDK-Python): arm on the ground, send ONE position setpoint (0, 0, 0, yaw 0),
`offboard.start()` at once, then four targets ((0,0,-5,0°), (5,0,-5,90°), (5,10,-5,90°),
(0,10,0,180°): climb, fly, turn, descend to the ground), then `offboard.stop()` (Hold). The
example ends there, armed: neither PX4 nor ours detects a landing under an offboard position
setpoint on the ground, so the test then lands (`action.land()`) and waits for the disarm.
PX4 v1.15.4 accepts the start because its offboard check (commander HealthAndArmingChecks/checks/
offboardCheck.cpp) only asks that the latest setpoint be younger than COM_OF_LOSS_T; MAVSDK
then streams the setpoint at 20 Hz (wall clock).

The same calls, through a real MAVSDK (native binding) on real UDP sockets, against
`octo-sitl plant` + `octo-sitl autopilot` and against `octo-sitl px4` (plant + real PX4 v1.15.4).
The example sleeps a fixed time per leg; here each leg instead waits (bounded) until the
vehicle is there, which asserts more. The plants run at 2x real time (MAVSDK's 20 Hz stream is
then 10 Hz of sim time; COM_OF_LOSS_T is 1 s of sim time).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

import pytest
from real_px4 import OurSitl, Px4Sitl, px4_instance

mavsdk = pytest.importorskip("mavsdk")
from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.offboard import Offboard, PositionNedYaw  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, Telemetry  # noqa: E402

SPEED = 2.0
TIMEOUT = 90.0  # wall s for a leg or a state: generous for a loaded machine
LEGS = [PositionNedYaw(0.0, 0.0, -5.0, 0.0), PositionNedYaw(5.0, 0.0, -5.0, 90.0),
        PositionNedYaw(5.0, 10.0, -5.0, 90.0), PositionNedYaw(0.0, 10.0, 0.0, 180.0)]


def _until(cond: Callable[[], bool], what: str, timeout: float = TIMEOUT,
           alive: Callable[[], str] = lambda: "") -> None:
    deadline = time.monotonic() + timeout
    ev = threading.Event()
    while not cond():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out waiting for {what}; {alive()}")
        ev.wait(0.05)


def offboard_position_ned(api_port: int, tail: Callable[[], str]) -> dict[str, object]:
    """MAVSDK's example flow; returns what was seen (asserting along the way)."""
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    m = Mavsdk(cfg)
    seen: dict[str, object] = {}
    try:
        assert m.add_any_connection(f"udpin://127.0.0.1:{api_port}").name == "SUCCESS"
        system = m.first_autopilot(TIMEOUT)
        assert system is not None, f"MAVSDK found no autopilot; {tail()}"
        telemetry, action, offboard = Telemetry(system), Action(system), Offboard(system)
        _until(lambda: telemetry.health().is_global_position_ok
               and telemetry.health().is_home_position_ok and telemetry.health().is_armable,
               "global position, home and armable", alive=tail)
        action.arm()
        offboard.set_position_ned(PositionNedYaw(0.0, 0.0, 0.0, 0.0))
        try:
            offboard.start()
        except Exception as e:  # noqa: BLE001 - the example's OffboardError branch
            pytest.fail(f"offboard.start() after one setpoint refused: {e}; {tail()}")
        _until(lambda: telemetry.flight_mode() == FlightMode.OFFBOARD, "OFFBOARD", alive=tail)
        errors = []
        for leg in LEGS:
            offboard.set_position_ned(leg)

            def there(leg: PositionNedYaw = leg) -> bool:
                p = telemetry.position_velocity_ned().position
                yaw = telemetry.attitude_euler().yaw_deg
                dyaw = (yaw - leg.yaw_deg + 180.0) % 360.0 - 180.0
                return (math.dist((p.north_m, p.east_m, p.down_m),
                                  (leg.north_m, leg.east_m, leg.down_m)) < 0.5
                        and abs(dyaw) < 5.0)

            _until(there, f"leg {leg}", alive=tail)
            p = telemetry.position_velocity_ned().position
            errors.append(math.dist((p.north_m, p.east_m, p.down_m),
                                    (leg.north_m, leg.east_m, leg.down_m)))
        offboard.stop()  # PX4 goes to Hold
        _until(lambda: telemetry.flight_mode() == FlightMode.HOLD, "Hold after offboard.stop()",
               alive=tail)
        seen["in_air_at_the_end"] = telemetry.in_air()
        # the example ends here, armed on the ground (a position setpoint on the ground
        # does not trigger PX4's land detector); a user then lands:
        action.land()
        _until(lambda: not telemetry.armed(), "auto-disarm after land()", alive=tail)
        seen["errors"] = errors
        seen["is_active"] = offboard.is_active()
    finally:
        m.destroy()
        cfg.destroy()
    return seen


def test_offboard_example_on_our_autopilot(tmp_path):
    with px4_instance() as n, OurSitl(tmp_path / "ours", n,
                                      plant_args=["--speed", str(SPEED)]) as sitl:
        seen = offboard_position_ned(sitl.api_port, sitl.tail)
    assert seen["is_active"] is False
    assert max(seen["errors"]) < 0.5


def test_offboard_example_on_real_px4(px4_build, tmp_path):
    with px4_instance() as n, Px4Sitl(px4_build, tmp_path / "px4", n,
                                      args=["--speed", str(SPEED)]) as sitl:
        sitl.wait_console("Ready for takeoff")
        seen = offboard_position_ned(sitl.api_port, sitl.tail)
    assert seen["is_active"] is False
    assert max(seen["errors"]) < 0.5
