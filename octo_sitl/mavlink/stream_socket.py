"""Writing to a non-blocking TCP stream socket (the simulator link of PX4's simulator API).

Both ends of the link, the plant's side and the autopilot's side, write whole MAVLink
frames the same way: all bytes or an error that says which peer stopped.
"""

from __future__ import annotations

import errno
import select
import socket
import time
from collections.abc import Callable


class LinkClosed(ConnectionError):
    """The peer closed the connection or it failed."""


def describe_error(e: OSError, peer: str) -> str:
    """One line for a socket error: a reset names `peer` ("the simulator", "the autopilot")."""
    if e.errno in (errno.ECONNRESET, errno.EPIPE):
        return f"connection reset by {peer}"
    return f"socket error: {e.strerror or e}"


def send_all(sock: socket.socket, data: bytes, *, timeout: float, peer: str,
             close: Callable[[], None]) -> int:
    """Write all of `data` to the non-blocking `sock`; the bytes written.

    Waits for the socket to drain while the peer reads; LinkClosed (after `close()`) when
    the peer reads nothing for `timeout` s or the socket fails.
    """
    view = memoryview(data)
    sent = 0
    deadline = None
    while view:
        try:
            n = sock.send(view)
            view = view[n:]
            sent += n
        except (BlockingIOError, InterruptedError):
            now = time.monotonic()
            deadline = deadline or now + timeout
            if now >= deadline:
                close()
                raise LinkClosed(f"{peer} stopped reading for {timeout:.1f} s") from None
            select.select([], [sock], [], min(0.05, deadline - now))
        except OSError as e:
            close()
            raise LinkClosed(describe_error(e, peer)) from None
    return sent
