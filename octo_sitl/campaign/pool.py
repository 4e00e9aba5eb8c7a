"""The local engine: `workers` forked processes, one flight each at a time over a pipe, so
the driver always knows which flight a worker holds. A worker that dies (killed, out of
memory) costs its flight in progress, which goes back to the front of the queue on a new
worker (MAX_ATTEMPTS losses: an error row). With `batch` > 1 a worker gets up to that many
flights at a time and flies them together in the batched kernel (runner.fly_batch, rows
identical to one by one); a worker lost then costs all the flights of its batch. Workers
die with the driver (PR_SET_PDEATHSIG, and end of file on their pipe) and ignore Ctrl-C (the
driver stops them). Before it forks its workers the driver loads the flight kernels
(runner.load_kernels), once per process: the workers inherit them."""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import signal
from collections import Counter, deque
from collections.abc import Sequence
from multiprocessing.connection import Connection, wait
from typing import Any

from octo_sitl.campaign.engines import MAX_ATTEMPTS, OnResult, lost_row
from octo_sitl.campaign.runner import fly_batch, fly_one, load_kernels

PR_SET_PDEATHSIG = 1


def die_with_parent(parent: int) -> None:
    """In a child: SIGKILL when the parent dies (Linux), ignore Ctrl-C."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        pass
    if os.getppid() != parent:  # the parent died before prctl
        os._exit(1)


def _serve(conn: Connection, parent: int) -> None:
    die_with_parent(parent)
    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError):
            return
        if job is None:
            return
        payload, flights = job
        conn.send([fly_one(payload, flights[0])] if len(flights) == 1
                  else fly_batch(payload, list(flights)))


def _why(proc: mp.process.BaseProcess) -> str:
    code = proc.exitcode
    if code is not None and code < 0:
        try:
            return f"worker process {proc.pid} killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"worker process {proc.pid} killed by signal {-code}"
    return f"worker process {proc.pid} exited with code {code}"


class _Worker:
    def __init__(self, ctx: Any) -> None:
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_serve, args=(child, os.getpid()), daemon=True)
        self.proc.start()
        child.close()
        self.flights: list[int] = []  # the flights it holds


class LocalPool:
    """A process pool on this machine that survives its workers."""

    name = "local"

    def __init__(self, workers: int, batch: int = 1) -> None:
        methods = mp.get_all_start_methods()
        self._ctx = mp.get_context("fork" if "fork" in methods else "spawn")
        self.workers = workers
        self.batch = batch
        self._pool: list[_Worker] = []
        self.losses: list[str] = []

    def info(self) -> dict[str, Any]:
        return {"engine": "local", "address": None, "workers": self.workers, "nodes": 1}

    def run(self, payload: str, flights: Sequence[int], on_result: OnResult) -> None:
        queue = deque(flights)
        attempts: Counter[int] = Counter()
        if self._ctx.get_start_method() == "fork" and not self._pool:
            load_kernels(payload, self.batch > 1)  # the forked workers inherit them
        while len(self._pool) < min(self.workers, len(queue)):
            self._pool.append(_Worker(self._ctx))
        while queue or any(w.flights for w in self._pool):
            for w in self._pool:
                if not w.flights and queue:
                    # Batches no longer than needed to keep every worker busy to the end.
                    k = max(1, min(self.batch, -(-len(queue) // self.workers)))
                    w.flights = [queue.popleft() for _ in range(min(k, len(queue)))]
                    w.conn.send((payload, w.flights))
            ready = set(wait([w.conn for w in self._pool] +
                             [w.proc.sentinel for w in self._pool], timeout=1.0))
            for i, w in enumerate(self._pool):
                if w.conn not in ready and w.proc.sentinel not in ready:
                    continue
                try:
                    rows = w.conn.recv() if w.conn.poll() else None
                except (EOFError, OSError):
                    rows = None
                if rows is not None:
                    w.flights = []
                    for row in rows:
                        on_result(row)
                    continue
                w.proc.join(timeout=5.0)
                if w.proc.is_alive():
                    continue
                why = _why(w.proc)
                self.losses.append(why)
                w.conn.close()
                held = w.flights
                self._pool[i] = _Worker(self._ctx)
                for f in reversed(held):
                    attempts[f] += 1
                    if attempts[f] >= MAX_ATTEMPTS:
                        on_result(lost_row(f, f"its worker was lost {attempts[f]} times, "
                                              f"last: {why}"))
                    else:
                        queue.appendleft(f)

    def close(self) -> None:
        for w in self._pool:
            try:
                w.conn.send(None)
            except OSError:
                pass
        for w in self._pool:
            if w.flights:  # interrupted mid-flight
                w.proc.kill()
            w.proc.join(timeout=2.0)
            if w.proc.is_alive():
                w.proc.kill()
                w.proc.join()
            w.conn.close()
        self._pool = []
