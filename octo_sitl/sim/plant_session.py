"""One autopilot connection of the plant: its lockstep clock (sample times in us), how it went
(SessionResult) and the mutable state of its lockstep loop."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from pathlib import Path

from octo_sitl.actuators import ActuatorCommand
from octo_sitl.mavlink.simulator_link import SimulatorConnection
from octo_sitl.physics.sensors import Truth
from octo_sitl.sim.plant_log import CsvLog as _CsvLog
from octo_sitl.sim.plant_log import LogRow as _Row


def sample_time_us(n: int, step_us: int = 4000) -> int:
    """time_usec of the plant's n-th sample: step/2 + n step (2000 + 4000 n)."""
    return step_us // 2 + n * step_us


def classify_clock(time_usec: int, step_us: int = 4000) -> str:
    """The autopilot's actuator clock from a non-zero time_usec: 'offset' (PX4: HIL_SENSOR time
    minus the first one), 'exact' (the HIL_SENSOR time itself) or 'any' (unrelated)."""
    if time_usec % step_us == 0:
        return "offset"
    if time_usec % step_us == step_us // 2:
        return "exact"
    return "any"


@dataclass
class SessionResult:
    """How one connection went."""

    peer: str
    steps: int = 0  # physics steps (one per lockstep step)
    answered: int = 0  # steps driven by an actuator message
    sim_time: float = 0.0  # s
    reason: str = ""  # dropped | duration | stall | stopped
    stale: int = 0  # actuator messages that answered an older HIL_SENSOR
    clamped: int = 0  # channel values clamped
    stalls: int = 0
    log_path: Path | None = None
    wall_time: float = 0.0  # s from connection to the end of the session
    stats: dict = field(default_factory=dict)


class _EndSession(Exception):
    """Ends a session; `reason` is dropped | duration | stall | stopped."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclass
class _SessionState:
    """Mutable state of one connection's lockstep loop."""

    wall_connect: float
    n: int = 0  # lockstep steps done
    lockstep: bool = False  # first actuator message seen
    clock: str | None = None  # the autopilot's actuator clock (classify_clock)
    state_interval: int = 0  # HIL_STATE_QUATERNION interval, us (0: off)
    next_state_us: int = 0
    heartbeat_seen: bool = False
    seen_other: set[str] = field(default_factory=set)
    boot_warned: bool = False
    last_answer_wall: float = 0.0
    reported_bad: int = 0
    last_bad_report: int = -10**9
    reported_clamped: int = 0
    last_clamp_report: int = -10**9
    crashes: int = 0  # crashes reported in this session
    contacts: int = 0  # hull contacts with the world's geometry reported in this session
    payload_reported: bool = False  # the payload's pick-up or drop is in the events


@dataclass
class _Lockstep:
    """One session's lockstep loop: its link, state and the step in flight."""

    conn: SimulatorConnection
    stop: threading.Event
    res: SessionResult
    log: _CsvLog | None
    ss: _SessionState
    row: _Row
    boot_wait: float  # wall s per HIL_SENSOR before the first answer
    rows_per_log: int
    max_steps: int | None
    t_us: int = 0  # the pending HIL_SENSOR's time
    sim_t: float = 0.0  # s, its sim time
    truth: Truth | None = None  # the truth it was sampled from
    answer: ActuatorCommand | None = None  # its answer (None: none while booting)
