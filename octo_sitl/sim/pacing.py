"""Wall-clock pacing of a lockstep plant (`plant --speed k`), with its deadline accounting.

Step n is due at wall0 + n dt / k. A step that ends before its time sleeps until then; one
that ends later is late (a missed deadline). A short lag is caught up by running the next
steps without sleeping; a lag beyond `max_lag_s` is not (the clock is re-based: sim time
falls behind the wall clock instead of sprinting, which would feed a free-running companion
a burst of samples it cannot answer in time). When sim time runs slower than `too_slow` x
the asked speed over a `window_s` of wall time, `pace` says so once, and again only
after the host has kept up for a window.

The clock and the sleep are injectable, so the accounting is tested without timing.
`realtime_thread` gives the paced thread a real-time policy where the host allows it.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field


@dataclass
class Pacer:
    """Paces steps of `dt` s of sim time at `speed` x the wall clock (speed > 0)."""

    dt: float  # s of sim time per step
    speed: float  # sim s per wall s asked for
    max_lag_s: float = 0.1  # wall s of lag caught up by sprinting; more is dropped
    too_slow: float = 0.9  # sim speed / asked speed below which the host is too slow
    window_s: float = 2.0  # wall s over which the speed is judged
    clock: Callable[[], float] = time.monotonic
    sleep: Callable[[float], None] = time.sleep
    steps: int = 0  # steps paced
    late: int = 0  # steps that ended more than one step after their time
    worst_lag_s: float = 0.0  # the largest lag seen, wall s
    rebased: int = 0  # times the lag exceeded max_lag_s and was dropped
    dropped_s: float = 0.0  # wall s of lag dropped in all
    too_slow_reports: int = 0
    _wall0: float = field(default=0.0, repr=False)
    _start: float = field(default=0.0, repr=False)
    _win_wall: float = field(default=0.0, repr=False)
    _win_step: int = field(default=0, repr=False)
    _slow: bool = field(default=False, repr=False)

    def start(self) -> None:
        """Step 0 is now."""
        self._wall0 = self._start = self._win_wall = self.clock()

    def pace(self, n: int, judge: bool = True) -> str | None:
        """After step n - 1 ended: sleep until step n is due (or account for the lag).
        Returns a one-line message when the host has just become too slow, else None.
        `judge` False (e.g. disarmed: start-up holds sim time on purpose) restarts the
        speed window instead."""
        self.steps = n
        period = self.dt / self.speed
        target = self._wall0 + n * period
        now = self.clock()
        if target > now:
            self.sleep(target - now)
            now = target
        else:
            lag = now - target
            self.worst_lag_s = max(self.worst_lag_s, lag)
            if lag > period:
                self.late += 1
            if lag > self.max_lag_s:
                self.rebased += 1
                self.dropped_s += lag
                self._wall0 = now - n * period
        if not judge:
            self._win_wall, self._win_step = now, n
            return None
        return self._judge(n, now)

    def _judge(self, n: int, now: float) -> str | None:
        span = now - self._win_wall
        if span < self.window_s:
            return None
        ratio = (n - self._win_step) * self.dt / span / self.speed
        self._win_wall, self._win_step = now, n
        if ratio >= self.too_slow:
            self._slow = False
            return None
        if self._slow:
            return None
        self._slow = True
        self.too_slow_reports += 1
        return (f"host too slow for real time: sim time ran at {ratio * self.speed:.2f}x the "
                f"wall clock over the last {span:.1f} s (asked {self.speed:g}x); {self.late} "
                f"steps late so far; sim time falls behind rather than the controls")

    def summary(self) -> str:
        """One line: sim speed against the wall clock and the missed deadlines."""
        wall = self.clock() - self._start
        sim = self.steps * self.dt
        ratio = sim / wall if wall > 0 else float("nan")
        return (f"sim {sim:.2f} s in {wall:.2f} s wall ({ratio:.2f}x, asked {self.speed:g}x); "
                f"{self.late} of {self.steps} steps late by more than a step, worst "
                f"{self.worst_lag_s * 1e3:.0f} ms; {self.rebased} lags over "
                f"{self.max_lag_s * 1e3:.0f} ms dropped ({self.dropped_s:.2f} s); "
                f"host too slow {self.too_slow_reports} times")


PLANT_SCHED_ENV = "OCTO_SITL_PLANT_SCHED"  # "fifo" (default) or "normal": a paced world's policy


def realtime_thread(events) -> Callable[[], None] | None:
    """Run the calling thread at SCHED_FIFO priority 99 where the host allows it (root; PX4
    SITL then runs its own threads SCHED_FIFO, its simulator receiver at 99:
    SimulatorMavlink.cpp, simulator_mavlink_main spawns it at SCHED_PRIORITY_MAX): a PX4
    woken by its HIL_SENSOR then waits until the plant has written every vehicle's and
    blocks, instead of preempting it between two writes (measured, docs/swarm.md).
    OCTO_SITL_PLANT_SCHED=normal keeps the normal policy. One `realtime` event on
    `events` (an EventLog) either way; returns the function that restores the thread's
    policy (None: unchanged)."""
    raw = os.environ.get(PLANT_SCHED_ENV, "fifo")
    want = raw.strip().lower()
    if want not in ("fifo", "normal"):
        events.emit("realtime", f"{PLANT_SCHED_ENV}={raw!r} is neither fifo nor normal: "
                                f"normal scheduling")
        return None
    if want == "normal":
        events.emit("realtime", f"world thread at normal scheduling ({PLANT_SCHED_ENV}=normal)")
        return None
    if not hasattr(os, "SCHED_FIFO"):
        events.emit("realtime", "world thread not real-time (no SCHED_FIFO on this host): "
                                "normal scheduling")
        return None
    top = os.sched_get_priority_max(os.SCHED_FIFO)
    try:
        old = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(top))
    except OSError as e:
        events.emit("realtime", f"world thread not real-time ({e.strerror or e}): normal "
                                f"scheduling")
        return None
    events.emit("realtime", f"world thread SCHED_FIFO {top} (the paced lockstep; "
                            f"{PLANT_SCHED_ENV}=normal to keep it normal)")

    def restore() -> None:
        try:
            os.sched_setscheduler(0, *old)
        except OSError:
            pass
    return restore
