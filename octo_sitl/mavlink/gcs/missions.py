"""The mission protocol (upload, download, clear, set current; MISSION_CURRENT and
MISSION_ITEM_REACHED) for missions, the geofence and rally points (mission types 0, 1, 2),
and the mission commands (MISSION_START, DO_PAUSE_CONTINUE, DO_SET_MISSION_CURRENT,
DO_LAND_START). PX4: src/modules/mavlink/mavlink_mission.cpp.

As PX4 v1.15.4 (measured: mavlink_tests/test_px4_compare.py): an upload of an unknown
mission type is refused with MAV_MISSION_NO_SPACE (PX4 has no storage for it; count 0:
ACCEPTED), a download of one answers MISSION_COUNT 0 and a request of its items a
MAV_MISSION_ERROR ack; an item of another type than the transfer's aborts it with
MAV_MISSION_ERROR. Safer than PX4 (v1.15.4 accepts them): an item whose latitude is outside
+-90 deg or longitude outside +-180 deg (global frames, items with a position) aborts the
upload with MAV_MISSION_INVALID_PARAM5_X / PARAM6_Y. The geofence and rally points go to the
core's `set_geofence` / `set_rally` when it has them (else they are only stored here).

The retry and the timeout of a transfer need both sim and wall time to elapse, so neither a
fast nor a slow simulation breaks a transfer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from octo_sitl.autopilot.interface import (
    CommandResult,
    FlightMode,
    MissionItem,
    VehicleStatus,
)
from octo_sitl.mavlink.gcs.commands import Commands
from octo_sitl.mavlink.gcs.core import Dispatch, f32
from octo_sitl.mavlink.gcs.ids import MISSION_CURRENT, mavlink
from octo_sitl.mavlink.gcs.telemetry import Telemetry
from octo_sitl.mavlink.gcs.transport import Link
from octo_sitl.mavlink.simulator_link import clamp_int

MISSION_MAX_ITEMS = 1000
MISSION_RETRY_US = 250_000  # PX4 MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT
MISSION_TIMEOUT_US = 5_000_000  # PX4 MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT
MISSION_RETRIES = 5
GLOBAL_FRAMES = frozenset({0, 3, 5, 6, 10, 11})  # MAV_FRAME_GLOBAL* (x, y in degE7)
MISSION, FENCE, RALLY = 0, 1, 2  # MAV_MISSION_TYPE
TYPES = (MISSION, FENCE, RALLY)
# commands whose x, y are a position (checked against +-90 / +-180 deg at upload)
POSITION_COMMANDS = frozenset({16, 17, 18, 19, 21, 22, 31, 189, 5000, 5001, 5002, 5003, 5004,
                               5100})
_RESULTS = {CommandResult.ACCEPTED: mavlink.MAV_MISSION_ACCEPTED,
            CommandResult.DENIED: mavlink.MAV_MISSION_DENIED,
            CommandResult.UNSUPPORTED: mavlink.MAV_MISSION_UNSUPPORTED}


@dataclass
class _Upload:
    """A mission upload in progress (we request items from the partner)."""

    link: Link
    sysid: int
    compid: int
    count: int
    items: list[MissionItem]
    last_rx: tuple[int, float]  # (sim us, wall s) of the last item / count
    last_req: tuple[int, float]
    retries: int = 0
    mtype: int = MISSION


@dataclass
class _Download:
    """A mission download in progress (the partner requests items from us)."""

    link: Link
    sysid: int
    compid: int
    items: list[MissionItem]
    last_rx: tuple[int, float]
    mtype: int = MISSION


class Missions:
    """Mission transfers, MISSION_CURRENT / MISSION_ITEM_REACHED and mission commands."""

    def __init__(self, ep: Dispatch, commands: Commands, telemetry: Telemetry) -> None:
        self.ep = ep
        self._upload: _Upload | None = None
        self._download: _Download | None = None
        self._last_reached = -1
        self._reached_at = 0
        self._resends = {lk: 0 for lk in ep.all_links}
        self._last_current = -2
        self.stored: dict[int, list[MissionItem]] = {FENCE: [], RALLY: []}
        on = ep.on
        on(mavlink.MAVLINK_MSG_ID_MISSION_COUNT, self._on_count)
        on(mavlink.MAVLINK_MSG_ID_MISSION_ITEM_INT, self._on_item)
        on(mavlink.MAVLINK_MSG_ID_MISSION_ITEM, self._on_item)
        on(mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_LIST, self._on_request_list)
        on(mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_INT, self._on_request)
        on(mavlink.MAVLINK_MSG_ID_MISSION_REQUEST, self._on_request)
        on(mavlink.MAVLINK_MSG_ID_MISSION_ACK, self._on_ack)
        on(mavlink.MAVLINK_MSG_ID_MISSION_CLEAR_ALL, self._on_clear_all)
        on(mavlink.MAVLINK_MSG_ID_MISSION_SET_CURRENT, self._on_set_current)
        self.telemetry = telemetry
        telemetry.builders[MISSION_CURRENT] = self.mission_current
        telemetry.after_stream[MISSION_CURRENT] = self._repeat_reached
        reg = commands.register
        reg(mavlink.MAV_CMD_MISSION_START, lambda lk, p, frame, follow: ep.core.start_mission())
        reg(mavlink.MAV_CMD_DO_PAUSE_CONTINUE, self._cmd_pause_continue)
        reg(mavlink.MAV_CMD_DO_SET_MISSION_CURRENT, self._cmd_set_current)
        reg(mavlink.MAV_CMD_DO_LAND_START, self._cmd_land_start)

    # -- per service()

    def tick(self) -> None:
        """Transfer retries and timeouts; MISSION_CURRENT on every change (as PX4)."""
        ep = self.ep
        if self._upload is not None or self._download is not None:
            self._timeouts()
        if self.telemetry.any_due(ep.now):
            cur = ep.kinematic().mission_current
            if cur != self._last_current:
                self._last_current = cur
                self.emit_current_all()

    def reached(self, seq: int) -> None:
        """The core reached item `seq`: MISSION_ITEM_REACHED now and with the next few
        MISSION_CURRENT."""
        seq = max(0, min(65535, int(seq)))
        self._last_reached = seq
        self._reached_at = self.ep.now
        for lk in self._resends:
            self._resends[lk] = 3
        self.ep.emit_all(mavlink.MAVLink_mission_item_reached_message(seq))

    def _repeat_reached(self, lk: Link) -> None:
        if self._resends[lk] > 0 and self.ep.now > self._reached_at:
            self._resends[lk] -= 1  # repeat the last reached item a few times
            lk.emit(mavlink.MAVLink_mission_item_reached_message(self._last_reached))

    def mission_current(self, s: VehicleStatus) -> mavlink.MAVLink_message:
        """MISSION_CURRENT as PX4 v1.15.4 sends it (measured, its flight with our plant):
        mission_state MISSION_STATE_UNKNOWN (0) whatever the state, which MAVSDK's mission
        progress relies on (with a state it reports the state, not the items reached)."""
        count = max(0, int(s.mission_count))
        seq = max(0, min(65535, int(s.mission_current)))
        in_mission = s.mode == FlightMode.AUTO_MISSION
        return mavlink.MAVLink_mission_current_message(
            seq, count if count > 0 else 65535, mavlink.MISSION_STATE_UNKNOWN,
            1 if in_mission else 2)

    def emit_current_all(self) -> None:
        ep = self.ep
        ep.changed()
        s = ep.vehicle()
        self._last_current = s.mission_current
        ep.emit_all(self.mission_current(s))

    # -- commands

    def _cmd_pause_continue(self, lk: Link, p: tuple, frame: int | None,
                            follow: list) -> tuple[CommandResult, str]:
        if p[0] == 0.0:
            return self.ep.core.set_mode(int(FlightMode.AUTO_LOITER))
        if p[0] == 1.0:
            return self.ep.core.set_mode(int(FlightMode.AUTO_MISSION))
        return CommandResult.DENIED, "pause/continue: param1 must be 0 or 1"

    def _cmd_set_current(self, lk: Link, p: tuple, frame: int | None,
                         follow: list) -> tuple[CommandResult, str]:
        if not (math.isfinite(p[0]) and 0 <= p[0] < 65535):
            return CommandResult.DENIED, "mission current: bad sequence number"
        res = self.ep.core.set_current_mission_item(int(p[0]))
        if res[0] == CommandResult.ACCEPTED:
            follow.append(self.emit_current_all)
        return res

    def _cmd_land_start(self, lk: Link, p: tuple, frame: int | None,
                        follow: list) -> tuple[CommandResult, str]:
        """MAV_CMD_DO_LAND_START: continue the mission at its landing sequence."""
        start = getattr(self.ep.core, "start_landing", None)
        if start is None:
            return CommandResult.UNSUPPORTED, ""
        res = start()
        if res[0] == CommandResult.ACCEPTED:
            follow.append(self.emit_current_all)
        return res

    # -- the protocol

    def _ack(self, lk: Link, sysid: int, compid: int, result: int,
             mission_type: int = 0) -> None:
        lk.emit(mavlink.MAVLink_mission_ack_message(sysid, compid, result, mission_type))

    def _request_item(self, up: _Upload, seq: int) -> None:
        up.link.emit(mavlink.MAVLink_mission_request_int_message(up.sysid, up.compid, seq,
                                                                 up.mtype))
        up.last_req = (self.ep.now, self.ep.wall)

    def items(self, mtype: int) -> list[MissionItem]:
        """The stored items of a mission type."""
        return list(self.ep.core.mission()) if mtype == MISSION else list(
            self.stored.get(mtype, []))

    def _on_count(self, lk: Link, m: mavlink.MAVLink_message) -> None:
        ep = self.ep
        if not ep.for_us(lk, m, mission=True):
            return
        sysid, compid = m.get_srcSystem(), m.get_srcComponent()
        mtype = int(getattr(m, "mission_type", 0))
        count = int(m.count)
        if mtype not in TYPES:  # PX4: room for 0 items of an unknown type
            lk.stats.unsupported += int(count > 0)
            self._ack(lk, sysid, compid, mavlink.MAV_MISSION_ACCEPTED if count == 0
                      else mavlink.MAV_MISSION_NO_SPACE, mtype)
            return
        up = self._upload
        if up is not None and (up.link is not lk or (up.sysid, up.compid) != (sysid, compid)):
            self._ack(lk, sysid, compid, mavlink.MAV_MISSION_ERROR, mtype)
            ep.statustext(mavlink.MAV_SEVERITY_WARNING, "mission upload busy, rejected")
            return
        self._download = None
        if count > MISSION_MAX_ITEMS:
            self._upload = None
            self._ack(lk, sysid, compid, mavlink.MAV_MISSION_NO_SPACE, mtype)
            return
        if count == 0:
            self._upload = None
            self._store(lk, sysid, compid, [], mtype)
            return
        stamp = (ep.now, ep.wall)
        self._upload = _Upload(lk, sysid, compid, count, [], stamp, stamp, mtype=mtype)
        self._request_item(self._upload, 0)

    def _on_item(self, lk: Link, m: mavlink.MAVLink_message) -> None:
        if not self.ep.for_us(lk, m, mission=True):
            return
        up = self._upload
        if up is None or up.link is not lk or (up.sysid, up.compid) != (
                m.get_srcSystem(), m.get_srcComponent()):
            lk.stats.ignored += 1
            return
        if int(getattr(m, "mission_type", 0)) != up.mtype:  # PX4: error, transfer over
            self._upload = None
            self._ack(lk, up.sysid, up.compid, mavlink.MAV_MISSION_ERROR, up.mtype)
            return
        seq = int(m.seq)
        expected = len(up.items)
        if seq != expected:  # a duplicate or out of order: ask again for the one we need
            self._request_item(up, expected)
            return
        frame = int(m.frame)
        if m.get_msgId() == mavlink.MAVLINK_MSG_ID_MISSION_ITEM:  # float x, y
            scale = 1e7 if frame in GLOBAL_FRAMES else 1e4
            x = clamp_int(m.x * scale, -2**31, 2**31 - 1)
            y = clamp_int(m.y * scale, -2**31, 2**31 - 1)
        else:
            x, y = int(m.x), int(m.y)
        bad = _coordinates_invalid(frame, int(m.command), x, y)
        if bad:
            self._upload = None
            self._ack(lk, up.sysid, up.compid, bad, up.mtype)
            self.ep.statustext(mavlink.MAV_SEVERITY_CRITICAL, f"Mission item {seq}: "
                               f"{'latitude' if bad == _BAD_LAT else 'longitude'} out of "
                               f"range, upload rejected")
            return
        up.items.append(MissionItem(seq, frame, int(m.command), float(m.param1),
                                    float(m.param2), float(m.param3), float(m.param4), x, y,
                                    float(m.z), bool(m.autocontinue)))
        up.last_rx = (self.ep.now, self.ep.wall)
        up.retries = 0
        if len(up.items) < up.count:
            self._request_item(up, len(up.items))
            return
        self._upload = None
        self._store(lk, up.sysid, up.compid, up.items, up.mtype)

    def _store(self, lk: Link, sysid: int, compid: int, items: list[MissionItem],
               mtype: int = MISSION) -> None:
        ep = self.ep
        if mtype == MISSION:
            res, reason = ep.core.set_mission(items)
        else:
            setter = getattr(ep.core, "set_geofence" if mtype == FENCE else "set_rally", None)
            res, reason = setter(items) if setter is not None else (CommandResult.ACCEPTED, "")
            if res == CommandResult.ACCEPTED:
                self.stored[mtype] = list(items)
        result = _RESULTS.get(res, mavlink.MAV_MISSION_ERROR)
        self._ack(lk, sysid, compid, result, mtype)
        if mtype != MISSION:
            if reason and result != mavlink.MAV_MISSION_ACCEPTED:
                ep.statustext(mavlink.MAV_SEVERITY_CRITICAL, reason)
            return
        if result == mavlink.MAV_MISSION_ACCEPTED:
            self._last_reached = -1
            for k in self._resends:
                self._resends[k] = 0
            self.emit_current_all()
        elif reason:
            ep.statustext(mavlink.MAV_SEVERITY_CRITICAL, reason)

    def _on_request_list(self, lk: Link, m: mavlink.MAVLink_message) -> None:
        ep = self.ep
        if not ep.for_us(lk, m, mission=True):
            return
        sysid, compid = m.get_srcSystem(), m.get_srcComponent()
        mtype = int(getattr(m, "mission_type", 0))
        items = self.items(mtype)  # an unknown type: none (PX4: count 0, then an error)
        lk.emit(mavlink.MAVLink_mission_count_message(sysid, compid, len(items), mtype))
        self._download = _Download(lk, sysid, compid, items, (ep.now, ep.wall), mtype)

    def _on_request(self, lk: Link, m: mavlink.MAVLink_message) -> None:
        ep = self.ep
        if not ep.for_us(lk, m, mission=True):
            return
        down = self._download
        if down is None or down.link is not lk or (down.sysid, down.compid) != (
                m.get_srcSystem(), m.get_srcComponent()):
            lk.stats.ignored += 1  # PX4 silently ignores requests outside a transfer too
            return
        if int(getattr(m, "mission_type", 0)) != down.mtype:
            lk.stats.ignored += 1  # PX4: "Unexpected mission type", ignored
            return
        seq = int(m.seq)
        if not 0 <= seq < len(down.items):
            self._download = None
            self._ack(lk, down.sysid, down.compid, mavlink.MAV_MISSION_ERROR, down.mtype)
            return
        down.last_rx = (ep.now, ep.wall)
        it = down.items[seq]
        mt = down.mtype
        current = 1 if mt == MISSION and seq == ep.vehicle().mission_current else 0
        int_mode = m.get_msgId() != mavlink.MAVLINK_MSG_ID_MISSION_REQUEST
        frame = readback_frame(it.frame, int_mode) if mt in (MISSION, FENCE) else it.frame
        if not int_mode:
            scale = 1e-7 if it.frame in GLOBAL_FRAMES else 1e-4
            lk.emit(mavlink.MAVLink_mission_item_message(
                down.sysid, down.compid, seq, frame, it.command, current, int(it.autocontinue),
                it.param1, it.param2, it.param3, it.param4, it.x * scale, it.y * scale, it.z, mt))
        else:
            lk.emit(mavlink.MAVLink_mission_item_int_message(
                down.sysid, down.compid, seq, frame, it.command, current, int(it.autocontinue),
                f32(it.param1), f32(it.param2), f32(it.param3), f32(it.param4), it.x, it.y,
                f32(it.z), mt))

    def _on_ack(self, lk: Link, m: mavlink.MAVLink_message) -> None:
        if not self.ep.for_us(lk, m, mission=True):
            return
        src = (m.get_srcSystem(), m.get_srcComponent())
        down = self._download
        if down is not None and down.link is lk and (down.sysid, down.compid) == src:
            self._download = None
        up = self._upload
        if (up is not None and up.link is lk and (up.sysid, up.compid) == src
                and m.type == mavlink.MAV_MISSION_OPERATION_CANCELLED):
            self._upload = None

    def _on_clear_all(self, lk: Link, m: mavlink.MAVLink_message) -> None:
        if not self.ep.for_us(lk, m, mission=True):
            return
        sysid, compid = m.get_srcSystem(), m.get_srcComponent()
        mtype = int(getattr(m, "mission_type", 0))
        if mtype == mavlink.MAV_MISSION_TYPE_ALL:
            self._upload = self._download = None
            for t in (FENCE, RALLY):
                setter = getattr(self.ep.core, "set_geofence" if t == FENCE else "set_rally",
                                 None)
                if setter is not None:
                    setter([])
                self.stored[t] = []
            self._store(lk, sysid, compid, [], MISSION)
            return
        if mtype not in TYPES:
            self._ack(lk, sysid, compid, mavlink.MAV_MISSION_ACCEPTED, mtype)
            return
        self._upload = None
        self._download = None
        self._store(lk, sysid, compid, [], mtype)

    def _on_set_current(self, lk: Link, m: mavlink.MAVLink_message) -> None:
        ep = self.ep
        if not ep.for_us(lk, m, mission=True):
            return
        res, reason = ep.core.set_current_mission_item(int(m.seq))
        if res == CommandResult.ACCEPTED:
            self.emit_current_all()
        elif reason:
            ep.statustext(mavlink.MAV_SEVERITY_CRITICAL, reason)

    def _timeouts(self) -> None:
        ep = self.ep
        now, wall = ep.now, ep.wall
        up = self._upload
        if up is not None:
            if (now - up.last_rx[0] > MISSION_TIMEOUT_US
                    and wall - up.last_rx[1] > MISSION_TIMEOUT_US * 1e-6) or (
                    up.retries >= MISSION_RETRIES):
                self._upload = None
                self._ack(up.link, up.sysid, up.compid, mavlink.MAV_MISSION_OPERATION_CANCELLED,
                          up.mtype)
                ep.statustext(mavlink.MAV_SEVERITY_WARNING, "mission upload timed out")
            elif (now - up.last_req[0] > MISSION_RETRY_US
                  and wall - up.last_req[1] > MISSION_RETRY_US * 1e-6):
                up.retries += 1
                self._request_item(up, len(up.items))
        down = self._download
        if down is not None and (now - down.last_rx[0] > MISSION_TIMEOUT_US
                                 and wall - down.last_rx[1] > MISSION_TIMEOUT_US * 1e-6):
            self._download = None


_BAD_LAT = mavlink.MAV_MISSION_INVALID_PARAM5_X
_BAD_LON = mavlink.MAV_MISSION_INVALID_PARAM6_Y


def readback_frame(frame: int, int_mode: bool) -> int:
    """The MAV_FRAME a downloaded item carries, as PX4 v1.15.4's mavlink_mission.cpp (it keeps
    only "altitude relative or not"; measured, test_px4_compare.py): a global frame comes back
    as GLOBAL_INT (5) / GLOBAL_RELATIVE_ALT_INT (6) in MISSION_ITEM_INT, as GLOBAL (0) /
    GLOBAL_RELATIVE_ALT (3) in MISSION_ITEM; other frames as uploaded. Mission and fence items
    (a fence vertex uploaded in frame 0 comes back in frame 5: measured)."""
    if frame in (0, 5):
        return 5 if int_mode else 0
    if frame in (3, 6):
        return 6 if int_mode else 3
    return frame


def _coordinates_invalid(frame: int, command: int, x: int, y: int) -> int:
    """MAV_MISSION_INVALID_PARAM5_X / _PARAM6_Y for a position outside +-90 / +-180 deg
    (global frames, commands with a position), else 0."""
    if frame not in GLOBAL_FRAMES or command not in POSITION_COMMANDS:
        return 0
    if not -900_000_000 <= x <= 900_000_000:
        return _BAD_LAT
    if not -1_800_000_000 <= y <= 1_800_000_000:
        return _BAD_LON
    return 0
