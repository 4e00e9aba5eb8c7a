"""Component metadata: REQUEST_MESSAGE(COMPONENT_METADATA, 397) answers with the `mftp://` URI
of `component_general.json.xz`, which points to our parameter metadata
(`parameters.json.xz`, PX4's parameter JSON schema: name, type, default, units, min, max,
descriptions, group), both served by our MAVLink FTP. PX4:
src/modules/mavlink/streams/COMPONENT_METADATA.hpp (URI
mftp://etc/extras/component_general.json.xz) and src/lib/component_information/.

COMPONENT_METADATA is in MAVLink's common.xml but not in this pymavlink's dialect: it is packed
by hand (fields time_boot_ms u32, file_crc u32, uri char[100]; CRC extra 182). `file_crc` and
each `fileCrc` are the CRC-32 (zlib, as PX4's crc32part) of the uncompressed JSON.

The files describe the parameter definitions (names, types, defaults, bounds, texts), which
change only when a parameter is defined, not when one is set: each JSON and each compressed
file is built once per definition set and cached (~10 ms to build and compress), so neither
PARAM_SET nor FTP requests rebuild them.
"""

from __future__ import annotations

import json
import lzma
import math
import re
import struct
import zlib

from octo_sitl.autopilot.interface import PARAM_INT32, Param
from octo_sitl.mavlink.gcs.core import Dispatch
from octo_sitl.mavlink.gcs.ftp import Ftp
from octo_sitl.mavlink.gcs.ids import mavlink
from octo_sitl.mavlink.gcs.telemetry import Telemetry
from octo_sitl.mavlink.gcs.transport import Link, extra_crc

COMPONENT_METADATA = 397
COMPONENT_METADATA_CRC = 182
GENERAL_PATH = "etc/extras/component_general.json.xz"
PARAMETERS_PATH = "etc/extras/parameters.json.xz"
COMP_METADATA_TYPE_PARAMETER = 1  # COMP_METADATA_TYPE
_PAYLOAD = struct.Struct("<II100s")
# the units a parameter's description ends with (", m/s"), as PX4's parameter files name them
_UNITS = frozenset({"m", "m/s", "m/s^2", "m/s^3", "s", "ms", "deg", "deg/s", "mAh", "ohm", "V",
                    "A", "%", "Hz", "rad", "rad/s", "N m", "N"})
_TAIL = re.compile(r",\s*([^,()]+?)\s*(\(.*\))?$")


def units_of(description: str) -> str:
    """The unit a description ends with ("take-off climb rate, m/s" -> "m/s"), else ""."""
    m = _TAIL.search(description)
    if m and m.group(1) in _UNITS:
        return m.group(1)
    return ""


def parameter_json(params: dict[str, Param]) -> bytes:
    """PX4's parameter metadata JSON (parameters.json) of a parameter set."""
    out = []
    for p in params.values():
        desc = p.description or p.name
        default = p.default if math.isfinite(p.default) else p.value
        entry: dict = {
            "name": p.name,
            "type": "Int32" if p.kind == PARAM_INT32 else "Float",
            "default": int(default) if p.kind == PARAM_INT32 else default,
            "group": p.name.split("_", 1)[0],
            "shortDesc": desc.split(",", 1)[0][:80],
            "longDesc": desc,
        }
        units = units_of(desc)
        if units:
            entry["units"] = units
        for key, v in (("min", p.minimum), ("max", p.maximum)):
            if math.isfinite(v):
                entry[key] = int(v) if p.kind == PARAM_INT32 else v
        if p.kind != PARAM_INT32:
            entry["decimalPlaces"] = 3
        out.append(entry)
    return json.dumps({"version": 1, "scope": "Firmware", "parameters": out},
                      indent=1).encode()


class ComponentMetadata:
    """COMPONENT_METADATA on request and the metadata files on FTP."""

    def __init__(self, ep: Dispatch, telemetry: Telemetry, ftp: Ftp) -> None:
        self.ep = ep
        self._m = mavlink.MAVLink_message(COMPONENT_METADATA, "COMPONENT_METADATA")
        extra_crc(COMPONENT_METADATA, COMPONENT_METADATA_CRC)
        telemetry.requestable[COMPONENT_METADATA] = self.emit
        self._memo: dict[str, tuple[object, bytes, int]] = {}  # name -> (version, json, crc)
        self.builds = 0  # JSON documents built
        ftp.files.add(GENERAL_PATH, lambda: lzma.compress(self.general_json()), self.version)
        ftp.files.add(PARAMETERS_PATH, lambda: lzma.compress(self.parameters_json()),
                      self.version)

    def version(self) -> object:
        """What the metadata depends on: the parameter definitions (their names, in order)."""
        params = self.ep.core.params.params
        return (id(params), len(params), tuple(params))

    def _json(self, name: str, build) -> tuple[bytes, int]:
        v = self.version()
        memo = self._memo.get(name)
        if memo is None or memo[0] != v:
            self.builds += 1
            data = build()
            memo = self._memo[name] = (v, data, zlib.crc32(data) & 0xFFFFFFFF)
        return memo[1], memo[2]

    def parameters_json(self) -> bytes:
        return self._json("parameters", lambda: parameter_json(self.ep.core.params.params))[0]

    def general_json(self) -> bytes:
        """component_general.json: where the parameter metadata is, with its CRC."""
        return self._json("general", self._general)[0]

    def _general(self) -> bytes:
        crc = self._json("parameters", lambda: parameter_json(self.ep.core.params.params))[1]
        return json.dumps({"version": 1, "metadataTypes": [
            {"type": COMP_METADATA_TYPE_PARAMETER, "uri": f"mftp://{PARAMETERS_PATH}",
             "fileCrc": crc}]}, indent=1).encode()

    def emit(self, lk: Link) -> None:
        """COMPONENT_METADATA (the answer to REQUEST_MESSAGE 397)."""
        crc = self._json("general", self._general)[1]
        payload = _PAYLOAD.pack((self.ep.now // 1000) & 0xFFFFFFFF, crc,
                                f"mftp://{GENERAL_PATH}".encode())
        lk.emit_raw(self._m, COMPONENT_METADATA_CRC, payload)
