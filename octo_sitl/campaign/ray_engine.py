"""The Ray engine: one task of one CPU per flight, retried by Ray when its worker or node is
lost (MAX_ATTEMPTS in all), on the cluster at `--address` (`auto`, or the head's
`host:6379`) or on a local cluster of `workers` CPUs that this run starts and stops
(`ray.init(address="local")`, so a cluster already running on the machine is left alone).

Ray Client addresses (`ray://host:10001`) are refused: they need `ray[client]`, which the
`.[ray]` extra does not install, and the GCS address serves every machine of the cluster.
"""

from __future__ import annotations

import sys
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
    probe,
    reachable,
)
from octo_sitl.campaign.runner import fly_one
from octo_sitl.errors import ConfigError

LOCAL_START_ATTEMPTS = 3  # Ray gives its raylet 30 s to register (fixed in ray/_private/node.py)
LOCAL_START_S = 200.0  # wall s for all attempts to start a local cluster


def _start_local(ray: Any, workers: int, kw: dict[str, Any]) -> None:
    """`ray.init(address="local")`, tried again when Ray's raylet did not register within
    Ray's fixed 30 s (seen on a heavily loaded 2-core machine); the processes a failed
    attempt started are stopped, and reaped (10 s at most), first (with psutil, which Dask
    installs; without it they end with this process, as Ray ties them to it). ClusterError
    (one line) when it never starts."""
    try:
        import psutil
        me = psutil.Process()
    except ImportError:
        me = None
    for attempt in range(1, LOCAL_START_ATTEMPTS + 1):
        before = {p.pid for p in me.children(recursive=True)} if me is not None else set()
        try:
            ray.init(address="local", num_cpus=workers, **kw)
            return
        except Exception as e:  # noqa: BLE001 - Ray raises a bare Exception for the time-out
            why = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            try:
                ray.shutdown()
            except Exception:  # noqa: BLE001, S110 - the cluster is half started
                pass
            killed = []
            for p in me.children(recursive=True) if me is not None else ():
                if p.pid not in before:
                    try:
                        p.kill()
                        killed.append(p)
                    except psutil.Error:
                        pass
            if killed:  # ended (and reaped) before the next attempt starts its own
                psutil.wait_procs(killed, timeout=10)
            if "timed out during startup" not in why or attempt == LOCAL_START_ATTEMPTS:
                raise ClusterError(f"the local Ray cluster did not start ({why})") from None
            print(f"warning: the local Ray cluster did not start within Ray's 30 s (attempt "
                  f"{attempt} of {LOCAL_START_ATTEMPTS}, a loaded machine?): starting it "
                  "again", file=sys.stderr, flush=True)


def _gcs_address(ray: Any, address: str) -> str:
    """host:port of the cluster's GCS for `auto` or host:port; ClusterError when none."""
    try:
        from ray._private.services import canonicalize_bootstrap_address
    except ImportError:  # pragma: no cover - another Ray layout
        if address == "auto":
            raise ClusterError("--address auto: cannot look up the Ray cluster with this "
                               "Ray version; give host:6379") from None
        return address
    try:
        gcs = canonicalize_bootstrap_address(address)
    except (ConnectionError, ValueError) as e:
        raise ClusterError(f"--address {address}: no Ray cluster found ({e})".split(". ")[0]
                           + ")") from None
    if gcs is None:
        raise ClusterError(f"--address {address}: no Ray cluster found")
    return gcs


class RayEngine:
    name = "ray"

    def __init__(self, ray: Any, address: str | None, gcs: str | None) -> None:
        self._ray = ray
        self.address = address
        self.gcs = gcs
        self.watch = Watch("Ray cluster", *host_port(gcs, 6379)) if gcs else None
        self.lost = False
        self._info: dict[str, Any] = {"engine": "ray", "address": address, "gcs": gcs,
                                      "workers": 0, "nodes": 0}

    @classmethod
    def connect(cls, workers: int, address: str | None) -> RayEngine:
        try:
            import ray
        except ImportError:
            raise ConfigError("--engine ray needs Ray: pip install -e '.[ray]'") from None
        if address and address.startswith("ray://"):
            raise ConfigError(f"--address {address}: Ray Client (ray://) is not supported; "
                              "give the head's address host:6379 (as `ray start --head` "
                              "prints it) or auto")
        kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                              "configure_logging": False}
        if not address:
            with deadline(LOCAL_START_S, f"the local Ray cluster did not start within "
                                         f"{LOCAL_START_S:g} s"):
                _start_local(ray, workers, kw)
            gcs = ray.get_runtime_context().gcs_address
            return cls(ray, None, gcs)
        gcs = _gcs_address(ray, address)
        reachable("Ray cluster", address, gcs, 6379)
        with deadline(CONNECT_TIMEOUT_S, f"the Ray cluster at {address} ({gcs}) did not "
                                         f"answer within {CONNECT_TIMEOUT_S:g} s"):
            ray.init(address=gcs, **kw)
        return cls(ray, address, gcs)

    def info(self) -> dict[str, Any]:
        ray = self._ray
        if self.watch is not None and probe(self.watch.host, self.watch.port, 1.0):
            return self._info  # ray.nodes() would wait on the dead GCS for ever
        try:
            nodes = [n for n in ray.nodes() if n.get("Alive")]
            cpus = ray.cluster_resources().get("CPU", 0)
        except Exception:  # noqa: BLE001 - a cluster that stopped answering
            nodes, cpus = [], 0
        self._info = {"engine": "ray", "address": self.address, "gcs": self.gcs,
                      "workers": int(cpus), "nodes": len(nodes)}
        return self._info

    def run(self, payload: str, flights: Sequence[int], on_result: OnResult) -> None:
        ray = self._ray
        task = ray.remote(num_cpus=1, max_retries=MAX_ATTEMPTS - 1,
                          retry_exceptions=False)(fly_one)
        refs = {task.remote(payload, f): f for f in flights}
        pending = list(refs)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1, timeout=1.0)
                if done and pending:
                    more, pending = ray.wait(pending, num_returns=len(pending), timeout=0)
                    done += more
                for ref in done:
                    f = refs.pop(ref)
                    try:
                        row = ray.get(ref, timeout=30.0)
                    except ray.exceptions.GetTimeoutError:
                        raise ClusterError(f"the Ray cluster at {self.gcs} did not return "
                                           f"flight {f}'s result within 30 s") from None
                    except ray.exceptions.RayError as e:
                        why = str(e).strip().splitlines()[0][:200] if str(e) else ""
                        row = lost_row(f, f"its Ray task failed {MAX_ATTEMPTS} times: "
                                          f"{type(e).__name__}: {why}")
                    on_result(row)
                if self.watch is not None:
                    try:
                        self.watch.check()
                    except ClusterError:
                        self.lost = True
                        raise
        except BaseException:
            if not self.lost:
                for ref in pending:
                    try:
                        ray.cancel(ref, force=True)
                    except Exception:  # noqa: BLE001, S110 - best effort on the way out
                        pass
            raise

    def close(self) -> None:
        if self.lost:  # ray.shutdown() waits on the dead GCS; the process exits soon
            return
        with deadline(30.0, "Ray did not shut down within 30 s"):
            self._ray.shutdown()
