"""Wall-clock pacing of a lockstep plant (`plant --speed k`), with its deadline accounting.

Step n is due at wall0 + n dt / k. A step that ends before its time sleeps until then; one
that ends later is late (a missed deadline). A short lag is caught up by running the next
steps without sleeping; a lag beyond `max_lag_s` is not (the clock is re-based: sim time
falls behind the wall clock instead of sprinting, which would feed a free-running companion
a burst of samples it cannot answer in time). When sim time runs slower than `too_slow` x
the asked speed over a `window_s` of wall time, `pace` says so once, and again only
after the host has kept up for a window.

The clock and the sleep are injectable, so the accounting is tested without timing.
"""

from __future__ import annotations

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
