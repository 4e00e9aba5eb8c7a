"""MAV_CMD_PREFLIGHT_CALIBRATION (241): the sensor calibration command, as PX4 answers it.

This module is the protocol only: the vehicle core's `calibrate` decides (PX4 v1.15
Commander.cpp, modelled in autopilot/calibration.py) and its "[cal]" progress lines reach the
clients as STATUSTEXT, which QGC's sensor setup and MAVSDK's calibration plugin follow.
"""

from __future__ import annotations

from octo_sitl.autopilot.interface import CommandResult
from octo_sitl.mavlink.gcs.commands import Commands, Params
from octo_sitl.mavlink.gcs.core import Dispatch
from octo_sitl.mavlink.gcs.ids import mavlink
from octo_sitl.mavlink.gcs.transport import Link


class SensorCalibration:
    """Registers MAV_CMD_PREFLIGHT_CALIBRATION with the command protocol."""

    def __init__(self, ep: Dispatch, commands: Commands) -> None:
        self.ep = ep
        commands.register(mavlink.MAV_CMD_PREFLIGHT_CALIBRATION, self._calibrate)

    def _calibrate(self, lk: Link, p: Params, frame: int | None,
                   follow: list) -> tuple[CommandResult, str]:
        calibrate = getattr(self.ep.core, "calibrate", None)
        if calibrate is None:
            return CommandResult.UNSUPPORTED, ""
        return calibrate(tuple(float(v) for v in p[:7]))
