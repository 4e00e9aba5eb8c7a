"""The dispatch core of the GCS/API endpoints: two links, a handler per message id, the
vehicle status cache and the operator texts; the microservices plug into it.

`service(time_usec)`, called once per lockstep step, reads the pending datagrams of both links
(bounded: per link at most `max_datagrams` datagrams, `max_messages` messages and `max_bytes`
bytes per call, and no further datagram once `rx_budget_s` of wall time went to input in this
call; what is left waits in the socket, the kernel drops what overflows it, all counted and
reported every REPORT_S wall s as a STATUSTEXT and to `on_report`), hands each message to
the handler its microservice registered, forwards the core's
events (STATUSTEXT, MISSION_ITEM_REACHED), lets each microservice advance its transfers
(`tick`) and sends the telemetry due at sim time `time_usec`. A microservice is a class built
with the core (`Service(endpoints)`) that registers its message handlers with `on()` and its
commands with `endpoints.commands.register()`; each holds its own state. The core imports no
microservice (endpoints.py puts them together).
"""

from __future__ import annotations

import math
import select
import struct
import time
from collections import deque
from collections.abc import Callable
from typing import Protocol

from octo_sitl.autopilot.interface import (
    StatusText,
    VehicleCore,
    VehicleKinematics,
    VehicleStatus,
)
from octo_sitl.mavlink.gcs.ids import MISSION_PLANNER_COMPID, mavlink
from octo_sitl.mavlink.gcs.transport import EndpointStats, Link

_STATUSTEXT_MAX = 200
REPORT_S = 5.0  # wall s between reports of input dropped over budget
_STATUSTEXT_QUEUE = 256

Handler = Callable[[Link, mavlink.MAVLink_message], None]


class Streams(Protocol):
    """What the core needs of the telemetry streams."""

    def send(self) -> None:
        """Append every stream due at the core's `now` to its link's batch."""

    def reschedule(self, now: int) -> None:
        """The sim clock went back: restart every schedule at `now`."""


def finite(*vals: float) -> bool:
    """All values finite."""
    for v in vals:
        if not math.isfinite(v):
            return False
    return True


def f32(v: float) -> float:
    """v as something struct's 'f' packs: finite values beyond float32 become +-inf."""
    if v != v or -3.4e38 < v < 3.4e38:
        return v
    return math.copysign(math.inf, v)


def text(v: object) -> str:
    """A MAVLink char[] field as str (up to the first NUL)."""
    if isinstance(v, bytes | bytearray):
        return bytes(v).split(b"\0", 1)[0].decode("ascii", "replace")
    return str(v).split("\0", 1)[0]


class Dispatch:
    """The dispatch core: two links (GCS "gcs", API "api"), a handler per message id, the
    vehicle status cache, the operator texts and the `service()` loop. `GcsEndpoints`
    (endpoints.py) builds the microservices on it; they plug in through `on()`, `ticks`,
    `event_handlers` and `streams`.
    """

    def __init__(self, core: VehicleCore, *, host: str, gcs_port: int, api_port: int,
                 gcs_local_port: int, api_local_port: int, signing_key: bytes | None,
                 bind_host: str, system_id: int, component_id: int, max_datagrams: int,
                 max_messages: int, max_bytes: int = 1 << 18,
                 rx_budget_s: float = 0.001) -> None:
        if signing_key is not None:
            signing_key = bytes(signing_key)
            if len(signing_key) != 32:
                raise ValueError(f"signing key must be 32 bytes, got {len(signing_key)}")
        if not (1 <= system_id <= 255 and 1 <= component_id <= 255):
            raise ValueError("system and component ids must be in 1..255")
        self.core = core
        self.system_id = system_id
        self.component_id = component_id
        self.max_datagrams = max(1, int(max_datagrams))
        self.max_messages = max(1, int(max_messages))
        self.max_bytes = max(1, int(max_bytes))
        self.rx_budget_s = float(rx_budget_s)
        self.on_report: Callable[[str], None] | None = None  # input-over-budget reports
        self._reported = 0  # drops already reported
        self._last_report = -math.inf
        self._key = signing_key
        self.links: dict[str, Link] = {}
        self.closed = False
        try:
            self.links["gcs"] = Link("gcs", 0, (bind_host, gcs_local_port), (host, gcs_port),
                                     system_id, component_id, signing_key)
            self.links["api"] = Link("api", 1, (bind_host, api_local_port), (host, api_port),
                                     system_id, component_id, signing_key)
        except OSError:
            self.close()
            raise
        self._links = tuple(self.links.values())
        self._poll = select.poll()
        for lk in self._links:
            self._poll.register(lk.fd, select.POLLIN)
        self._rxview = memoryview(bytearray(65536))
        self.now = 0  # sim time of this service(), us
        self.wall = time.monotonic()  # wall time of this service(), s
        self._status: VehicleStatus | None = None
        self._kin: VehicleKinematics | VehicleStatus | None = None
        self._core_kinematics = getattr(core, "kinematics", None)  # optional, cheaper
        self._last_peer_check = self.wall
        self._texts: deque[tuple[int, str]] = deque()
        self._text_id = 0
        self._handlers: dict[int, Handler] = {}
        for mid in (mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_RADIO_STATUS,
                    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME):
            self.on(mid, self._on_ignored)
        self.on(mavlink.MAVLINK_MSG_ID_TIMESYNC, self._on_timesync)
        self.ticks: list[Callable[[], None]] = []  # per service(), before the streams
        self.event_handlers: dict[type, Callable] = {StatusText: self._on_text_event}
        self.streams: Streams | None = None
        # Deterministic lockstep (sim/autopilot_sync.py): the link the latest offboard
        # setpoint came from (set by the offboard service) and, per link, the sim time (us) of the
        # latest state sample sent on it (ATTITUDE + LOCAL_POSITION_NED of one step, by the
        # telemetry streams).
        self.setpoint_link: str | None = None
        self.sample_usec: dict[str, int] = {name: -1 for name in self.links}

    # -- what the microservices use

    def on(self, msg_id: int, handler: Handler) -> None:
        """Route messages `msg_id` to `handler(link, message)` (one handler per id)."""
        if msg_id in self._handlers and self._handlers[msg_id] != self._on_ignored:
            raise ValueError(f"message {msg_id} has a handler already")
        self._handlers[msg_id] = handler

    def for_us(self, lk: Link, m: mavlink.MAVLink_message, mission: bool = False) -> bool:
        """The message targets us (system 0 or ours, component 0, ours or, for the mission
        protocol, the mission planner); counted as wrong_target when not."""
        ts = m.target_system
        tc = m.target_component
        if (ts == 0 or ts == self.system_id) and (
                tc == 0 or tc == self.component_id or (mission and tc == MISSION_PLANNER_COMPID)):
            return True
        lk.stats.wrong_target += 1
        return False

    def vehicle(self) -> VehicleStatus:
        """The core's status, fetched at most once per service() (see `changed`)."""
        s = self._status
        if s is None:
            s = self._status = self.core.status()
        return s

    def kinematic(self) -> VehicleKinematics | VehicleStatus:
        """Time, estimate and mission item as the status has them: the status when fetched
        already in this service(), else the core's `kinematics()` (if it has one)."""
        k = self._status or self._kin
        if k is None:
            f = self._core_kinematics
            k = self._kin = f() if f is not None else self.vehicle()
        return k

    def changed(self) -> None:
        """The core's state changed (a command): fetch the status again when next needed."""
        self._status = self._kin = None

    def emit_all(self, msg: mavlink.MAVLink_message) -> None:
        """Append `msg` to both links' batches."""
        for lk in self._links:
            lk.emit(msg)

    def statustext(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT for both links (sent at the next service())."""
        if len(self._texts) >= _STATUSTEXT_QUEUE:
            self._texts.popleft()
            for lk in self._links:
                lk.stats.dropped += 1
        self._texts.append((max(0, min(7, int(severity))), str(text)))

    @property
    def all_links(self) -> tuple[Link, ...]:
        return self._links

    # -- public API

    def sockets(self) -> list:
        """The links' non-blocking UDP sockets (readable when a datagram is pending)."""
        return [lk.sock for lk in self._links]

    def local_address(self, link: str) -> tuple[str, int]:
        """The (host, port) a link is bound to ("gcs" or "api")."""
        return self.links[link].address()

    @property
    def stats(self) -> EndpointStats:
        """Both links' counters summed."""
        total = EndpointStats()
        for lk in self._links:
            total.add(lk.stats)
        return total

    @property
    def link_stats(self) -> dict[str, EndpointStats]:
        return {name: lk.stats for name, lk in self.links.items()}

    def service(self, time_usec: int) -> None:
        """Handle every pending datagram (bounded), forward the core's events, advance the
        parameter and mission transfers and send the streams due at sim time `time_usec`."""
        if self.closed:
            return
        now = int(time_usec)
        streams = self.streams
        if now < self.now and streams is not None:  # the simulation restarted
            streams.reschedule(now)
        self.now = now
        self.wall = wall = time.monotonic()
        self._status = self._kin = None
        links = self._links
        if self._key is not None:
            for lk in links:
                lk.tick_signing()
        ready = self._poll.poll(0)
        if ready:
            fds = [fd for fd, _ in ready]
            deadline = wall + self.rx_budget_s
            for lk in links:
                if lk.fd in fds:  # (a link without input would only see EAGAIN)
                    lk.receive(self._rxview, self.max_datagrams, self.max_messages,
                               self._deliver, self.max_bytes, deadline)
        events = self.core.drain_events()
        if events:
            self._handle_events(events)
        if self._texts:
            self._send_texts()
        for tick in self.ticks:
            tick()
        if streams is not None:
            streams.send()
        for lk in links:
            if lk.out:
                lk.flush()
        if wall - self._last_peer_check > 1.0:
            self._last_peer_check = wall
            for lk in links:
                lk.expire_peers(wall)
                lk.read_drops()
            if wall - self._last_report >= REPORT_S:
                self._report_drops(wall)

    def _report_drops(self, wall: float) -> None:
        """One STATUSTEXT (and `on_report` line) when input was dropped since the last."""
        st = self.stats
        total = st.dropped + st.truncated + st.kernel_drops
        if total <= self._reported:
            return
        new = total - self._reported
        self._reported = total
        self._last_report = wall
        text = (f"MAVLink input over budget: {new} dropped (total: {st.dropped} messages, "
                f"{st.truncated} datagrams cut, {st.kernel_drops} kernel drops)")
        self.statustext(mavlink.MAV_SEVERITY_WARNING, text)
        if self.on_report is not None:
            self.on_report(text)

    def companion_sample_usec(self) -> int | None:
        """Sim time (us) of the latest state sample sent on the link the offboard setpoints
        come from since its first setpoint: the sample a companion tied to sim time answers
        (-1: none yet; None before any setpoint)."""
        name = self.setpoint_link
        return None if name is None else self.sample_usec.get(name, -1)

    def close(self) -> None:
        """Close both sockets (idempotent)."""
        self.closed = True
        for lk in getattr(self, "links", {}).values():
            lk.close()

    def __enter__(self) -> Dispatch:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- dispatch

    def _deliver(self, lk: Link, m: mavlink.MAVLink_message, addr: tuple[str, int],
                 trusted: bool) -> None:
        st = lk.stats
        if (m.get_srcSystem(), m.get_srcComponent()) == (self.system_id, self.component_id):
            st.ignored += 1  # our own messages echoed by a router
            return
        if trusted:
            lk.heard(addr, self.wall)
        handler = self._handlers.get(m.get_msgId())
        if handler is None:
            st.ignored += 1
            return
        try:
            handler(lk, m)
        except (ValueError, TypeError, OverflowError, struct.error):
            st.invalid += 1

    def _on_ignored(self, lk: Link, m: mavlink.MAVLink_message) -> None:
        lk.stats.ignored += 1

    def _on_timesync(self, lk: Link, m: mavlink.MAVLink_message) -> None:
        if m.tc1 == 0:  # a request: answer with our (sim) clock in ns
            lk.emit(mavlink.MAVLink_timesync_message(self.now * 1000, m.ts1))
        else:
            lk.stats.ignored += 1

    def _handle_events(self, events: list) -> None:
        handlers = self.event_handlers
        for e in events:
            h = handlers.get(type(e))
            if h is not None:
                h(e)

    def _on_text_event(self, e: StatusText) -> None:
        self.statustext(e.severity, e.text)

    def _send_texts(self) -> None:
        for _ in range(min(16, len(self._texts))):
            sev, txt = self._texts.popleft()
            raw = txt.encode("ascii", "replace")[:_STATUSTEXT_MAX]
            if len(raw) <= 50:
                self.emit_all(mavlink.MAVLink_statustext_message(sev, raw, 0, 0))
                continue
            self._text_id = self._text_id % 65535 + 1
            chunks = [raw[k:k + 50] for k in range(0, len(raw), 50)]
            if len(chunks[-1]) == 50:
                chunks.append(b"")
            for seq, chunk in enumerate(chunks):
                self.emit_all(mavlink.MAVLink_statustext_message(
                    sev, chunk, self._text_id, seq))
