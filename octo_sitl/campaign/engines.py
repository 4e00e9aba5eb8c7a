"""Where campaign flights run: a local process pool, a Ray cluster or a Dask cluster.

Each engine runs `runner.fly_one(spec_json, flight)` for the given flights and calls
`on_result(row)` in this process as each flight ends (in completion order). `--address`
connects to a running cluster (Ray: `ray://host:10001` or `auto`; Dask: `tcp://host:8786`);
without it Ray and Dask start a local cluster of `workers` single-threaded worker processes
and stop it at the end. The workers need octo-sitl installed (the same version).
Ray and Dask are optional (`pip install -e '.[ray]'`, `'.[dask]'`).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

from octo_sitl.campaign.runner import fly_one
from octo_sitl.errors import ConfigError

ENGINES = ("local", "ray", "dask")
OnResult = Callable[[dict[str, Any]], None]


def default_workers() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def run_local(spec_json: str, flights: Sequence[int], workers: int, on_result: OnResult) -> None:
    """A process pool of `workers` processes on this machine."""
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(fly_one, spec_json, f) for f in flights]
        try:
            for fut in as_completed(futures):
                on_result(fut.result())
        except BaseException:
            for fut in futures:
                fut.cancel()
            raise


def run_ray(spec_json: str, flights: Sequence[int], workers: int, on_result: OnResult,
            address: str | None = None) -> None:
    """Ray tasks of one CPU each, on the cluster at `address` or a local one."""
    try:
        import ray
    except ImportError:
        raise ConfigError("--engine ray needs Ray: pip install -e '.[ray]'") from None
    started = False
    if not ray.is_initialized():
        kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                              "configure_logging": False}
        if address:
            ray.init(address=address, **kw)
        else:
            ray.init(num_cpus=workers, **kw)
        started = True
    try:
        task = ray.remote(num_cpus=1, max_retries=0)(fly_one)
        pending = [task.remote(spec_json, f) for f in flights]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            on_result(ray.get(done[0]))
    finally:
        if started:
            ray.shutdown()


def run_dask(spec_json: str, flights: Sequence[int], workers: int, on_result: OnResult,
             address: str | None = None) -> None:
    """Dask futures on the scheduler at `address` or a local cluster of processes."""
    try:
        from distributed import Client, LocalCluster
        from distributed import as_completed as dask_completed
    except ImportError:
        raise ConfigError("--engine dask needs Dask: pip install -e '.[dask]'") from None
    cluster = None
    if address:
        client = Client(address)
    else:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
    try:
        futures = client.map(fly_one, [spec_json] * len(flights), list(flights), pure=False)
        for fut in dask_completed(futures):
            on_result(fut.result())
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def run(engine: str, spec_json: str, flights: Sequence[int], workers: int,
        on_result: OnResult, address: str | None = None) -> None:
    """Fly `flights` on `engine`."""
    if not flights:
        return
    if engine == "local":
        if address:
            raise ConfigError("--address is for --engine ray or dask")
        run_local(spec_json, flights, workers, on_result)
    elif engine == "ray":
        run_ray(spec_json, flights, workers, on_result, address)
    elif engine == "dask":
        run_dask(spec_json, flights, workers, on_result, address)
    else:
        raise ConfigError(f"engine must be one of {ENGINES}, got {engine!r}")
