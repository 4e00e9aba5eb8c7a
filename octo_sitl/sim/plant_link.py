"""The plant's side of the simulator link (SPEC §7): waiting for the HIL_ACTUATOR_CONTROLS that
answers each HIL_SENSOR (stale answers told apart by time_usec, us), and answering the
autopilot's commands, heartbeats and SET_MESSAGE_INTERVAL. Mixed into PlantRunner."""

from __future__ import annotations

import math
import threading
import time

from octo_sitl.actuators import ActuatorCommand
from octo_sitl.mavlink.simulator_link import (
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_UNSUPPORTED,
    MSG_ID_HIL_STATE_QUATERNION,
    CommandRequest,
    Heartbeat,
    LinkClosed,
    LinkEvent,
    MessageIntervalRequest,
    OtherMessage,
    SimulatorConnection,
)
from octo_sitl.sim.plant_session import (
    SessionResult,
    _EndSession,
    _SessionState,
    classify_clock,
    sample_time_us,
)

DEFAULT_STATE_INTERVAL_US = 5000  # SET_MESSAGE_INTERVAL param2 = 0 ("default rate")



class PlantLinkMixin:
    """PlantRunner's handling of the autopilot's messages (uses its config, events, _stopping)."""

    def _wait_answer(self, conn: SimulatorConnection, stop: threading.Event,
                     res: SessionResult, ss: _SessionState, t_us: int, sim_t: float,
                     boot_wait: float) -> ActuatorCommand | None:
        """Handle the autopilot's messages until the HIL_ACTUATOR_CONTROLS answering the
        HIL_SENSOR at t_us (None: still booting and `boot_wait` is over)."""
        c, ev = self.config, self.events
        sent_wall = time.monotonic()
        stalled = False
        while True:
            if self._stopping(stop):
                raise _EndSession("stopped")
            if ss.lockstep:
                timeout = 0.05
            else:
                left = sent_wall + boot_wait - time.monotonic()
                if left <= 0:
                    return None
                timeout = min(left, 0.05)
            try:
                e = conn.next_event(timeout)
            except LinkClosed as err:
                raise self._dropped(str(err), sim_t, t_us,
                                    "waiting for HIL_ACTUATOR_CONTROLS") from None
            if e is None:
                now = time.monotonic()
                if ss.lockstep and not stalled and now - sent_wall >= c.stall_timeout:
                    stalled = True
                    res.stalls += 1
                    ev.emit("stall", f"no HIL_ACTUATOR_CONTROLS for {now - sent_wall:.1f} s "
                                     f"(wall) after HIL_SENSOR time_usec={t_us} (sim t = "
                                     f"{sim_t:.3f} s, step {ss.n}); last message from the "
                                     f"autopilot: {conn.last_received_name}, last answer "
                                     f"{now - ss.last_answer_wall:.1f} s ago; "
                                     + ("exiting" if c.on_stall == "exit" else "still waiting"),
                            sim_t)
                    if c.on_stall == "exit":
                        raise _EndSession("stall")
                elif (not ss.lockstep and not ss.boot_warned
                      and now - ss.wall_connect >= c.boot_warn_after):
                    ss.boot_warned = True
                    ev.emit("warning", f"no HIL_ACTUATOR_CONTROLS yet "
                                       f"{now - ss.wall_connect:.0f} s (wall) after "
                                       f"connecting; is the autopilot a lockstep PX4 SITL?",
                            sim_t)
                continue
            if isinstance(e, ActuatorCommand):
                if self._answers(e, res, ss, t_us, sim_t):
                    if stalled:
                        ev.emit("resumed", f"autopilot answered after "
                                           f"{time.monotonic() - sent_wall:.1f} s (wall)", sim_t)
                    return e
            else:
                self._on_message(conn, e, ss, t_us, sim_t)

    def _answers(self, e: ActuatorCommand, res: SessionResult, ss: _SessionState, t_us: int,
                 sim_t: float) -> bool:
        """Whether `e` answers the pending HIL_SENSOR at t_us (else it is stale)."""
        ev = self.events
        step_us = self.config.step_us
        if not ss.lockstep:
            ss.lockstep = True
            ev.emit("lockstep", f"first HIL_ACTUATOR_CONTROLS (time_usec={e.time_usec}, mode "
                                f"{e.mode}) after {ss.n + 1} HIL_SENSOR; strict lockstep from "
                                f"now on", sim_t)
        tu = e.time_usec
        if ss.clock is None and tu != 0:
            ss.clock = classify_clock(tu, step_us)
            ev.emit("clock", f"autopilot actuator clock: {ss.clock} (time_usec={tu} while "
                             f"HIL_SENSOR {t_us} pending)", sim_t)
        if tu == 0 or ss.clock == "any":
            return True
        if tu >= (t_us if ss.clock == "exact" else t_us - sample_time_us(0, step_us)):
            return True
        res.stale += 1
        if res.stale == 1:
            ev.emit("stale", f"ignored HIL_ACTUATOR_CONTROLS time_usec={tu} (answers an older "
                             f"HIL_SENSOR; pending {t_us})", sim_t)
        return False

    def _on_message(self, conn: SimulatorConnection, e: LinkEvent, ss: _SessionState,
                    t_us: int, sim_t: float) -> None:
        """Commands, heartbeats and other messages from the autopilot."""
        ev = self.events
        if isinstance(e, MessageIntervalRequest):
            interval = self._message_interval(conn, e, sim_t)
            if interval is not None:
                ss.state_interval = interval
                ss.next_state_us = t_us + self.config.step_us
        elif isinstance(e, CommandRequest):
            self._ack(conn, e.command, MAV_RESULT_UNSUPPORTED, e.source_system,
                      e.source_component)
            ev.emit("command", f"COMMAND_LONG {e.command} from {e.source_system}/"
                               f"{e.source_component}: unsupported", sim_t)
        elif isinstance(e, Heartbeat):
            if not ss.heartbeat_seen:
                ss.heartbeat_seen = True
                ev.emit("heartbeat", f"HEARTBEAT from {e.source_system}/{e.source_component} "
                                     f"(autopilot {e.autopilot}, type {e.vehicle_type})", sim_t)
        elif isinstance(e, OtherMessage) and e.name not in ss.seen_other:
            ss.seen_other.add(e.name)
            ev.emit("ignored", f"ignoring {e.name} messages from the autopilot", sim_t)

    def _dropped(self, why: str, sim_t: float, t_us: int, doing: str) -> _EndSession:
        """Log a dropped connection; returns the exception that ends the session."""
        self.events.emit("dropped", f"connection dropped ({why}) while {doing}; last HIL_SENSOR "
                                    f"time_usec={t_us} (sim t = {sim_t:.3f} s)", sim_t)
        return _EndSession("dropped")

    def _ack(self, conn: SimulatorConnection, command: int, result: int, sysid: int,
             compid: int) -> None:
        try:
            conn.send_ack(command, result, sysid, compid)
        except LinkClosed:
            pass  # the drop is noticed by the next receive

    def _message_interval(self, conn: SimulatorConnection, e: MessageIntervalRequest,
                          sim_t: float) -> int | None:
        """Honour SET_MESSAGE_INTERVAL for HIL_STATE_QUATERNION; returns the new interval
        (us, 0 = off) or None when the request changes nothing."""
        cmd = 511
        mid, interval = e.message_id, e.interval_us
        ok = math.isfinite(mid) and mid == int(mid) and math.isfinite(interval)
        if ok and int(mid) == MSG_ID_HIL_STATE_QUATERNION and (interval > 0 or interval in
                                                               (0.0, -1.0)):
            if interval == -1.0:
                new = 0
                what = "off"
            else:
                us = DEFAULT_STATE_INTERVAL_US if interval == 0.0 else interval
                new = max(1, int(round(us)))
                what = f"every {new} us"
            self._ack(conn, cmd, MAV_RESULT_ACCEPTED, e.source_system, e.source_component)
            self.events.emit("interval", f"HIL_STATE_QUATERNION {what} (SET_MESSAGE_INTERVAL "
                                         f"from {e.source_system}/{e.source_component})", sim_t)
            return new
        self._ack(conn, cmd, MAV_RESULT_DENIED, e.source_system, e.source_component)
        self.events.emit("interval", f"denied SET_MESSAGE_INTERVAL(message {mid!r}, interval "
                                     f"{interval!r} us): only HIL_STATE_QUATERNION (115) is "
                                     f"configurable", sim_t)
        return None
