"""Where campaign flights run: a local process pool, a Ray cluster or a Dask cluster.

An engine is opened (`open_engine`: it connects to the cluster, or starts a local one, or
raises), runs `runner.fly_one(payload, flight)` for the given flights and calls
`on_result(row)` in this process as each flight ends (completion order), then is closed.

Faults:
- a worker lost while flying (its process killed, its node gone) costs only that flight,
  which runs again elsewhere; after MAX_ATTEMPTS losses it becomes a row with outcome
  `error` naming why (`lost_row`). Finished flights are never flown again.
- a cluster that cannot be reached at the start, or stops answering for LOST_AFTER_S during
  the campaign, raises ClusterError (one line) within CONNECT_TIMEOUT_S + LOST_AFTER_S.

`--address`: Ray `auto` or the head's `host:6379` (what `ray start --head` prints); Dask
`tcp://host:8786`. Without it Ray and Dask start a local cluster of `workers`
single-threaded worker processes and stop it at the end. Ray and Dask are optional
(`pip install -e '.[ray]'`, `'.[dask]'`); the workers need the same octo-sitl installed.
"""

from __future__ import annotations

import os
import socket
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any, Protocol
from urllib.parse import urlsplit

from octo_sitl.errors import ConfigError

ENGINES = ("local", "ray", "dask")
MAX_ATTEMPTS = 3  # a flight whose worker is lost this many times is an error row
CONNECT_TIMEOUT_S = 10.0  # to reach a cluster at the start
LOST_AFTER_S = 4.0  # a cluster that does not answer this long during a campaign is lost
OnResult = Callable[[dict[str, Any]], None]
ON_EXPIRE: list[Callable[[], None]] = []  # run by `deadline` before it exits the process
PROG = ["octo-sitl campaign"]  # the command `deadline` names in its error line


class ClusterError(RuntimeError):
    """The cluster cannot be reached or was lost; the message is one line."""


class Engine(Protocol):
    name: str

    def info(self) -> dict[str, Any]:
        """engine, address and the workers as the cluster reports them."""

    def run(self, payload: str, flights: Sequence[int], on_result: OnResult) -> None:
        """Fly `flights`; rows to `on_result` as they end."""

    def close(self) -> None:
        """Release the cluster (stop a local one)."""


def default_workers() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def lost_row(flight: int, reason: str) -> dict[str, Any]:
    """The partial row of a flight not flown (the campaign adds its inputs)."""
    return {"flight": flight, "outcome": "error",
            "error": f"not flown: {reason} (a rerun flies it again)"}


def host_port(address: str, default_port: int) -> tuple[str, int]:
    """(host, port) of `tcp://host:port`, `host:port` or `host`."""
    parts = urlsplit(address if "://" in address else f"tcp://{address}")
    try:
        port = parts.port or default_port
    except ValueError:
        raise ConfigError(f"--address {address!r}: the port is not a number") from None
    if not parts.hostname:
        raise ConfigError(f"--address {address!r}: expected host:port")
    return parts.hostname, port


def probe(host: str, port: int, timeout: float = 2.0) -> str | None:
    """None when something accepts TCP connections at host:port, else why not."""
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return None
    except OSError as e:
        return e.strerror or type(e).__name__


class Watch:
    """Tracks whether a cluster's head answers: `check()` raises ClusterError once it has not
    answered for LOST_AFTER_S (probed at most every second)."""

    def __init__(self, what: str, host: str, port: int) -> None:
        import time

        self._time = time.monotonic
        self.what, self.host, self.port = what, host, port
        self.last_ok = self.last_probe = self._time()

    def check(self) -> None:
        now = self._time()
        if now - self.last_probe < 1.0:
            return
        self.last_probe = now
        why = probe(self.host, self.port, timeout=1.0)
        if why is None:
            self.last_ok = now
        elif now - self.last_ok >= LOST_AFTER_S:
            raise ClusterError(f"lost the {self.what} at {self.host}:{self.port} ({why} for "
                               f"{now - self.last_ok:.0f} s)")


@contextmanager
def deadline(seconds: float, message: str) -> Iterator[None]:
    """Exit the process with `message` (one line, exit 3) if the block takes longer than
    `seconds`: for a cluster client call that cannot be interrupted otherwise. Nothing is
    written to the campaign folder inside such a block."""
    def expire() -> None:
        for hook in ON_EXPIRE:
            try:
                hook()
            except Exception:  # noqa: BLE001, S110 - exiting anyway
                pass
        sys.stderr.write(f"{PROG[0]}: error: {message}\n")
        sys.stderr.flush()
        os._exit(3)

    timer = threading.Timer(seconds, expire)
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()


def reachable(what: str, address: str, target: str, default_port: int) -> tuple[str, int]:
    """(host, port) of `target` (`address` itself or what it names); ClusterError "no `what`
    at `address` (target: why)" when nothing accepts TCP there within half
    CONNECT_TIMEOUT_S: a cluster engine's check before its client connects."""
    host, port = host_port(target, default_port)
    why = probe(host, port, timeout=CONNECT_TIMEOUT_S / 2)
    if why is not None:
        shown = target if target != address else f"{host}:{port}"
        raise ClusterError(f"no {what} at {address} ({shown}: {why})")
    return host, port


def open_engine(engine: str, workers: int, address: str | None = None,
                batch: int = 1) -> Engine:
    """Connect to (or start) the engine; ConfigError for bad options, ClusterError for a
    cluster that cannot be reached. `batch`: flights a local worker flies together."""
    if batch != 1 and engine != "local":
        raise ConfigError("--batch is for --engine local")
    if engine == "local":
        if address:
            raise ConfigError("--address is for --engine ray or dask")
        from octo_sitl.campaign.pool import LocalPool

        return LocalPool(workers, batch)
    if engine == "ray":
        from octo_sitl.campaign.ray_engine import RayEngine

        return RayEngine.connect(workers, address)
    if engine == "dask":
        from octo_sitl.campaign.dask_engine import DaskEngine

        return DaskEngine.connect(workers, address)
    raise ConfigError(f"--engine must be one of {ENGINES}, got {engine!r}")


def run(engine: str, payload: str, flights: Sequence[int], workers: int,
        on_result: OnResult, address: str | None = None, batch: int = 1) -> None:
    """Open `engine`, fly `flights`, close it."""
    eng = open_engine(engine, workers, address, batch)
    try:
        eng.run(payload, flights, on_result)
    finally:
        eng.close()
