"""MAV_CMD_INJECT_FAILURE (420): failure injection for testing, as PX4 answers it.

PX4 v1.15: src/modules/mavlink/mavlink_receiver.cpp passes the command on only while
SYS_FAILURE_EN = 1 (else COMMAND_ACK DENIED); src/modules/commander/failure_detector/
FailureInjector.cpp reads param1 the failure unit (101 FAILURE_UNIT_SYSTEM_MOTOR), param2 the
type (0 OK, 1 OFF, ...) and param3 the instance (1..8 = motor, 0 = all), each rounded to the
nearest integer. This module is the protocol only: the vehicle core decides (its
`inject_failure`), and answers which unit and type it supports.
"""

from __future__ import annotations

from octo_sitl.autopilot.interface import CommandResult
from octo_sitl.mavlink.gcs.commands import Commands, Params
from octo_sitl.mavlink.gcs.core import Dispatch
from octo_sitl.mavlink.gcs.ids import mavlink
from octo_sitl.mavlink.gcs.transport import Link


class FailureInjection:
    """Registers MAV_CMD_INJECT_FAILURE with the command protocol."""

    def __init__(self, ep: Dispatch, commands: Commands) -> None:
        self.ep = ep
        commands.register(mavlink.MAV_CMD_INJECT_FAILURE, self._inject)

    def _inject(self, lk: Link, p: Params, frame: int | None,
                follow: list) -> tuple[CommandResult, str]:
        values = p[:3]
        if not all(v == v and abs(v) < 1e6 for v in values):  # NaN or absurd: refuse
            return CommandResult.DENIED, "failure injection: invalid parameters"
        unit, kind, instance = (int(v + 0.5) for v in values)
        inject = getattr(self.ep.core, "inject_failure", None)
        if inject is None:
            return CommandResult.UNSUPPORTED, ""
        return inject(unit, kind, instance)
