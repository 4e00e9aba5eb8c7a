"""The vehicle as data: read and validate the vehicle part of an airframe YAML
(`airframe/octo_mini.yaml`): mass properties, rotors, motors, limits, ground, hull, aero.

Everything is converted once to SI (rad, rad/s) here; the rest of the code never sees RPM or
degrees. Errors name the file and the key. The controller's sections of the same file
(`fuzzy`, `fixed_gains`, `gain_sets`) stay raw in `Airframe.document`: control/airframe_tables.py
builds the controller's tables from them (`load_airframe` there loads the whole file).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from octo_sitl import yaml_io
from octo_sitl.errors import ConfigError

RPM = 2.0 * math.pi / 60.0  # rad/s per RPM
SPINS = {"ccw": 1.0, "cw": -1.0}

# The airframe that ships with the repository.
DEFAULT_AIRFRAME = Path(__file__).resolve().parents[2] / "airframe" / "octo_mini.yaml"


@dataclass(frozen=True)
class Airframe:
    """An octorotor: mass properties, rotor geometry and limits (SI); the YAML as loaded in
    `document` (its controller sections raw)."""

    name: str
    source: str  # file it was loaded from
    mass: float  # m, kg
    gravity: float  # g, m/s^2
    arm_length: float  # d, m
    thrust_coefficient: float  # c_T, N s^2 (f_k = c_T omega_k^2)
    torque_coefficient: float  # c_Q, N m s^2 (Q_k = c_Q omega_k^2)
    inertia: np.ndarray  # J, (3, 3) kg m^2, body FRD
    rotor_position: np.ndarray  # (8, 3) m, body FRD
    rotor_spin: np.ndarray  # (8,) +1 ccw seen from above (reaction yaws +psi), -1 cw
    rotor_speed_min: float  # rad/s
    rotor_speed_max: float  # rad/s
    motor_time_constant: float  # s, 0 = ideal motors
    force_z_limit: tuple[float, float]  # F_zd saturation, N
    torque_limit: tuple[float, float]  # tau_d saturation, N m
    tilt_max: float  # rad, bound on phi_d and theta_d
    min_cos_tilt: float  # lower bound of cos(phi) cos(theta) in Eq. (18)
    crash_speed: float  # m/s
    crash_tilt: float  # rad
    drag_area: float = 0.05  # C_D A, m^2 (not in the paper; used by the dryden wind model)
    propeller_radius: float = 0.0  # m
    hull_radius: float = 0.0  # m, the sphere that meets the world (arm + propeller radius)
    hull_crash_speed: float = 2.0  # m/s into a wall, pipe or ceiling above which it is a crash
    document: dict[str, Any] = field(repr=False, default_factory=dict)  # the YAML as loaded

    @property
    def hover_thrust(self) -> float:
        """m g, N."""
        return self.mass * self.gravity

    @property
    def hover_rotor_speed(self) -> float:
        """Rotor speed at which eight rotors carry m g, rad/s."""
        return math.sqrt(self.hover_thrust / (len(self.rotor_spin) * self.thrust_coefficient))


class Reader:
    """Typed access to nested YAML keys with errors that name file and key."""

    def __init__(self, doc: dict, where: str) -> None:
        self.doc = doc
        self.where = where

    def get(self, path: str, default: Any = ...) -> Any:
        node: Any = self.doc
        for part in path.split("."):
            if not isinstance(node, dict) or part not in node:
                if default is not ...:
                    return default
                raise ConfigError(f"{self.where}: missing key {path}")
            node = node[part]
        return node

    def number(self, path: str, default: Any = ..., *, positive: bool = False,
               nonneg: bool = False) -> float:
        v = self.get(path, default)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ConfigError(f"{self.where}: {path} must be a finite number, got {v!r}")
        if positive and not v > 0:
            raise ConfigError(f"{self.where}: {path} must be > 0, got {v!r}")
        if nonneg and v < 0:
            raise ConfigError(f"{self.where}: {path} must be >= 0, got {v!r}")
        return float(v)

    def interval(self, path: str) -> tuple[float, float]:
        v = self.get(path)
        if (not isinstance(v, list) or len(v) != 2
                or not all(isinstance(x, int | float) and not isinstance(x, bool)
                           and math.isfinite(x) for x in v)):
            raise ConfigError(f"{self.where}: {path} must be [min, max], got {v!r}")
        lo, hi = float(v[0]), float(v[1])
        if not lo < hi:
            raise ConfigError(f"{self.where}: {path} needs min < max, got {v!r}")
        return lo, hi


def read_document(path: str | Path | None = None) -> tuple[dict, str]:
    """The airframe YAML at `path` (the repository's octo_mini when None) as a mapping, and the
    name to use in errors."""
    if path is None and not DEFAULT_AIRFRAME.is_file():
        raise ConfigError(f"the default airframe {DEFAULT_AIRFRAME} is missing (install from a "
                          "checkout with `pip install -e .`, or pass --airframe FILE)")
    path = Path(path) if path is not None else DEFAULT_AIRFRAME
    where = str(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ConfigError(f"{where}: cannot read airframe: {e.strerror}") from None
    return yaml_io.load_mapping(text, where), where


def load_vehicle(path: str | Path | None = None) -> Airframe:
    """Load and validate the vehicle part of an airframe YAML (octo_mini when `path` is None)."""
    return parse_vehicle(*read_document(path))


def parse_vehicle(doc: dict, where: str) -> Airframe:
    """Build an Airframe from a loaded YAML document; `where` names it in errors."""
    r = Reader(doc, where)
    mass = r.number("vehicle.mass_kg", positive=True)
    gravity = r.number("vehicle.gravity_m_s2", positive=True)
    arm = r.number("vehicle.arm_length_m", positive=True)
    c_t = r.number("vehicle.thrust_coefficient_N_s2", positive=True)
    c_q = r.number("vehicle.torque_coefficient_N_m_s2", positive=True)
    j = {k: r.number(f"vehicle.inertia_kg_m2.{k}")
         for k in ("Jxx", "Jyy", "Jzz", "Jxy", "Jyz", "Jxz")}
    inertia = np.array([
        [j["Jxx"], j["Jxy"], j["Jxz"]],
        [j["Jxy"], j["Jyy"], j["Jyz"]],
        [j["Jxz"], j["Jyz"], j["Jzz"]],
    ])
    eig = np.linalg.eigvalsh(inertia)
    if not eig.min() > 0:
        raise ConfigError(
            f"{where}: vehicle.inertia_kg_m2 is not positive definite "
            f"(eigenvalues {', '.join(f'{e:.4g}' for e in eig)})"
        )

    rotors = r.get("rotors")
    if not isinstance(rotors, list) or len(rotors) != 8:
        raise ConfigError(f"{where}: rotors must list exactly 8 rotors (m1..m8), "
                          f"got {len(rotors) if isinstance(rotors, list) else rotors!r}")
    positions, spins = [], []
    for k, rotor in enumerate(rotors):
        key = f"rotors[{k}]"
        if not isinstance(rotor, dict):
            raise ConfigError(f"{where}: {key} must be a mapping with angle_deg and spin")
        angle = Reader(rotor, where).number("angle_deg") if "angle_deg" in rotor else None
        if angle is None:
            raise ConfigError(f"{where}: missing key {key}.angle_deg")
        spin = rotor.get("spin")
        if spin not in SPINS:
            raise ConfigError(f"{where}: {key}.spin must be 'ccw' or 'cw', got {spin!r}")
        a = math.radians(angle)  # clockwise from the nose seen from above: x -> y in FRD
        positions.append((arm * math.cos(a), arm * math.sin(a), 0.0))
        spins.append(SPINS[spin])

    w_min = r.number("motors.speed_min_rpm", nonneg=True) * RPM
    w_max = r.number("motors.speed_max_rpm", positive=True) * RPM
    if not w_min < w_max:
        raise ConfigError(f"{where}: motors.speed_min_rpm must be < motors.speed_max_rpm")
    tau_m = r.number("motors.time_constant_s", 0.0, nonneg=True)

    force_z = r.interval("limits.force_z_N")
    torque = r.interval("limits.torque_N_m")
    tilt = r.number("limits.tilt_max_deg", positive=True)
    if tilt >= 90.0:
        raise ConfigError(f"{where}: limits.tilt_max_deg must be < 90, got {tilt}")
    min_cos = r.number("limits.min_cos_tilt", 0.2, positive=True)
    if min_cos > 1.0:
        raise ConfigError(f"{where}: limits.min_cos_tilt must be in (0, 1], got {min_cos}")

    crash_speed = r.number("ground.crash_speed_m_s", 2.0, positive=True)
    prop = r.number("vehicle.propeller_radius_m", 0.0, nonneg=True)
    hull = r.get("hull", None)
    if hull is not None:
        if not isinstance(hull, dict):
            raise ConfigError(f"{where}: hull must be a mapping (shape, radius_m, "
                              "crash_speed_m_s)")
        extra = sorted(str(k) for k in hull if k not in ("shape", "radius_m", "crash_speed_m_s"))
        if extra:
            raise ConfigError(f"{where}: unknown key hull.{extra[0]} (allowed: crash_speed_m_s, "
                              "radius_m, shape)")
        if hull.get("shape", "sphere") != "sphere":
            raise ConfigError(f"{where}: hull.shape must be 'sphere' (the only hull shape so "
                              f"far), got {hull.get('shape')!r}")
    hull_radius = r.number("hull.radius_m", arm + prop, positive=True)
    hull_crash = r.number("hull.crash_speed_m_s", crash_speed, positive=True)

    return Airframe(
        name=str(doc.get("name", Path(where).stem)),
        source=where,
        mass=mass,
        gravity=gravity,
        arm_length=arm,
        thrust_coefficient=c_t,
        torque_coefficient=c_q,
        inertia=inertia,
        rotor_position=np.array(positions),
        rotor_spin=np.array(spins),
        rotor_speed_min=w_min,
        rotor_speed_max=w_max,
        motor_time_constant=tau_m,
        force_z_limit=force_z,
        torque_limit=torque,
        tilt_max=math.radians(tilt),
        min_cos_tilt=min_cos,
        crash_speed=crash_speed,
        crash_tilt=math.radians(r.number("ground.crash_tilt_deg", 60.0, positive=True)),
        drag_area=r.number("aero.drag_area_m2", 0.05, positive=True),
        propeller_radius=prop,
        hull_radius=hull_radius,
        hull_crash_speed=hull_crash,
        document=doc,
    )
