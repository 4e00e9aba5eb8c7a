"""The airframe the controller flies: the vehicle data plus its controller tables.

An airframe YAML holds the vehicle (read by vehicle/airframe.py, pure data) and the
controller's sections: `fuzzy` (the paper's fuzzy PIV tables, Table 1) and `fixed_gains`
(kp, kv, ki per system, for `--fixed-gains`). `load_airframe` reads the whole file and builds
both tables here, where the control objects live; `gain_sets` stays raw in the document
(control/gain_sets.py reads it).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from octo_sitl.control.fuzzy import SYSTEMS, FuzzyTables
from octo_sitl.control.fuzzy_config import parse_fuzzy
from octo_sitl.errors import ConfigError
from octo_sitl.vehicle.airframe import Airframe, Reader, parse_vehicle, read_document

GAINS = ("kp", "kv", "ki")  # columns of fixed_gains


@dataclass(frozen=True, kw_only=True)
class ControlledAirframe(Airframe):
    """An Airframe with its controller tables: `fuzzy`, the fuzzy PIV tables; `fixed_gains`
    (6, 3), kp, kv, ki (columns, `GAINS`) per system in `SYSTEMS` order (x, y, z: 1/s^2, 1/s,
    1/s^3 of position; roll, pitch, yaw: of angle)."""

    fuzzy: FuzzyTables
    fixed_gains: np.ndarray


def parse_fixed_gains(doc: dict, where: str) -> np.ndarray:
    """The (6, 3) `fixed_gains` section of an airframe document; errors name file and key."""
    r = Reader(doc, where)
    fixed = np.zeros((len(SYSTEMS), len(GAINS)))
    for i, name in enumerate(SYSTEMS):
        for j, k in enumerate(GAINS):
            fixed[i, j] = r.number(f"fixed_gains.{name}.{k}", nonneg=True)
    return fixed


def with_tables(vehicle: Airframe, doc: dict, where: str) -> ControlledAirframe:
    """`vehicle` with the controller tables of `doc` (its airframe YAML)."""
    fuzzy_doc = Reader(doc, where).get("fuzzy")
    if not isinstance(fuzzy_doc, dict):
        raise ConfigError(f"{where}: fuzzy must be a mapping")
    data = {f.name: getattr(vehicle, f.name) for f in fields(Airframe)}
    return ControlledAirframe(**data, fuzzy=parse_fuzzy(fuzzy_doc, where),
                              fixed_gains=parse_fixed_gains(doc, where))


def parse_airframe(doc: dict, where: str) -> ControlledAirframe:
    """Build a ControlledAirframe from a loaded YAML document; `where` names it in errors."""
    return with_tables(parse_vehicle(doc, where), doc, where)


def load_airframe(path: str | Path | None = None) -> ControlledAirframe:
    """Load and validate an airframe YAML (the repository's octo_mini when `path` is None)."""
    return parse_airframe(*read_document(path))
