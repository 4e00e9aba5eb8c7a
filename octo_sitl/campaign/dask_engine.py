"""The Dask engine: one future per flight on the scheduler at `--address`
(`tcp://host:8786`) or on a local cluster of `workers` single-threaded worker processes
that this run starts and stops. A worker lost while flying has its flight rescheduled by the
scheduler (`distributed.scheduler.allowed-failures`, MAX_ATTEMPTS - 1 on the local cluster);
after that the flight is an error row (KilledWorker). Each result is fetched as its flight
ends and its future released at once, so a worker lost later holds no result the scheduler
would fly again; a worker lost between a flight's end and that fetch has the flight flown
again (the future goes back to pending) and its second end is the row."""

from __future__ import annotations

import logging
import queue
import uuid
from collections.abc import Sequence
from typing import Any

from octo_sitl.campaign.engines import (
    CONNECT_TIMEOUT_S,
    MAX_ATTEMPTS,
    ClusterError,
    OnResult,
    Watch,
    deadline,
    host_port,
    lost_row,
    reachable,
)
from octo_sitl.campaign.runner import fly_one
from octo_sitl.errors import ConfigError


class DaskEngine:
    name = "dask"

    def __init__(self, client: Any, cluster: Any, address: str | None) -> None:
        # Our one-line errors say what was lost; the client's reconnect tracebacks do not.
        logging.getLogger("distributed").setLevel(logging.ERROR)
        logging.getLogger("distributed.client").setLevel(logging.CRITICAL)
        self.client, self.cluster, self.address = client, cluster, address
        scheduler = client.scheduler.address
        self.watch = Watch("Dask scheduler", *host_port(scheduler, 8786))
        self.lost = False
        self.futures: dict[str, Any] = {}  # key -> Future of the flights not yet fetched

    @classmethod
    def connect(cls, workers: int, address: str | None) -> DaskEngine:
        try:
            import dask
            from distributed import Client, LocalCluster
        except ImportError:
            raise ConfigError("--engine dask needs Dask: pip install -e '.[dask]'") from None
        if not address:
            with dask.config.set({"distributed.scheduler.allowed-failures": MAX_ATTEMPTS - 1,
                                  "logging.distributed": "error"}):
                # The scheduler serves HTTP even with dashboard_address=None, then on 8787,
                # warning when that is taken (another cluster, a user's dashboard): any free port.
                cluster = LocalCluster(n_workers=workers, threads_per_worker=1,
                                       processes=True, dashboard_address=":0")
                return cls(Client(cluster), cluster, None)
        reachable("Dask scheduler", address, address, 8786)  # a ConfigError for a malformed address
        try:
            with deadline(CONNECT_TIMEOUT_S + 2, f"the Dask scheduler at {address} did not "
                                                 f"answer within {CONNECT_TIMEOUT_S:g} s"):
                client = Client(address, timeout=CONNECT_TIMEOUT_S)
        except Exception as e:  # noqa: BLE001 - whatever answered is not a usable scheduler
            why = str(e).splitlines()[0] if str(e) else type(e).__name__
            raise ClusterError(f"no Dask scheduler at {address} within "
                               f"{CONNECT_TIMEOUT_S:g} s ({type(e).__name__}: "
                               f"{why[:120]})") from None
        return cls(client, None, address)

    def info(self) -> dict[str, Any]:
        try:
            workers = self.client.scheduler_info(n_workers=-1)["workers"]
        except TypeError:  # older distributed
            workers = self.client.scheduler_info()["workers"]
        except Exception:  # noqa: BLE001 - a scheduler that stopped answering
            workers = {}
        hosts = {w.get("host") for w in workers.values()}
        return {"engine": "dask", "address": self.address,
                "scheduler": self.client.scheduler.address,
                "workers": sum(int(w.get("nthreads", 1)) for w in workers.values()),
                "nodes": len(hosts)}

    def run(self, payload: str, flights: Sequence[int], on_result: OnResult) -> None:
        from concurrent.futures import CancelledError

        from distributed import KilledWorker

        run_id = uuid.uuid4().hex[:8]
        keys = {f"octo-sitl-flight-{f}-{run_id}": f for f in flights}
        done: queue.SimpleQueue = queue.SimpleQueue()
        mapped = self.client.map(fly_one, [payload] * len(flights), list(flights),
                                 key=list(keys), pure=False)
        self.futures = futures = dict(zip(keys, mapped, strict=True))
        for fut in futures.values():
            fut.add_done_callback(done.put)
        try:
            while futures:
                try:
                    fut = done.get(timeout=1.0)
                except queue.Empty:
                    self._check()
                    continue
                f = keys[fut.key]
                if fut.status in ("pending", "lost"):
                    # It ended, then its worker died holding the result before we fetched
                    # it: the scheduler flies it again; wait for that end.
                    fut.add_done_callback(done.put)
                    continue
                futures.pop(fut.key, None)
                try:
                    if fut.status == "cancelled":
                        raise ConnectionError("the flight was cancelled")
                    if fut.status == "finished":
                        row = fut.result(timeout=30)
                    else:
                        exc = fut.exception(timeout=30)
                        why = f"{type(exc).__name__}: {str(exc).splitlines()[0][:160]}"
                        row = lost_row(f, "its Dask worker was lost too often (" + why + ")"
                                       if isinstance(exc, KilledWorker)
                                       else "its Dask task failed (" + why + ")")
                except (OSError, TimeoutError, CancelledError) as e:
                    if fut.status in ("pending", "lost"):  # lost while we fetched it
                        futures[fut.key] = fut
                        fut.add_done_callback(done.put)
                        continue
                    self.lost = True
                    raise ClusterError(f"lost the Dask scheduler at "
                                       f"{self.client.scheduler.address} ({type(e).__name__} "
                                       f"fetching flight {f})") from None
                fut.release()
                on_result(row)
                self._check()
        except BaseException:
            if not self.lost:
                self.client.cancel(list(futures.values()))
            raise

    def _check(self, force: bool = False) -> None:
        try:
            if force:
                self.watch.last_probe = 0.0
            self.watch.check()
        except ClusterError:
            self.lost = True
            raise

    def close(self) -> None:
        try:
            self.client.close(timeout=5 if not self.lost else 1)
        except Exception:  # noqa: BLE001, S110 - the scheduler may be gone already
            pass
        if self.cluster is not None:
            self.cluster.close(timeout=10)
