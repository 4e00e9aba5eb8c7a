"""The autopilot runner's text logs: operator events (events.log and stderr, wall-clock stamp
and sim time in s) and estimate.csv (the estimate against HIL_STATE_QUATERNION truth, NED m,
m/s, rad)."""

from __future__ import annotations

from datetime import datetime
from pathlib import Path
from typing import Any, TextIO

from octo_sitl.autopilot.core import AutopilotCore
from octo_sitl.autopilot.flight_control import quaternion_to_euler


class EventLog:
    """Operator events to stderr and events.log (flushed per line)."""

    def __init__(self, path: Path | None, echo: TextIO | None) -> None:
        self._f = open(path, "a", buffering=1) if path else None  # noqa: SIM115
        self._echo = echo
        self.lines: list[str] = []

    def __call__(self, text: str, sim_time: float | None = None) -> None:
        sim = f" sim={sim_time:.3f}s" if sim_time is not None else ""
        line = f"{datetime.now().isoformat(timespec='milliseconds')}{sim} {text}"
        self.lines.append(line)
        if len(self.lines) > 10000:
            del self.lines[:5000]
        if self._f:
            self._f.write(line + "\n")
        if self._echo:
            print(line, file=self._echo, flush=True)

    def close(self) -> None:
        if self._f:
            self._f.close()
            self._f = None


class EstimateLog:
    """estimate.csv: the estimate against HIL_STATE_QUATERNION truth, for accuracy checks;
    one row per `every` steps with truth. Truth north/east are projected around the
    estimator's home (so they include the GPS error at home), truth down is from the
    barometer's reference altitude (the take-off point)."""

    COLUMNS = ("t", "x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi",
               "x_true", "y_true", "z_true", "vx_true", "vy_true", "vz_true", "phi_true",
               "theta_true", "psi_true", "armed", "mode")

    def __init__(self, path: Path, every: int) -> None:
        self._f = open(path, "w")  # noqa: SIM115
        self._f.write(",".join(self.COLUMNS) + "\n")
        self._fmt = ",".join(["%.9g"] * len(self.COLUMNS))  # = f"{v:.9g}" for each value
        self.every = max(1, every)
        self._n = 0
        self._rows: list[str] = []

    def add(self, core: AutopilotCore, truth: Any) -> None:
        self._n += 1
        if truth is None or self._n < self.every:
            return
        self._n = 0
        est = core.estimator
        proj = est.projection
        if proj is None:
            return
        tn, te, _ = proj.to_ned(truth.latitude_deg, truth.longitude_deg, truth.altitude_m)
        td = est.baro_reference - truth.altitude_m
        te_ = quaternion_to_euler(truth.quaternion)
        row = (truth.time_usec * 1e-6, *est.position, *est.velocity, *est.euler, tn, te, td,
               *truth.velocity, *te_, int(core.armed), int(core.commander.mode))
        self._rows.append(self._fmt % row)
        if len(self._rows) >= 500:
            self.flush()

    def flush(self) -> None:
        if self._rows:
            self._f.write("\n".join(self._rows) + "\n")
            self._rows.clear()
            self._f.flush()

    def close(self) -> None:
        self.flush()
        self._f.close()
