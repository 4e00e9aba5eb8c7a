"""The flight mode after the land detector's disarm, as PX4 v1.15 sets it, seen by a pymavlink
ground station in HEARTBEAT (real UDP sockets; our autopilot flying the real plant over TCP).

PX4 v1.15: src/modules/commander/Commander.cpp `Commander::disarm` calls
`UserModeIntention::onDisarm` (src/modules/commander/UserModeIntention.cpp), which returns the
nav state to `_nav_state_after_disarming`: the last mode the user asked for that does not
prevent arming (AUTO.LAND and AUTO.RTL do), AUTO.LOITER at boot; a completed take-off makes
the intention AUTO.LOITER. So Takeoff -> Hold -> Land -> disarm ends in Hold, and so does a
Return to launch.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink
from test_gcs_live import ACCEPTED, Live, plant  # noqa: F401  (the module fixture)

HOLD = 50593792  # PX4 custom_mode of AUTO.LOITER (main 4, sub 3)
LAND = 100925440  # AUTO.LAND (main 4, sub 6)
RTL = 84148224  # AUTO.RTL (main 4, sub 5)


def _mode(v: Live) -> int:
    """custom_mode of the autopilot's latest HEARTBEAT (1 Hz) received."""
    hbs = [m for m in v.gcs.of("HEARTBEAT") if m.get_srcComponent() == 1]
    return int(hbs[-1].custom_mode) if hbs else -1


def _disarmed_by_land_detector(v: Live, seconds: float) -> None:
    assert v.run(seconds, lambda: not v.core.armed)
    assert any("auto-disarm after landing" in m.text
               for m in v.gcs.of("STATUSTEXT")), [m.text for m in v.gcs.of("STATUSTEXT")]


def test_land_then_auto_disarm_returns_to_hold(plant):  # noqa: F811
    with Live(plant) as v:
        v.take_off(2.0)
        assert v.run(1.5, lambda: _mode(v) == HOLD)  # take-off complete: Hold
        assert v.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 6).result == ACCEPTED
        assert v.run(2.0, lambda: _mode(v) == LAND)
        _disarmed_by_land_detector(v, 30.0)
        v.run(1.5)  # a heartbeat after the disarm
        assert _mode(v) == HOLD  # not LAND: PX4 goes back to the user's Hold
        # and the vehicle can be armed again in it (Land would prevent arming)
        assert v.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == ACCEPTED
        assert v.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == ACCEPTED


def test_return_to_launch_then_auto_disarm_returns_to_hold(plant):  # noqa: F811
    with Live(plant, RTL_RETURN_ALT=3.0) as v:
        v.take_off(2.0)
        assert v.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH).result == ACCEPTED
        assert v.run(2.0, lambda: _mode(v) == RTL)
        _disarmed_by_land_detector(v, 40.0)
        v.run(1.5)
        assert _mode(v) == HOLD
