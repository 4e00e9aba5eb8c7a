"""Issue 20's guards on the GCS/API endpoints, through real UDP sockets with pymavlink clients
and the sim clock stepped by the test (gcs_helpers.Harness): the input bounds proved by counts
(no quadratic resync, FTP files built once, parameter saves deferred), FTP sessions expiring,
RC_CHANNELS_OVERRIDE taken whole or not at all, and the signing clock that one frame from the
future cannot poison.
"""

from __future__ import annotations

import json
import os
import struct
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from gcs_helpers import FakeCore, GcsClient, Harness  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from octo_sitl.autopilot.interface import SAVE_INTERVAL_S  # noqa: E402
from octo_sitl.mavlink.gcs import ftp as F  # noqa: E402
from octo_sitl.mavlink.gcs import transport  # noqa: E402

KEY = bytes(range(32))
META = b"etc/extras/parameters.json.xz"


@pytest.fixture
def h(tmp_path):
    harness = Harness(FakeCore(tmp_path / "params.json"))
    yield harness
    harness.close()


def _ftp(client: GcsClient, seq: int, opcode: int, data: bytes = b"", session: int = 0,
         offset: int = 0) -> None:
    payload = struct.pack("<HBBBBBxI", seq, session, opcode, len(data), 0, 0, offset) + data
    client.send(mavlink.MAVLink_file_transfer_protocol_message(
        0, 1, 1, list(payload.ljust(251, b"\0"))))


def _step(h: Harness, n: int, client: GcsClient) -> None:
    """n steps, reading `client` as it goes (a full socket buffer would drop its answers)."""
    for _ in range(n):
        h.step()
        client.poll()


def _wait(h: Harness, client: GcsClient, pred, steps: int = 50):
    """Step (polling `client`, which the harness does not poll) until a message matches."""
    start = len(client.inbox)
    for _ in range(steps):
        h.step()
        client.poll()
        for m in client.inbox[start:]:
            if pred(m):
                return m
    raise AssertionError("expected message did not arrive")


def _ftp_reply(h: Harness, client: GcsClient, seq: int) -> tuple[int, int, bytes]:
    """(opcode, session, data) of the reply to request `seq`."""
    def is_reply(m) -> bool:
        return m.get_type() == "FILE_TRANSFER_PROTOCOL" and \
            struct.unpack_from("<H", bytes(m.payload))[0] == (seq + 1) & 0xFFFF
    m = _wait(h, client, is_reply)
    raw = bytes(m.payload)
    _, session, opcode, size = struct.unpack_from("<HBBB", raw)
    return opcode, session, raw[12:12 + size]


# -- bounded input work, by counts --------------------------------------------------------------


def test_a_datagram_of_0xfe_costs_a_bounded_number_of_frame_candidates(h):
    """Every 0xFE of a 65 kB datagram starts a candidate MAVLink 1 frame of a known id (254,
    DEBUG): before the bound each cost a 260-byte CRC (65,000 CRCs, ~0.1-0.6 s per datagram).
    Now a candidate longer than its message is skipped without a CRC and a datagram is cut
    after MAX_BAD_STARTS failed candidates; a good frame in the next datagram still counts."""
    st = h.ep.link_stats["gcs"]
    for _ in range(8):
        h.gcs.send_raw(b"\xfe" * 65_000)
    worst = 0.0
    for _ in range(8):
        t0 = time.perf_counter()
        h.step()
        worst = max(worst, time.perf_counter() - t0)
    assert st.rx_datagrams == 8
    assert st.truncated == 8
    assert st.bad_crc == 0  # not one CRC spent on them
    assert st.bad_frames + st.bad_crc <= 8 * transport.MAX_BAD_STARTS
    # garbage made of valid-length candidates with bad CRCs: still at most MAX_BAD_STARTS CRCs
    good = h.gcs.pack(mavlink.MAVLink_param_request_read_message(1, 1, b"MIS_TAKEOFF_ALT", -1))
    forged = good[:-2] + bytes([good[-2] ^ 0xFF, good[-1]])
    h.gcs.send_raw(forged * (60_000 // len(forged)))
    h.step()
    assert st.bad_crc == transport.MAX_BAD_STARTS and st.truncated == 9
    h.gcs.send(mavlink.MAVLink_param_request_read_message(1, 1, b"MIS_TAKEOFF_ALT", -1))
    assert h.wait(h.gcs, lambda m: m.get_type() == "PARAM_VALUE", max_steps=5)
    assert worst < 1.0  # a hang detector only: the counts above are the proof


def test_ftp_metadata_is_built_once_for_a_thousand_requests(h):
    """1,000 ListDirectory / CalcFileCRC32 on the component metadata: the files are built and
    compressed once (PX4 serves files that exist; before, every request rebuilt and
    re-compressed them, ~10 ms each), and each request is answered."""
    files = h.ep.ftp.files
    h.step()
    builds0, meta0 = files.builds, h.ep.metadata.builds
    answered = 0
    for k in range(500):
        _ftp(h.gcs, 2 * k, F.OP_LIST, b"etc/extras")
        _ftp(h.gcs, 2 * k + 1, F.OP_CRC32, META)
        if k % 10 == 9:
            h.step()
    st = h.ep.link_stats["gcs"]
    for _ in range(200):  # what the per-step input budget deferred waits in the socket
        h.step()
        if st.rx_datagrams + st.kernel_drops >= 1000 and not st.dropped:
            break
    h.step(2)
    answered = len(h.gcs.of("FILE_TRANSFER_PROTOCOL"))
    assert answered + st.kernel_drops + st.dropped == 1000  # answered or counted
    assert answered >= 500
    assert files.builds - builds0 <= 2 and h.ep.metadata.builds - meta0 <= 2
    # PARAM_SET does not change the metadata (it describes definitions and defaults)
    h.gcs.send(mavlink.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 7.0, 9))
    h.step(2)
    _ftp(h.gcs, 5000, F.OP_CRC32, META)
    assert _ftp_reply(h, h.gcs, 5000)[0] == F.RSP_ACK
    assert files.builds - builds0 <= 2


def test_ten_thousand_param_sets_cost_a_few_deferred_saves_and_lose_nothing(h, tmp_path):
    """PX4 param_autosave (src/lib/parameters/parameters.cpp): a save 300 ms after a change,
    at most every 2 s. 10,000 PARAM_SET over 4 s of sim time: every one applied and echoed,
    at most 4 s / 2 s + 1 file writes (before: 10,000), and the last value is in the file
    after close()."""
    store = h.core.params
    path = tmp_path / "params.json"
    saves0 = store.saves
    value = 0.0
    for k in range(10_000):
        value = 2.0 + (k % 1000) * 1e-3
        h.gcs.send(mavlink.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", value, 9))
        if k % 10 == 9:
            h.step()  # 1,000 steps: 4 s of sim time
    h.step(5)
    assert store.get("MIS_TAKEOFF_ALT") == pytest.approx(value, abs=1e-6)
    echoes = [m for m in h.gcs.of("PARAM_VALUE") if m.param_id == "MIS_TAKEOFF_ALT"]
    st = h.ep.link_stats["gcs"]
    assert len(echoes) + st.kernel_drops + st.dropped >= 10_000  # answered or counted
    sim_s = h.t * 1e-6
    assert 1 <= store.saves - saves0 <= sim_s / SAVE_INTERVAL_S + 1
    h.ep.close()
    saved = json.loads(path.read_text())["MIS_TAKEOFF_ALT"]
    assert saved == pytest.approx(store.get("MIS_TAKEOFF_ALT"), abs=1e-6)


# -- FTP sessions -------------------------------------------------------------------------------


def test_idle_ftp_sessions_expire_and_a_later_client_can_open(h):
    """PX4 v1.15 mavlink_ftp.cpp MavlinkFTP::send(): a session without activity for 10 s
    (hrt, sim time in SITL) is closed ("Session was closed without activity"). Four sessions
    left open block a later client with NoSessionsAvailable only until then."""
    for k in range(4):
        _ftp(h.gcs, 10 * k, F.OP_OPEN_RO, META)
        assert _ftp_reply(h, h.gcs, 10 * k)[0] == F.RSP_ACK
    later = GcsClient(sysid=77, compid=190)
    try:
        later.dest = h.ep.local_address("gcs")
        _ftp(later, 100, F.OP_OPEN_RO, META)
        opcode, _, data = _ftp_reply(h, later, 100)
        assert opcode == F.RSP_NAK and data[0] == F.ERR_NO_SESSIONS
        _step(h, int(9.5e6 / 4000), later)  # 9.5 s of sim time: still open
        assert len(h.ep.ftp.sessions) == 4
        _step(h, int(0.7e6 / 4000), later)  # past 10 s: closed
        assert not h.ep.ftp.sessions and h.ep.ftp.expired == 4
        texts = [m.text for m in h.gcs.of("STATUSTEXT")]
        assert "Session was closed without activity" in texts
        _ftp(later, 102, F.OP_OPEN_RO, META)
        opcode, session, data = _ftp_reply(h, later, 102)
        assert opcode == F.RSP_ACK and struct.unpack("<I", data[:4])[0] > 0
        # a session in use does not expire: read it every 5 s for 20 s
        for k in range(4):
            _step(h, 1250, later)
            _ftp(later, 104 + 2 * k, F.OP_READ, session=session)
            assert _ftp_reply(h, later, 104 + 2 * k)[0] == F.RSP_ACK
        assert session in h.ep.ftp.sessions
    finally:
        later.close()


def test_ftp_reply_buffers_are_bounded_per_sender_and_released(h):
    """Each sender's last reply is kept for retries (as PX4's _last_reply): at most
    MAX_SENDERS senders, released after the session timeout."""
    clients = [GcsClient(sysid=1 + k, compid=190) for k in range(40)]
    try:
        for k, c in enumerate(clients):
            c.dest = h.ep.local_address("gcs")
            _ftp(c, k, F.OP_NONE)
        h.step(3)
        assert len(h.ep.ftp._last) == F.MAX_SENDERS
        h.step(int(10.5e6 / 4000))
        assert not h.ep.ftp._last
    finally:
        for c in clients:
            c.close()


# -- RC override: one whole sample or none ------------------------------------------------------


class _SticksCore(FakeCore):
    def __init__(self, *a, **kw) -> None:
        super().__init__(*a, **kw)
        self.sticks: list[tuple[float, float, float, float]] = []

    def manual_control(self, x: float, y: float, z: float, r: float) -> None:
        self.sticks.append((x, y, z, r))


def test_rejected_rc_override_leaves_nothing_stored(tmp_path):
    """PX4 mavlink_receiver.cpp handle_message_rc_channels_override publishes one input_rc
    sample per message; ours takes a message whole or not at all: a message with one channel
    out of range stores none of its channels, so a later override leaving channel 1 unchanged
    (0) flies the last accepted channel 1, not the rejected one."""
    core = _SticksCore(tmp_path / "p.json")
    h = Harness(core)
    try:
        rc = mavlink.MAVLink_rc_channels_override_message
        h.gcs.send(rc(1, 1, 1500, 1500, 1500, 1500, 0, 0, 0, 0))
        h.step()
        h.gcs.send(rc(1, 1, 2000, 5000, 1500, 1500, 0, 0, 0, 0))  # ch 2 out of range
        h.step()
        assert len(core.sticks) == 1 and h.ep.stats.invalid == 1
        h.gcs.send(rc(1, 1, 0, 1500, 0, 0, 0, 0, 0, 0))  # ch 1, 3, 4 unchanged
        h.step()
        assert len(core.sticks) == 2
        x, y, z, r = core.sticks[-1]
        assert y == 0.0  # roll centred as last accepted (before: 1.0, the rejected 2000 us)
        assert (x, z, r) == (0.0, 0.5, 0.0)
    finally:
        h.close()


# -- signing clock ------------------------------------------------------------------------------


def test_a_signed_frame_from_the_future_cannot_lock_correct_clients_out(tmp_path):
    """A signed frame stamped a year ahead (a client with a wrong clock) is rejected and moves
    no timestamp; a frame within SIGNING_AHEAD (60 s) is accepted; afterwards a new client
    with a correct clock is answered (before: every new correct client was rejected as stale
    until restart)."""
    h = Harness(FakeCore(tmp_path / "p.json"), key=KEY)
    future = GcsClient(sysid=201, key=KEY)
    near = GcsClient(sysid=202, key=KEY)
    correct = GcsClient(sysid=203, key=KEY)
    try:
        for c in (future, near, correct):
            c.dest = h.ep.local_address("gcs")
        ping = mavlink.MAVLink_command_long_message(1, 1, 520, 0, 1, 0, 0, 0, 0, 0, 0)
        future.mav.signing.timestamp += 365 * 86400 * 100_000  # a year ahead
        future.send(ping)
        h.step(2)
        assert h.ep.stats.bad_signature == 1
        future.poll()
        assert not future.of("COMMAND_ACK")
        near.mav.signing.timestamp += 30 * 100_000  # 30 s ahead: within the window
        near.send(ping)
        assert _wait(h, near, lambda m: m.get_type() == "COMMAND_ACK", 10)
        correct.send(ping)
        ack = _wait(h, correct, lambda m: m.get_type() == "COMMAND_ACK", 10)
        assert ack.command == 520 and h.ep.stats.bad_signature == 1
    finally:
        for c in (future, near, correct):
            c.close()
        h.close()
