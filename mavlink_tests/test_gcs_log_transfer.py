"""The log protocol service (octo_sitl/mavlink/gcs/log_transfer.py) against
src/modules/mavlink/mavlink_log_handler.cpp of PX4 v1.15: LOG_ENTRY ids from 0 with num_logs
and last_log_num, the empty listing (one LOG_ENTRY, num_logs 0), 90-byte LOG_DATA clamped to
the request and the file, count 0 at or past the end, a data request before a listing or for
an unknown id ignored, LOG_REQUEST_END, LOG_ERASE; bounded chunks per service() (one lockstep
step). FakeCore endpoints over real UDP sockets, stepped in sim time."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("MAVLINK20", "1")
from gcs_helpers import Harness  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from octo_sitl.mavlink.gcs.log_transfer import CHUNK, CHUNKS_PER_TICK  # noqa: E402


@pytest.fixture
def h(tmp_path):
    h = Harness()
    h.ep.logs.root = tmp_path / "log"
    yield h
    h.close()


def make_logs(root, sizes: list[int]) -> list[bytes]:
    out = []
    for k, n in enumerate(sizes):
        day = root / f"2026-01-0{k + 1}"
        day.mkdir(parents=True)
        data = os.urandom(n)
        (day / "10_00_00.ulg").write_bytes(data)
        out.append(data)
    return out


def entries(h: Harness, start: int = 0, end: int = 0xFFFF) -> list:
    mark = len(h.gcs.inbox)
    h.gcs.send(mavlink.MAVLink_log_request_list_message(1, 1, start, end))
    h.step(5)
    return [m for m in h.gcs.inbox[mark:] if m.get_type() == "LOG_ENTRY"]


def test_no_logs_is_one_empty_entry(h):
    got = entries(h)
    assert [(m.id, m.num_logs, m.last_log_num, m.size) for m in got] == [(0, 0, 0, 0)]


def test_listing_and_download(h):
    data = make_logs(h.ep.logs.root, [2000, 9 * CHUNK])
    got = entries(h)
    assert [(m.id, m.num_logs, m.last_log_num, m.size) for m in got] == [
        (0, 2, 1, 2000), (1, 2, 1, 9 * CHUNK)]
    assert entries(h, 1, 1)[0].id == 1  # a range
    assert [m.id for m in entries(h, 5, 9)] == [1]  # clamped to the last log

    # the whole of log 0, as MAVProxy asks (count 0xffffffff): the last chunk is short
    assert 2000 > CHUNKS_PER_TICK * CHUNK
    mark = len(h.gcs.inbox)
    h.gcs.send(mavlink.MAVLink_log_request_data_message(1, 1, 0, 0, 0xFFFFFFFF))
    h.step(1)
    first = [m for m in h.gcs.inbox[mark:] if m.get_type() == "LOG_DATA"]
    assert len(first) == CHUNKS_PER_TICK  # bounded per step (23 chunks in all)
    h.step(5)
    chunks = [m for m in h.gcs.inbox[mark:] if m.get_type() == "LOG_DATA"]
    assert [m.ofs for m in chunks] == list(range(0, 2000, CHUNK))
    assert b"".join(bytes(m.data[:m.count]) for m in chunks) == data[0]
    assert chunks[-1].count == 2000 % CHUNK

    # a window in the middle of log 1 (clamped to the request), then past its end
    mark = len(h.gcs.inbox)
    h.gcs.send(mavlink.MAVLink_log_request_data_message(1, 1, 1, 2 * CHUNK, 100))
    h.step(3)
    got = [m for m in h.gcs.inbox[mark:] if m.get_type() == "LOG_DATA"]
    assert [(m.ofs, m.count) for m in got] == [(2 * CHUNK, 90), (3 * CHUNK, 10)]
    assert bytes(got[1].data[:10]) == data[1][3 * CHUNK:3 * CHUNK + 10]
    mark = len(h.gcs.inbox)
    h.gcs.send(mavlink.MAVLink_log_request_data_message(1, 1, 1, 9 * CHUNK, 0xFFFFFFFF))
    h.step(3)
    got = [m for m in h.gcs.inbox[mark:] if m.get_type() == "LOG_DATA"]
    assert [(m.ofs, m.count) for m in got] == [(9 * CHUNK, 0)]  # at the end: count 0

    # unknown id: ignored (PX4); LOG_REQUEST_END forgets the listing
    mark = len(h.gcs.inbox)
    h.gcs.send(mavlink.MAVLink_log_request_data_message(1, 1, 7, 0, 90))
    h.gcs.send(mavlink.MAVLink_log_request_end_message(1, 1))
    h.gcs.send(mavlink.MAVLink_log_request_data_message(1, 1, 0, 0, 90))
    h.step(3)
    assert not [m for m in h.gcs.inbox[mark:] if m.get_type() == "LOG_DATA"]


def test_data_before_listing_is_ignored_and_erase_deletes(h):
    make_logs(h.ep.logs.root, [300])
    mark = len(h.gcs.inbox)
    h.gcs.send(mavlink.MAVLink_log_request_data_message(1, 1, 0, 0, 90))
    h.step(3)
    assert not [m for m in h.gcs.inbox[mark:] if m.get_type() == "LOG_DATA"]
    assert entries(h)[0].num_logs == 1
    h.gcs.send(mavlink.MAVLink_log_erase_message(1, 1))
    h.step(2)
    assert not list(h.ep.logs.root.glob("*/*.ulg"))
    assert entries(h)[0].num_logs == 0


def test_requests_for_another_system_are_not_answered(h):
    make_logs(h.ep.logs.root, [300])
    mark = len(h.gcs.inbox)
    h.gcs.send(mavlink.MAVLink_log_request_list_message(7, 1, 0, 0xFFFF))
    h.step(3)
    assert not [m for m in h.gcs.inbox[mark:] if m.get_type() == "LOG_ENTRY"]
