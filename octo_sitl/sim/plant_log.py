"""The plant's truth log: log.csv (PLANT_LOG_COLUMNS, SPEC §11) written in chunks, its rows
accumulated over lockstep steps, and log.ulg from the same rows (flight_ulog.py)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from octo_sitl.flight_ulog import write_flight_ulog
from octo_sitl.log import LOG_COLUMNS, FlightLog

EXTRA_LOG_COLUMNS: tuple[str, ...] = (
    "time_usec",  # HIL_SENSOR time of the row's first step, us
    "armed",  # 1 when the row's commands were armed
    *(f"c{k}" for k in range(1, 9)),  # controls driving m1..m8 after clamping, mean over the row
    "clamped",  # channel values clamped during the row
    *(f"health{k}" for k in range(1, 9)),  # rotor faults (log.FAULT_COLUMNS), at the row's end
)
PLANT_LOG_COLUMNS = LOG_COLUMNS + EXTRA_LOG_COLUMNS


class CsvLog:
    """log.csv written in chunks: `fmt` formats the variable values of one row (15 significant
    digits); columns the plant does not know are constant text (nan) inside `fmt`."""

    def __init__(self, path: Path, columns: tuple[str, ...], fmt: str,
                 chunk: int = 1000) -> None:
        if fmt.count(",") != len(columns) - 1:
            raise ValueError("row format does not match the columns")
        self.path = path
        self._f = open(path, "w", newline="")  # noqa: SIM115
        self._f.write(",".join(columns) + "\n")
        self._fmt = fmt
        self._rows: list[tuple] = []
        self._chunk = chunk
        self.columns = columns
        self.kept: list[np.ndarray] = []  # every row (float64 blocks), for log.ulg at the end

    def append(self, row: tuple) -> None:
        self._rows.append(row)
        if len(self._rows) >= self._chunk:
            self.flush()

    def flush(self) -> None:
        if self._rows:
            fmt = self._fmt
            self._f.write("".join([fmt % r for r in self._rows]))
            self.kept.append(np.array(self._rows, np.float64))
            self._rows.clear()
            self._f.flush()

    def close(self) -> None:
        self.flush()
        self._f.close()

    def write_ulog(self, path: Path) -> float:
        """The rows as ULog (flight_ulog.py: truth as PX4's *_groundtruth topics, the controls
        as actuator_motors, on the HIL clock); returns the wall time it took, s."""
        t0 = time.perf_counter()
        cells = self._fmt.strip().split(",")
        var = [i for i, c in enumerate(cells) if c.startswith("%")]
        n = sum(len(b) for b in self.kept)
        data = np.full((n, len(cells)), np.nan)
        for i, c in enumerate(cells):
            if not c.startswith("%"):
                data[:, i] = float(c)
        if n:
            data[:, var] = np.concatenate(self.kept)
        write_flight_ulog(FlightLog(self.columns, data), path, source="OCTO_SITL_PLANT",
                          time_column="time_usec", time_unit=1e-6)
        self.kept = []
        return time.perf_counter() - t0


# One log.csv row (PLANT_LOG_COLUMNS): state (13), references (unknown), commanded Gamma (4),
# rotor speeds (8), dist_phi (0: no disturbance in the plant), gains (unknown), extras.
_G = "%.15g"
ROW_FORMAT = ",".join([_G] * 13 + ["nan"] * 6 + [_G] * 12 + ["0"] + ["nan"] * 18
                      + ["%d", "%d"] + [_G] * 8 + ["%d"] + [_G] * 8) + "\n"


class LogRow:
    """Accumulates one log row over one or more lockstep steps (SPEC §11)."""

    __slots__ = ("head", "n", "u", "w2", "c", "clamped", "armed")

    def __init__(self) -> None:
        self.n = 0
        self.head: tuple = ()
        self.u = np.zeros(8)  # sum of the steps' mean omega^2 (applied)
        self.w2 = np.zeros(8)  # sum of the steps' commanded omega^2
        self.c = np.zeros(8)  # sum of the controls
        self.clamped = 0
        self.armed = 0

    def start(self, head: tuple) -> None:
        self.head = head
        self.n = 0
        self.u[:] = 0.0
        self.w2[:] = 0.0
        self.c[:] = 0.0
        self.clamped = 0
