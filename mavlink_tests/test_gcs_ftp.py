"""MAVLink FTP and component metadata of the fake autopilot, with pymavlink's MAVLink FTP
client (`pymavlink.mavftp.MAVFTP`, the client MAVProxy's ftp module is built on) over real UDP
sockets. The endpoints are serviced in sim time by a thread (the client blocks).

PX4 behaviour followed: src/modules/mavlink/mavlink_ftp.cpp (NAK FileNotFound for a missing
path, EOF past the end, sessions, burst read ending in NAK EOF) and
src/modules/mavlink/streams/COMPONENT_METADATA.hpp (URI
mftp://etc/extras/component_general.json.xz).
"""

from __future__ import annotations

import io
import json
import lzma
import os
import socket
import struct
import threading
import time
import zlib

import pytest

os.environ.setdefault("MAVLINK20", "1")
from gcs_helpers import STEP_US, FakeCore  # noqa: E402
from pymavlink import mavftp, mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from octo_sitl.mavlink.gcs import ftp as F  # noqa: E402
from octo_sitl.mavlink.gcs_endpoint import GcsEndpoints  # noqa: E402


def _free_udp() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Served:
    """GcsEndpoints on a FakeCore, serviced by a thread every ~1 ms wall (4 ms sim), and a
    pymavlink connection listening where the GCS link sends."""

    def __init__(self, tmp_path) -> None:
        self.core = FakeCore(tmp_path / "params.json")
        port = _free_udp()
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                               source_component=190)
        self.ep = GcsEndpoints(self.core, gcs_port=port, api_port=_free_udp(),
                               gcs_local_port=0, api_local_port=0)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        hb = self.conn.wait_heartbeat(timeout=10)
        assert hb is not None, "no heartbeat from the endpoints"

    def _run(self) -> None:
        t = 0
        while not self._stop.is_set():
            t += STEP_US
            self.core.t = t
            self.ep.service(t)
            time.sleep(0.001)

    def ftp(self) -> mavftp.MAVFTP:
        return mavftp.MAVFTP(self.conn, 1, 1)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)
        self.ep.close()
        self.conn.close()


@pytest.fixture
def served(tmp_path):
    s = Served(tmp_path)
    yield s
    s.close()


def _get(client: mavftp.MAVFTP, path: str) -> tuple[int, bytes | None]:
    """Download `path` with the client's burst read: (FtpError code, bytes or None)."""
    got: list[bytes] = []

    def keep(fh: io.BytesIO | None) -> None:  # None: the transfer failed
        if fh is not None:
            got.append(fh.read())

    client.cmd_get([path], callback=keep)
    ret = client.process_ftp_reply("OpenFileRO", timeout=10)
    return ret.error_code, (got[0] if got else None)


def test_list_directory_root_and_subdirectory(served):
    client = served.ftp()
    ret = client.cmd_list(["/"])
    assert ret.error_code == mavftp.FtpError.Success
    assert [(e.name, e.is_dir) for e in client.list_result] == [("etc", True)]
    ret = client.cmd_list(["/etc/extras"])
    assert ret.error_code == mavftp.FtpError.Success
    names = {e.name: e for e in client.list_result if not e.is_dir}
    assert set(names) == {"component_general.json.xz", "parameters.json.xz"}
    assert all(e.size_b > 0 for e in names.values())


def test_missing_file_and_directory_get_file_not_found(served):
    """What MAVProxy asks first (ArduPilot's @PARAM/param.pck) gets the NAK at once."""
    client = served.ftp()
    code, data = _get(client, "@PARAM/param.pck?withdefaults=1")
    assert code == mavftp.FtpError.FileNotFound and data is None
    r = _raw_ftp(served, _req(7, 0, F.OP_OPEN_RO, b"@PARAM/param.pck?withdefaults=1"))
    assert struct.unpack_from("<H", r)[0] == 8 and r[3] == F.RSP_NAK and r[12] == 10
    assert client.cmd_list(["/nope"]).error_code == mavftp.FtpError.FileNotFound


def test_open_and_burst_read_the_metadata_files(served):
    client = served.ftp()
    code, general = _get(client, "/etc/extras/component_general.json.xz")
    assert code == mavftp.FtpError.Success
    doc = json.loads(lzma.decompress(general))
    (entry,) = doc["metadataTypes"]
    assert entry["type"] == 1 and entry["uri"] == "mftp://etc/extras/parameters.json.xz"
    code, params = _get(client, entry["uri"][len("mftp://"):])
    assert code == mavftp.FtpError.Success
    raw = lzma.decompress(params)
    assert zlib.crc32(raw) == entry["fileCrc"]
    by_name = {p["name"]: p for p in json.loads(raw)["parameters"]}
    assert set(by_name) == set(served.core.params.params)
    alt = by_name["MIS_TAKEOFF_ALT"]
    assert alt["type"] == "Float" and alt["default"] == 2.5 and alt["max"] == 100.0
    assert by_name["NAV_DLL_ACT"]["type"] == "Int32"
    assert client.cmd_crc(["/etc/extras/parameters.json.xz"]).error_code == 0


def _raw_ftp(served, payload: bytes) -> bytes:
    """One FTP request by hand; the reply's payload."""
    conn = served.conn
    conn.mav.file_transfer_protocol_send(0, 1, 1, list(payload.ljust(251, b"\0")))
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        m = conn.recv_match(type="FILE_TRANSFER_PROTOCOL", blocking=True, timeout=1)
        if m is not None:
            return bytes(m.payload)
    raise AssertionError("no FTP reply")


def _req(seq: int, session: int, opcode: int, data: bytes = b"", offset: int = 0) -> bytes:
    return struct.pack("<HBBBBBxI", seq, session, opcode, len(data), 0, 0, offset) + data


def test_sessions_read_eof_reset_and_error_codes(served):
    hdr = struct.Struct("<HBBBBBxI")
    path = b"etc/extras/component_general.json.xz"
    r = _raw_ftp(served, _req(10, 0, F.OP_OPEN_RO, path))
    seq, session, op, size, req, _, _ = hdr.unpack_from(r)
    assert (seq, op, req, size) == (11, F.RSP_ACK, F.OP_OPEN_RO, 4)
    length = struct.unpack_from("<I", r, 12)[0]
    r = _raw_ftp(served, _req(11, session, F.OP_READ, offset=0))
    assert hdr.unpack_from(r)[2] == F.RSP_ACK and hdr.unpack_from(r)[3] == min(239, length)
    r = _raw_ftp(served, _req(12, session, F.OP_READ, offset=length))
    assert hdr.unpack_from(r)[2] == F.RSP_NAK and r[12] == F.ERR_EOF
    r = _raw_ftp(served, _req(13, session + 7, F.OP_READ))
    assert r[12] == F.ERR_SESSION
    r = _raw_ftp(served, _req(14, 0, 99))
    assert hdr.unpack_from(r)[2] == F.RSP_NAK and r[12] == F.ERR_UNKNOWN
    r = _raw_ftp(served, _req(15, 0, F.OP_CREATE, b"x.txt"))
    assert r[12] == F.ERR_ERRNO and r[13] == 30  # EROFS: read-only
    for k in range(F.MAX_SESSIONS - 1):
        assert _raw_ftp(served, _req(20 + k, 0, F.OP_OPEN_RO, path))[3] == F.RSP_ACK
    r = _raw_ftp(served, _req(30, 0, F.OP_OPEN_RO, path))
    assert r[12] == F.ERR_NO_SESSIONS
    assert _raw_ftp(served, _req(31, 0, F.OP_RESET))[3] == F.RSP_ACK
    assert _raw_ftp(served, _req(32, 0, F.OP_OPEN_RO, path))[3] == F.RSP_ACK  # free again
    r = _raw_ftp(served, _req(33, 0, F.OP_OPEN_RO, b"../etc/passwd"))
    assert r[12] == F.ERR_NOT_FOUND


class ComponentMetadataMessage(mavlink.MAVLink_message):
    """COMPONENT_METADATA (397) from MAVLink's common.xml, which this pymavlink lacks: enough
    of a pymavlink message class for its parser (fields as the XML defines them)."""

    id = 397
    msgname = "COMPONENT_METADATA"
    fieldnames = ["time_boot_ms", "file_crc", "uri"]
    ordered_fieldnames = ["time_boot_ms", "file_crc", "uri"]
    fieldtypes = ["uint32_t", "uint32_t", "char"]
    fielddisplays_by_name: dict = {}
    fieldenums_by_name: dict = {}
    fieldunits_by_name: dict = {}
    native_format = bytearray(b"<IIc")
    orders = [0, 1, 2]
    lengths = [1, 1, 1]
    array_lengths = [0, 0, 100]
    crc_extra = 182
    unpacker = struct.Struct("<II100s")
    instance_field = None
    instance_offset = -1

    def __init__(self, time_boot_ms: int, file_crc: int, uri: bytes) -> None:
        super().__init__(397, "COMPONENT_METADATA")
        self._fieldnames = self.fieldnames
        self._instance_field = None
        self._instance_offset = -1
        self.time_boot_ms, self.file_crc = time_boot_ms, file_crc
        self.uri = uri.split(b"\0", 1)[0].decode("ascii", "replace")


def test_component_metadata_request_answers_an_mftp_uri(served, monkeypatch):
    """REQUEST_MESSAGE(COMPONENT_METADATA 397) -> ACK and COMPONENT_METADATA with the URI
    PX4 names (COMPONENT_METADATA.hpp) and the CRC-32 of component_general.json; the file is
    readable over our FTP and lists the OCT_* parameters with units, ranges, descriptions."""
    monkeypatch.setitem(mavutil.mavlink.mavlink_map, 397, ComponentMetadataMessage)
    conn = served.conn
    conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 397, 0, 0, 0, 0, 0, 0)
    ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=10)
    assert ack is not None and ack.command == mavlink.MAV_CMD_REQUEST_MESSAGE
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    meta = conn.recv_match(type="COMPONENT_METADATA", blocking=True, timeout=10)
    assert meta is not None, "no COMPONENT_METADATA"
    assert meta.uri == "mftp://etc/extras/component_general.json.xz"
    client = served.ftp()
    code, data = _get(client, meta.uri[len("mftp://"):])
    assert code == 0 and zlib.crc32(lzma.decompress(data)) == meta.file_crc


def test_parameter_metadata_of_the_autopilot_has_units_ranges_and_descriptions():
    """The real core's parameters in PX4's parameter JSON: OCT_* gains and limits included."""
    from octo_sitl.autopilot.core import AutopilotCore
    from octo_sitl.mavlink.gcs.metadata import parameter_json

    core = AutopilotCore()
    by_name = {p["name"]: p for p in json.loads(parameter_json(core.params.params))
               ["parameters"]}
    assert set(by_name) == set(core.params.params)
    tilt = by_name["OCT_TILT_MAX"]
    assert (tilt["units"], tilt["min"], tilt["max"], tilt["group"]) == ("deg", 1.0, 60.0, "OCT")
    assert "tilt limit" in tilt["longDesc"]
    gain = by_name["OCT_XY_KP"]
    assert gain["type"] == "Float" and gain["default"] == 0.5 and gain["max"] == 10.0
    assert "units" not in gain and "kp" in gain["shortDesc"]
    assert by_name["MPC_TKO_SPEED"]["units"] == "m/s"
    assert by_name["OCT_GAIN_SET"]["type"] == "Int32" and by_name["OCT_GAIN_SET"]["min"] == 0
