"""The simulator link's writer (mavlink/stream_socket.py) on real TCP sockets on 127.0.0.1:
a peer that stops reading or resets gives one LinkClosed line naming the peer, never a hang."""

from __future__ import annotations

import socket
import struct
import time

import pytest

from octo_sitl.mavlink.stream_socket import LinkClosed, send_all


@pytest.fixture()
def tcp_pair():
    """A connected non-blocking client socket and its accepted server side."""
    server = socket.create_server(("127.0.0.1", 0))
    client = socket.create_connection(server.getsockname())
    peer, _ = server.accept()
    server.close()
    client.setblocking(False)
    yield client, peer
    for s in (client, peer):
        s.close()


def test_send_all_writes_every_byte(tcp_pair):
    client, peer = tcp_pair
    data = bytes(range(256)) * 4000  # 1 MB: more than one send() takes
    got = bytearray()

    def drain() -> None:
        peer.settimeout(0.0)
        try:
            while True:
                chunk = peer.recv(1 << 16)
                if not chunk:
                    return
                got.extend(chunk)
        except BlockingIOError:
            return

    # Interleave: send_all waits on select while the buffer is full; drain between tries.
    sent = 0
    for block in (data[i:i + 200_000] for i in range(0, len(data), 200_000)):
        sent += send_all(client, block, timeout=5.0, peer="the autopilot", close=client.close)
        drain()
    deadline = time.monotonic() + 5.0
    while len(got) < len(data) and time.monotonic() < deadline:
        drain()
    assert sent == len(data)
    assert bytes(got) == data


def test_peer_that_stops_reading_closes_with_one_line(tcp_pair):
    client, _peer = tcp_pair  # the peer never reads
    closed = []
    t0 = time.monotonic()
    with pytest.raises(LinkClosed, match=r"^the autopilot stopped reading for 0\.3 s$"):
        for _ in range(1000):  # fills the kernel buffers, then waits 0.3 s
            send_all(client, b"\0" * 65536, timeout=0.3, peer="the autopilot",
                     close=lambda: closed.append(True))
    assert closed == [True]
    assert time.monotonic() - t0 < 30.0


def test_reset_peer_is_named(tcp_pair):
    client, peer = tcp_pair
    peer.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    peer.close()  # RST
    closed = []
    with pytest.raises(LinkClosed, match=r"connection reset by the simulator|socket error"):
        for _ in range(100):
            send_all(client, b"x" * 1024, timeout=1.0, peer="the simulator",
                     close=lambda: closed.append(True))
            time.sleep(0.01)
    assert closed == [True]
