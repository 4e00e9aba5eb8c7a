"""A real-time stack on a host too slow for it degrades safely (issue 20), checked without
timing:

- the plant's pacer (octo_sitl/sim/pacing.py) with an injected clock: a step that overruns
  is counted late, a lag beyond `max_lag_s` is dropped rather than sprinted through (no burst
  of samples for a free-running companion), and sim time running below 0.9x the asked speed
  while armed is said once, in one line ("host too slow ..."), again only after a recovery;
- the autopilot's bounded wait (`stack --realtime` runs it with `--deterministic
  --sync-lag-steps 2`): with a companion that answers each sample 10 ms of wall time late
  (slower than the plant's steps), every step still runs on a setpoint at most 2 steps old;
  the autopilot waits for it (sim time is held) instead of flying stale motor commands.

The 9-run measurement under a real CPU hog is tools/bench_realtime_hog.py.
"""

from __future__ import annotations

import socket
import struct
import threading
import time

import pytest
from px4_helpers import TIMEOUT, PlantThread
from test_autopilot_core import _UdpEndpoints

from octo_sitl.sim.autopilot_runner import AutopilotConfig, AutopilotRunner
from octo_sitl.sim.pacing import Pacer
from octo_sitl.sim.plant_runner import PlantConfig

DT = 0.004


class FakeClock:
    """Wall time that moves only when slept or told to."""

    def __init__(self) -> None:
        self.t = 100.0
        self.slept: list[float] = []

    def __call__(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        assert s > 0
        self.slept.append(s)
        self.t += s


def paced(clock: FakeClock, **kw) -> Pacer:
    p = Pacer(DT, 1.0, clock=clock, sleep=clock.sleep, **kw)
    p.start()
    return p


def test_pacer_on_time_sleeps_to_each_deadline():
    clock = FakeClock()
    p = paced(clock)
    for n in range(1, 1001):
        clock.t += 0.001  # the step's work: 1 ms of a 4 ms period
        assert p.pace(n) is None
    assert p.late == p.rebased == p.too_slow_reports == 0
    assert clock.t == pytest.approx(100.0 + 1000 * DT)
    assert "1.00x" in p.summary() and "0 of 1000 steps late" in p.summary()


def test_pacer_drops_a_long_overrun_instead_of_sprinting():
    clock = FakeClock()
    p = paced(clock)
    for n in range(1, 11):
        clock.t += 0.001
        p.pace(n)
    clock.t += 0.5  # one step that took half a second (the process was descheduled)
    p.pace(11)
    assert p.late == 1 and p.rebased == 1
    assert p.worst_lag_s == pytest.approx(0.5 - DT, abs=1e-9)
    # the next step is paced from there: it sleeps again, no catch-up burst
    clock.slept.clear()
    clock.t += 0.001
    p.pace(12)
    assert clock.slept == [pytest.approx(0.003)]


def test_pacer_catches_up_a_short_lag():
    clock = FakeClock()
    p = paced(clock)
    clock.t += 0.030  # 30 ms late: within max_lag_s (0.1 s), caught up by not sleeping
    p.pace(1)
    assert p.late == 1 and p.rebased == 0
    slept = len(clock.slept)
    for n in range(2, 10):  # steps of 1 ms: 3 ms of the lag caught up by each
        clock.t += 0.001
        p.pace(n)
    assert len(clock.slept) == slept  # still behind: no sleep
    for n in range(10, 15):
        clock.t += 0.001
        p.pace(n)
    assert len(clock.slept) > slept  # back on the schedule, sleeping again
    assert clock.t == pytest.approx(100.0 + 14 * DT)


def test_pacer_says_once_when_the_host_is_too_slow_and_again_after_a_recovery():
    clock = FakeClock()
    p = paced(clock)
    said = []
    n = 0

    def run(seconds: float, work: float, armed: bool = True) -> None:
        nonlocal n
        end = clock.t + seconds
        while clock.t < end:
            n += 1
            clock.t += work
            msg = p.pace(n, judge=armed)
            if msg:
                said.append(msg)

    run(5.0, 0.008, armed=False)  # disarmed (start-up may hold sim time): not judged
    assert said == []
    run(10.0, 0.008)  # every step takes 8 ms: half speed
    assert len(said) == 1, said
    assert said[0].startswith("host too slow for real time: sim time ran at 0.50x")
    run(5.0, 0.001)  # keeps up again
    run(5.0, 0.006)  # too slow again: said a second time
    assert len(said) == 2 and p.too_slow_reports == 2
    assert "host too slow 2 times" in p.summary()


@pytest.fixture(scope="module")
def plant():
    p = PlantThread(PlantConfig(noise=False, write_log=False))
    yield p
    p.stop()


def _late_companion(port: int, stop: threading.Event, delay: float) -> None:
    """Answers every sim time it is told with a hold setpoint, `delay` wall s after it."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.settimeout(0.05)
    s.sendto(b"hello", ("127.0.0.1", port))
    while not stop.is_set():
        try:
            data = s.recv(64)
        except TimeoutError:
            continue
        t = struct.unpack("<q", data)[0]
        deadline = time.monotonic() + delay
        while time.monotonic() < deadline and not stop.is_set():
            stop.wait(deadline - time.monotonic())
        s.sendto(struct.pack("<q3d", t, 0.0, 0.0, 0.0), ("127.0.0.1", port))
    s.close()


def test_a_late_companion_holds_sim_time_instead_of_starving_the_controls(plant):
    runner = AutopilotRunner(AutopilotConfig(port=plant.port, quiet=True, deterministic=True,
                                             sync_lag_steps=2, sync_timeout=5.0),
                             endpoints=_UdpEndpoints)
    stop = threading.Event()
    comp = threading.Thread(target=_late_companion,
                            args=(runner.endpoints.sock.getsockname()[1], stop, 0.010),
                            daemon=True)
    comp.start()
    try:
        assert runner.connect(TIMEOUT)
        ages = []
        while runner.time_usec < 600_000:  # 0.6 s of sim time, 150 steps
            runner.step(TIMEOUT)
            stamp = runner.core.last_setpoint_stamp_usec
            if stamp >= 0:
                ages.append(runner.time_usec - stamp)
        assert len(ages) > 120
        assert max(ages) <= 2 * 4000, max(ages)  # never more than 2 steps old
        assert runner.sync_timeouts == 0
        # the companion (10 ms an answer) is slower than the steps: the autopilot waited
        assert runner.sync_waits > len(ages) // 4, (runner.sync_waits, len(ages))
        assert runner.sync_wait_s > 0.5
    finally:
        stop.set()
        comp.join(TIMEOUT)
        runner.close()
