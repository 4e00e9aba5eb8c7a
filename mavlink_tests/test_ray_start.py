"""Starting the local Ray cluster on a loaded machine (octo_sitl/campaign/ray_engine.py,
_start_local). Ray gives its raylet a fixed 30 s to register (ray/_private/node.py) and
raises a bare Exception after it: seen in the suite at load 15 on 2 cores, as a traceback of
`octo-sitl tune --engine ray`. The failure cannot be provoked on demand with real Ray, so a
stand-in for the `ray` module raises Ray's own message from a real half-started process."""

from __future__ import annotations

import subprocess
import sys

import psutil
import pytest

from octo_sitl.campaign import ray_engine
from octo_sitl.campaign.engines import ClusterError

TIMED_OUT = ("The current node timed out during startup. This could happen because some of "
             "the raylet failed to startup or the GCS has become overloaded.")


class SlowRay:
    """`init` starts a real child process (as Ray starts its GCS and raylet), then raises
    Ray's time-out for the first `failures` calls."""

    def __init__(self, failures: int, message: str = TIMED_OUT) -> None:
        self.failures, self.message = failures, message
        self.calls, self.shutdowns, self.children = 0, 0, []

    def init(self, **kw) -> None:
        self.calls += 1
        self.children.append(subprocess.Popen([sys.executable, "-c",
                                               "import time; time.sleep(60)"]))
        if self.calls <= self.failures:
            raise Exception(self.message)  # noqa: TRY002 - what Ray raises

    def shutdown(self) -> None:
        self.shutdowns += 1


def _reap(ray: SlowRay) -> list[int | None]:
    codes = []
    for p in ray.children:
        try:
            codes.append(p.wait(timeout=10))
        except subprocess.TimeoutExpired:
            codes.append(None)
            p.kill()
            p.wait()
    return codes


def test_a_raylet_time_out_is_tried_again_and_the_half_started_processes_stopped(capsys):
    ray = SlowRay(failures=2)
    try:
        ray_engine._start_local(ray, 2, {})
        assert ray.calls == 3 and ray.shutdowns == 2
        alive = [psutil.pid_exists(p.pid) and p.poll() is None for p in ray.children]
        assert alive == [False, False, True]  # the failed attempts' processes were killed
    finally:
        ray.children[-1].kill()
        _reap(ray)
    err = capsys.readouterr().err
    assert err.count("warning: the local Ray cluster did not start") == 2, err


def test_a_cluster_that_never_starts_is_one_clear_error():
    ray = SlowRay(failures=ray_engine.LOCAL_START_ATTEMPTS)
    with pytest.raises(ClusterError) as e:
        ray_engine._start_local(ray, 2, {})
    _reap(ray)
    assert ray.calls == ray_engine.LOCAL_START_ATTEMPTS
    assert str(e.value).startswith("the local Ray cluster did not start (The current node "
                                   "timed out during startup.")
    assert "\n" not in str(e.value)


def test_another_start_failure_is_not_retried():
    ray = SlowRay(failures=1, message="Permission denied: /tmp/ray")
    with pytest.raises(ClusterError, match=r"did not start \(Permission denied: /tmp/ray\)"):
        ray_engine._start_local(ray, 2, {})
    _reap(ray)
    assert ray.calls == 1
