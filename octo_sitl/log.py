"""The flight log of SPEC §11: one row per log period, SI units, fixed leading columns.

`FlightLog` holds the rows in memory as one float64 array (rows x columns); extra columns
may follow the contract's. CSV is written with 15 significant digits so that the log can be
re-integrated.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

GAIN_AXES = ("x", "y", "z", "phi", "theta", "psi")

# SPEC §11, in this order.
LOG_COLUMNS: tuple[str, ...] = (
    "t", "x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "p", "q", "r",
    "x_ref", "y_ref", "z_ref", "psi_ref", "phi_ref", "theta_ref",
    "thrust", "tau_phi", "tau_theta", "tau_psi",
    "w1", "w2", "w3", "w4", "w5", "w6", "w7", "w8",
    "dist_phi",
    *(f"{k}_{axis}" for axis in GAIN_AXES for k in ("kp", "kv", "ki")),
)

# Columns after the contract's, written by `octo-sitl fly`.
EXTRA_COLUMNS: tuple[str, ...] = (
    "dist_phi_cmd",  # disturbance added to the commanded roll torque (placement `command`), N m
    "vx_ref", "vy_ref", "vz_ref",  # reference velocities, m/s (NED)
    "saturated",  # number of rotors at a speed limit during the row
)

# Rotor faults (physics/faults.py) and the controller's failure detector, after EXTRA_COLUMNS:
# health_k = thrust/torque factor of rotor k (1 healthy, 0 lost, E efficiency, -1 stuck at its
# speed), the injected truth; detected_rotor = the last rotor the detector named (0: none).
FAULT_COLUMNS: tuple[str, ...] = (
    *(f"health{k}" for k in range(1, 9)),
    "detected_rotor",
)


@dataclass
class FlightLog:
    """Rows of a flight log: `data[i, j]` is column `columns[j]` at row i."""

    columns: tuple[str, ...]
    data: np.ndarray

    def __post_init__(self) -> None:
        if self.data.ndim != 2 or self.data.shape[1] != len(self.columns):
            raise ValueError(
                f"log data has shape {self.data.shape}, expected (rows, {len(self.columns)})"
            )
        self._index = {name: i for i, name in enumerate(self.columns)}

    def __getitem__(self, name: str) -> np.ndarray:
        """One column by name (a view)."""
        try:
            return self.data[:, self._index[name]]
        except KeyError:
            raise KeyError(f"log has no column {name!r}") from None

    def __contains__(self, name: str) -> bool:
        return name in self._index

    def __len__(self) -> int:
        return self.data.shape[0]

    def write_csv(self, path: str | Path) -> None:
        """Write the log as CSV with a header row and 15 significant digits."""
        with open(path, "w", newline="") as f:
            f.write(",".join(self.columns) + "\n")
            np.savetxt(f, self.data, delimiter=",", fmt="%.15g")

    @classmethod
    def read_csv(cls, path: str | Path) -> FlightLog:
        """Read a log written by `write_csv` (empty cells read as NaN)."""
        with open(path, newline="") as f:
            header = next(csv.reader(f))
        try:  # numpy's C reader, ten times genfromtxt's speed; it refuses empty cells
            data = np.loadtxt(path, delimiter=",", skiprows=1, dtype=float, ndmin=2)
        except ValueError:
            data = np.atleast_2d(np.genfromtxt(path, delimiter=",", skip_header=1,
                                               dtype=float))
        if data.size == 0:
            data = np.empty((0, len(header)))
        return cls(tuple(header), data)
