"""MAV_CMD_PREFLIGHT_CALIBRATION as PX4 v1.15 runs it in SITL: the "[cal]" messages a ground
station (QGC's sensor setup, MAVSDK's `calibration` plugin) follows, in sim time.

PX4 v1.15 src/modules/commander/Commander.cpp: TEMPORARILY_REJECTED while armed or while the
worker thread is busy (a calibration still running); param1 = 1 gyro, param5 = 1 accelerometer,
param5 = 2 level horizon (board offsets), each ACCEPTED and run by the worker thread
(gyro_calibration.cpp, accelerometer_calibration.cpp, level_calibration.cpp), which reports
with STATUSTEXT lines "[cal] ..." (calibration_messages.h, protocol version 2). Timings below
were measured on PX4 v1.15.4 SITL with our plant, the vehicle at rest on the ground:
- gyro: started, progress <0>..<100> every 0.1 s, done after 1.06 s; a request at once after
  "done" (MAVSDK's example asks for the accelerometer next) is still TEMPORARILY_REJECTED;
- accelerometer: the vehicle is never turned over in SITL, so PX4 measures the down side
  (its mean specific force), then asks for the other sides five times, 3.8 s apart, and fails
  26 s after the start with "calibration failed: timeout: no motion";
- level: progress in steps of 20, done after 0.65 s.
After its last line ("calibration done" or "calibration failed") each procedure's worker
sleeps 600 ms "to give this message enough time to propagate" before it returns
(gyro_calibration.cpp, accelerometer_calibration.cpp, level_calibration.cpp:
px4_usleep(600000), sim time in lockstep); worker_thread.cpp marks the task finished after
that, and Commander::run's next pass (every COMMANDER_MONITORING_INTERVAL, 10 ms:
checkWorkerThread) resets it to idle: only then is a new request ACCEPTED. Measured on
PX4 v1.15.4 SITL (tools/calibration_busy.py): 580-592 ms of sim time from the client's
receipt of "calibration done: gyro" to the first ACCEPTED (6 runs, load 9.6), 588-628 ms
with two busy loops beside (5 runs, load 17: the client's round trips are slower).
Magnetometer, baro, RC, airspeed and ESC calibrations are not modelled: UNSUPPORTED, with a
reason (PX4 would run them).
"""

from __future__ import annotations

from dataclasses import dataclass

from octo_sitl.autopilot.interface import CommandResult, StatusText

SEV_CRITICAL, SEV_INFO = 2, 6
PROPAGATE_S = 0.6  # the worker sleeps this long after its last line, then ends
COMMANDER_PASS_US = 10_000  # the commander's loop period: it sees the ended worker on a pass
_SIDES = "back front left right up down"


@dataclass(frozen=True)
class _Line:
    at: float  # s after the start
    severity: int
    text: str  # "{result}" is the measured down side's mean specific force


def _gyro() -> list[_Line]:
    lines = [_Line(0.05, SEV_INFO, "[cal] calibration started: 2 gyro")]
    lines += [_Line(0.10 + 0.1 * k, SEV_INFO, f"[cal] progress <{10 * k}>") for k in range(11)]
    return lines + [_Line(1.06, SEV_INFO, "[cal] calibration done: gyro")]


def _level() -> list[_Line]:
    lines = [_Line(0.05, SEV_INFO, "[cal] calibration started: 2 level")]
    lines += [_Line(0.10 + 0.09 * k, SEV_INFO, f"[cal] progress <{20 * k}>") for k in range(6)]
    return lines + [_Line(0.61, SEV_INFO, "[cal] progress <100>"),
                    _Line(0.65, SEV_INFO, "[cal] calibration done: level")]


def _accel() -> list[_Line]:
    i = SEV_INFO
    lines = [_Line(0.0, i, "[cal] calibration started: 2 accel"),
             _Line(0.0, i, f"[cal] pending: {_SIDES}"),
             _Line(0.05, i, "[cal] hold vehicle still on a pending side"),
             _Line(2.40, i, "[cal] detected rest position, hold still..."),
             _Line(3.71, i, "[cal] down orientation detected"),
             _Line(3.76, i, "[cal] down orientation detected"),
             _Line(3.81, i, "[cal] Hold still, measuring down side"),
             _Line(6.78, i, "[cal] down side result: {result}"),
             _Line(6.83, i, "[cal] progress <17>"),
             _Line(6.88, i, "[cal] down side done, rotate to a different side"),
             _Line(6.93, i, "[cal] down side done, rotate to a different side")]
    for k in range(5):  # PX4 gives up after five more attempts without motion
        t = 7.07 + 3.8 * k
        lines += [_Line(t, i, "[cal] pending: back front left right up"),
                  _Line(t + 0.05, i, "[cal] hold vehicle still on a pending side"),
                  _Line(t + 2.43, i, "[cal] detected rest position, hold still..."),
                  _Line(t + 3.73, i, "[cal] down side already completed")]
    return lines + [_Line(26.04, SEV_CRITICAL, "[cal] calibration failed: timeout: no motion"),
                    _Line(26.08, SEV_CRITICAL, "[cal] calibration failed: accel")]


class Calibration:
    """The calibration worker: one procedure at a time, its lines released as sim time
    passes (`step`). While a line is pending, and after the last one until the first
    commander pass (a multiple of COMMANDER_PASS_US of sim time) PROPAGATE_S or more after
    it, it is busy (PX4's `_worker_thread.isBusy()`: not idle)."""

    def __init__(self) -> None:
        self._lines: list[_Line] = []
        self._start_us = 0
        self._busy_until_us = -1
        self._down: list[tuple[float, float, float]] = []  # accel samples of the down side

    def busy(self, now_us: int) -> bool:
        return bool(self._lines) or now_us < self._busy_until_us

    def start(self, params: tuple[float, ...], now_us: int, armed: bool
              ) -> tuple[CommandResult, str]:
        """PREFLIGHT_CALIBRATION's seven params, as Commander.cpp reads them."""
        if armed or self.busy(now_us):
            return CommandResult.TEMPORARILY_REJECTED, ""
        p = [int(v) if v == v and abs(v) < 1e6 else 0 for v in params[:7]]
        p += [0] * (7 - len(p))
        if p[0] == 1:
            procedure = _gyro()
        elif p[4] == 1:
            procedure = _accel()
        elif p[4] == 2:
            procedure = _level()
        elif p[1] == 1 or p[2] == 1 or p[3] in (1, 2) or p[4] == 4 or p[5] in (1, 2) \
                or p[6] == 1:
            return CommandResult.UNSUPPORTED, "calibration: only gyro, accelerometer and " \
                                              "level are modelled by octo-sitl"
        elif p[3] == 0 and not any(p):
            return CommandResult.ACCEPTED, ""  # "RC calibration ended": nothing to end
        else:
            return CommandResult.UNSUPPORTED, ""
        self._lines, self._start_us, self._down = procedure, now_us, []
        return CommandResult.ACCEPTED, ""

    def step(self, now_us: int, accel: tuple[float, float, float]) -> list[StatusText]:
        """The lines due at `now_us` (sim time); `accel` is the IMU's specific force (FRD,
        m/s^2), averaged while the down side is measured."""
        if not self._lines:
            return []
        t = (now_us - self._start_us) * 1e-6
        if 3.81 <= t < 6.78:
            self._down.append(accel)
        out = []
        while self._lines and self._lines[0].at <= t:
            line = self._lines.pop(0)
            text = line.text
            if "{result}" in text:
                n = max(len(self._down), 1)
                mean = [sum(a[k] for a in self._down) / n for k in range(3)] \
                    if self._down else list(accel)
                text = text.format(result=f"[{mean[0]:.3f} {mean[1]:.3f} {mean[2]:.3f}]")
            out.append(StatusText(line.severity, text))
        if not self._lines:
            end = now_us + int(PROPAGATE_S * 1e6)
            self._busy_until_us = -(-end // COMMANDER_PASS_US) * COMMANDER_PASS_US
        return out
