"""Deterministic mode of the autopilot runner: each step waits (bounded, wall s) for the
companion's setpoint stamped >= the step's sim time (us) minus the allowed lag, and sim time is
held at the first step until its first setpoint. AutopilotRunner owns one (`runner.sync`)."""

from __future__ import annotations

import select
import threading
import time

from octo_sitl.autopilot.core import AutopilotCore
from octo_sitl.autopilot.interface import FlightMode
from octo_sitl.sim.autopilot_config import STEP_US, AutopilotConfig, Endpoints
from octo_sitl.sim.autopilot_logs import EventLog


class CompanionSync:
    """The runner's waits for the companion, and their counters: `waits` (steps that waited
    for the companion's setpoint), `wait_s` (wall s spent in them), `timeouts`."""

    def __init__(self, config: AutopilotConfig, core: AutopilotCore, log: EventLog,
                 stop: threading.Event) -> None:
        self.config = config
        self.core = core
        self.log = log
        self._stop = stop  # the runner's stop request: waits end at once
        self.waits = 0
        self.wait_s = 0.0
        self.timeouts = 0
        self._suspended: int | None = None  # stamp at the last sync timeout
        self._was_offboard = False  # been in OFFBOARD on this connection
        self._flew_offboard = False  # ... and armed there (a flight the companion flew)

    def new_connection(self) -> None:
        """The plant reconnected: the vehicle was reset, no flight is under way."""
        self._was_offboard = self._flew_offboard = False

    def sync(self, t: int, steps: int, ep: Endpoints) -> None:
        """Wait (bounded) for the companion's setpoint for step t (sim us), the runner's
        `steps`-th, servicing the endpoints `ep` meanwhile."""
        core = self.core
        if core.last_setpoint_stamp_usec < 0:
            # Not on the very first step: until the plant has our first answer it runs its
            # boot phase (sensors paced by the wall clock), after it strict lockstep.
            if self._suspended is None and steps > 0:
                self._wait_for_companion(t, ep)
            return
        if core.commander.mode == FlightMode.OFFBOARD and not self._landed_after_flight():
            self._was_offboard = True
            self._flew_offboard = self._flew_offboard or core.armed
        elif self._was_offboard:
            # handed over (AUTO.LAND, a failsafe), or disarmed after the flight, where PX4's
            # mode after a disarm may be OFFBOARD again: the companion is not flying it
            return
        # The answer to the latest state sample sent to the companion (every step, or at the
        # companion's own setpoint rate: a step without a sample has nothing to wait for).
        sample_of = getattr(ep, "companion_sample_usec", None)
        sample = sample_of() if sample_of is not None else None
        want = (t if sample is None else min(t, sample)) - self.config.sync_lag_steps * STEP_US
        stamp = core.last_setpoint_stamp_usec
        if stamp >= want:
            return
        if self._suspended is not None:
            if stamp <= self._suspended:
                return  # the companion went quiet: no waiting until it sends again
            self._suspended = None
        wait0 = time.monotonic()
        deadline = wait0 + self.config.sync_timeout
        self.waits += 1
        try:
            self._wait_setpoint(t, want, deadline, ep)
        finally:
            self.wait_s += time.monotonic() - wait0

    def _wait_setpoint(self, t: int, want: int, deadline: float, ep: Endpoints) -> None:
        """Service the endpoints until a setpoint stamped >= `want` (bounded by `deadline`,
        wall; then stop waiting until the companion sends again)."""
        core = self.core
        while core.last_setpoint_stamp_usec < want:
            if self._was_offboard and (core.commander.mode != FlightMode.OFFBOARD
                                       or self._landed_after_flight()):
                return  # the command that arrived meanwhile took the vehicle out of OFFBOARD
            left = deadline - time.monotonic()
            if left <= 0 or self._stop.is_set():
                self.timeouts += 1
                self._suspended = core.last_setpoint_stamp_usec
                self.log(f"deterministic mode: no setpoint stamped >= {want} us within "
                         f"{self.config.sync_timeout:g} s wall; not waiting again until the "
                         f"companion sends (sim-time loss handling applies)", t * 1e-6)
                return
            socks = ep.sockets()
            if socks:
                select.select(socks, [], [], min(left, 0.05))
            else:
                time.sleep(min(left, 0.001))
            ep.service(t)

    def _landed_after_flight(self) -> bool:
        """Disarmed after a flight armed in OFFBOARD: nothing to wait for any more."""
        return self._flew_offboard and not self.core.armed

    def _wait_for_companion(self, t: int, ep: Endpoints) -> None:
        """Deterministic mode before the first setpoint: hold sim time at t until the
        companion's first setpoint (bounded by `first_sync_timeout` wall s), answering its
        commands and repeating the heartbeat so that it finds us whenever it starts."""
        core = self.core
        deadline = time.monotonic() + self.config.first_sync_timeout
        next_beat = 0.0
        while core.last_setpoint_stamp_usec < 0:
            now = time.monotonic()
            if now > deadline or self._stop.is_set():
                self.log(f"deterministic mode: no companion setpoint within "
                         f"{self.config.first_sync_timeout:g} s wall; running on", t * 1e-6)
                self._suspended = -1
                return
            if now >= next_beat:
                ep.heartbeat_now()
                next_beat = now + 0.5
            socks = ep.sockets()
            if socks:
                select.select(socks, [], [], min(0.05, deadline - now))
            ep.service(t)
