"""The parameter protocol: PARAM_REQUEST_LIST (paced list download), PARAM_REQUEST_READ,
PARAM_SET -> PARAM_VALUE. PX4: src/modules/mavlink/mavlink_parameters.cpp.

Parameters are PX4's: REAL32 as float, INT32 bytewise in the float field
(MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE, which MAVSDK and QGC assume for PX4).

A PARAM_SET changes the value at once; the parameter file is written deferred and
rate-limited in sim time as PX4's param_autosave does (`ParamStore.autosave`: 300 ms after a
change, at most once per 2 s; src/lib/parameters/parameters.cpp), so 10,000 PARAM_SET cost
a handful of file writes, not 10,000; `flush()` (the endpoints' close) writes what is left.
"""

from __future__ import annotations

import math
import struct

from octo_sitl.autopilot.interface import PARAM_INT32, PARAM_REAL32, Param
from octo_sitl.mavlink.gcs.core import Dispatch, f32, text
from octo_sitl.mavlink.gcs.ids import mavlink
from octo_sitl.mavlink.gcs.transport import Link
from octo_sitl.mavlink.simulator_link import clamp_int

PARAMS_PER_SERVICE = 20  # PARAM_VALUE per link per service() during a list download
_PARAM_VALUE_CRC = mavlink.MAVLink_param_value_message.crc_extra  # 220
_PARAM_VALUE = struct.Struct("<4sHH16sB")
_INT32 = struct.Struct("<i")
_FLOAT = struct.Struct("<f")
_PARAM_RAW = {  # MAV_PARAM_TYPE -> struct decoding the PARAM_SET value bytes (bytewise)
    1: struct.Struct("<B"), 2: struct.Struct("<b"), 3: struct.Struct("<H"),
    4: struct.Struct("<h"), 5: struct.Struct("<I"), 6: _INT32, 9: _FLOAT,
}


class Parameters:
    """PARAM_* for both links; a list download per link, PARAMS_PER_SERVICE per step."""

    def __init__(self, ep: Dispatch) -> None:
        self.ep = ep
        self._names: list[str] = []
        self._cursor = {lk: [0, 0] for lk in ep.all_links}  # [next, end) of the download
        self._m_param = mavlink.MAVLink_message(mavlink.MAVLINK_MSG_ID_PARAM_VALUE,
                                                "PARAM_VALUE")
        ep.on(mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST, self._on_request_list)
        ep.on(mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ, self._on_request_read)
        ep.on(mavlink.MAVLINK_MSG_ID_PARAM_SET, self._on_set)
        self._save_clock = 0.0
        self._save_failed = False
        ep.core.params.autosave(0.0)  # deferred saves from now on (tick() writes them)

    def names(self) -> list[str]:
        """The parameter names in index order."""
        params = self.ep.core.params.params
        if len(self._names) != len(params):
            self._names = list(params)
        return self._names

    def tick(self) -> None:
        """Send the next batch of each link's list download; save the file when due."""
        for lk, cur in self._cursor.items():
            if cur[0] < cur[1]:
                self._send_batch(lk, cur)
        store = self.ep.core.params
        now = self.ep.now * 1e-6
        if now < self._save_clock:  # the simulation restarted: sim time began again
            store.last_save = -math.inf
            if store.dirty:
                store.dirty_since = now
        self._save_clock = now
        try:
            store.autosave(now)
        except OSError as e:  # the values are set; saving is tried again in 2 s
            if not self._save_failed:
                self.ep.statustext(mavlink.MAV_SEVERITY_ERROR, f"parameters not saved: {e}")
            self._save_failed = True
        else:
            self._save_failed = False

    def flush(self) -> None:
        """Write the unsaved parameter changes now (at exit); a failure is reported."""
        try:
            self.ep.core.params.flush()
        except OSError as e:
            self.ep.statustext(mavlink.MAV_SEVERITY_ERROR, f"parameters not saved: {e}")

    def emit(self, lk: Link, p: Param, index: int, count: int) -> None:
        if p.kind == PARAM_INT32:
            value = _INT32.pack(clamp_int(p.value, -2**31, 2**31 - 1))
            kind = PARAM_INT32
        else:
            value = _FLOAT.pack(f32(p.value))
            kind = PARAM_REAL32
        payload = _PARAM_VALUE.pack(value, count, index, p.name.encode("ascii", "replace"), kind)
        lk.emit_raw(self._m_param, _PARAM_VALUE_CRC, payload)

    def _emit_all(self, name: str) -> None:
        names = self.names()
        p = self.ep.core.params.params[name]
        idx = names.index(name)
        for lk in self.ep.all_links:
            self.emit(lk, p, idx, len(names))

    def _on_request_list(self, lk: Link, m: mavlink.MAVLink_message) -> None:
        if not self.ep.for_us(lk, m):
            return
        self._cursor[lk] = [0, len(self.names())]

    def _send_batch(self, lk: Link, cur: list[int]) -> None:
        names = self.names()
        params = self.ep.core.params.params
        count = len(names)
        end = min(cur[1], count, cur[0] + PARAMS_PER_SERVICE)
        for i in range(cur[0], end):
            self.emit(lk, params[names[i]], i, count)
        cur[0] = end
        if end >= count:
            cur[0] = cur[1] = 0

    def _on_request_read(self, lk: Link, m: mavlink.MAVLink_message) -> None:
        ep = self.ep
        if not ep.for_us(lk, m):
            return
        names = self.names()
        params = ep.core.params.params
        idx = int(m.param_index)
        if idx >= 0:
            if idx >= len(names):
                lk.stats.invalid += 1
                return
            name = names[idx]
        else:
            name = text(m.param_id)
            if name not in params:
                lk.stats.invalid += 1
                ep.statustext(mavlink.MAV_SEVERITY_WARNING, f"unknown parameter {name}")
                return
            idx = names.index(name)
        self.emit(lk, params[name], idx, len(names))

    def _on_set(self, lk: Link, m: mavlink.MAVLink_message) -> None:
        ep = self.ep
        if not ep.for_us(lk, m):
            return
        name = text(m.param_id)
        store = ep.core.params
        if name not in store.params:
            lk.stats.invalid += 1
            ep.statustext(mavlink.MAV_SEVERITY_WARNING, f"unknown parameter {name}")
            return
        raw = bytes(m._msgbuf[10:14] if m._msgbuf[0] == 0xFD else m._msgbuf[6:10])
        raw = raw.ljust(4, b"\0")
        dec = _PARAM_RAW.get(int(m.param_type))
        if dec is None:
            lk.stats.invalid += 1
            ep.statustext(mavlink.MAV_SEVERITY_WARNING,
                          f"{name}: parameter type {int(m.param_type)} not supported")
            self._emit_all(name)
            return
        value = dec.unpack(raw[:dec.size])[0]
        try:
            store.set(name, float(value))
        except ValueError as e:
            lk.stats.invalid += 1
            ep.statustext(mavlink.MAV_SEVERITY_WARNING, f"param set rejected: {e}")
        except OSError as e:  # the value is set, persisting it failed
            ep.statustext(mavlink.MAV_SEVERITY_ERROR, f"parameters not saved: {e}")
        self._emit_all(name)
