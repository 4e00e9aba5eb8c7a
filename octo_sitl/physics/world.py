"""Worlds: where the vehicle flies (the positioning available there and the geometry), from a
YAML (docs/worlds.md). Built in: octo_sitl/data/worlds/{outdoor,room,pipe}.yaml.

Coordinates are the local NED frame of the flight, m: x north, y east, z down, origin on the
floor where the vehicle starts (PX4's home). The floor is z = 0 (the ground of
physics/dynamics.py); a ceiling, walls (boxes, optionally yawed about the vertical) and pipes
(cylindrical shells along any axis, open at both ends) are packed into the array that the
compiled contact kernel (physics/collision.py) reads.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from octo_sitl import yaml_io
from octo_sitl.errors import ConfigError
from octo_sitl.physics import collision as col

POSITIONING = ("gps", "mocap", "flow", "range")  # sources a world may declare
FLOWN_POSITIONING = ("gps", "mocap", "range", "flow")  # what the plant serves
DEFAULT_WORLD = "outdoor"
PIPE_WALL_THICKNESS = 0.01  # m, default shell thickness

_TOP_KEYS = {"name", "description", "positioning", "floor", "ceiling", "walls", "pipes"}
_WALL_KEYS = {"name", "centre_m", "size_m", "yaw_deg"}
_PIPE_KEYS = {"name", "centre_m", "axis", "radius_m", "length_m", "wall_thickness_m"}


@dataclass(frozen=True)
class Wall:
    """A box: centre (NED, m), full sizes along its own x, y, z (m), yaw about down (rad)."""

    name: str
    centre: tuple[float, float, float]
    size: tuple[float, float, float]
    yaw: float = 0.0

    def corners_xy(self) -> np.ndarray:
        """(5, 2) north, east of its outline seen from above, closed."""
        hx, hy = self.size[0] / 2.0, self.size[1] / 2.0
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        local = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy], [hx, hy]])
        rot = np.array([[c, -s], [s, c]])
        return local @ rot.T + np.array(self.centre[:2])


@dataclass(frozen=True)
class Pipe:
    """A cylindrical shell along the unit `axis` through `centre` (NED, m), open at both
    ends: inner radius, length, wall thickness (m)."""

    name: str
    centre: tuple[float, float, float]
    axis: tuple[float, float, float]
    radius: float
    length: float
    wall_thickness: float = PIPE_WALL_THICKNESS


@dataclass(frozen=True)
class World:
    """Positioning sources and geometry of a world (NED, m)."""

    name: str
    source: str
    positioning: tuple[str, ...]
    ceiling: float | None = None  # height above the floor, m (None: open sky)
    walls: tuple[Wall, ...] = ()
    pipes: tuple[Pipe, ...] = ()
    description: str = ""
    document: dict[str, Any] = field(repr=False, default_factory=dict)

    @property
    def has_geometry(self) -> bool:
        """Anything but the floor."""
        return self.ceiling is not None or bool(self.walls) or bool(self.pipes)

    @property
    def label(self) -> str:
        """"world 'room'" for a built-in world, "world 'x' (FILE)" for a file's."""
        w = f"world '{self.name}'"
        return w if self.source == w else f"{w} ({self.source})"

    @property
    def has_gps(self) -> bool:
        return "gps" in self.positioning

    def primitive_names(self) -> list[str]:
        """Names in the order of the rows of `array()`."""
        return ([f"wall '{w.name}'" for w in self.walls] + [f"pipe '{p.name}'" for p in self.pipes]
                + (["the ceiling"] if self.ceiling is not None else []))

    def array(self) -> np.ndarray:
        """The (n, W_FIELDS) geometry array of physics/collision.py (0 rows: floor only)."""
        rows = []
        for w in self.walls:
            h = [v / 2.0 for v in w.size]
            rows.append([col.W_BOX, *w.centre, *h, math.cos(w.yaw), math.sin(w.yaw),
                         math.sqrt(sum(v * v for v in h)), 0.0, 0.0])
        for p in self.pipes:
            r_out = p.radius + p.wall_thickness
            half = p.length / 2.0
            rows.append([col.W_PIPE, *p.centre, *p.axis, p.radius, r_out, half,
                         math.hypot(r_out, half), 0.0])
        if self.ceiling is not None:
            rows.append([col.W_CEILING, -self.ceiling] + [0.0] * (col.W_FIELDS - 2))
        if not rows:
            return col.no_world()
        return np.ascontiguousarray(rows, dtype=np.float64)

    def check_start(self, position: tuple[float, float, float], hull_radius: float) -> None:
        """ConfigError when the hull (sphere, m) at `position` (NED, m) reaches into the
        geometry."""
        if not self.has_geometry:
            return
        normal = np.zeros(3)
        depth, i = col.penetration(self.array(), float(position[0]), float(position[1]),
                                   float(position[2]), hull_radius, normal)
        if depth > 0.0:
            pos = ", ".join(f"{v:g}" for v in position)
            raise ConfigError(
                f"{self.source}: the start pose ({pos}) m NED is inside "
                f"{self.primitive_names()[i]}: the hull (radius {hull_radius:g} m) reaches "
                f"{depth:.3f} m into it")

    def not_flown(self) -> list[str]:
        """Declared positioning sources the plant does not serve yet."""
        return [s for s in self.positioning if s not in FLOWN_POSITIONING]


def builtin_worlds() -> list[str]:
    """Names of the worlds in octo_sitl/data/worlds/."""
    d = resources.files("octo_sitl") / "data" / "worlds"
    return sorted(p.name[:-5] for p in d.iterdir() if p.name.endswith(".yaml"))


def load_world(spec: str | Path | None = None) -> World:
    """A world from a built-in name or a YAML file (None: the outdoor world)."""
    spec = DEFAULT_WORLD if spec is None else spec
    text_spec = str(spec)
    names = builtin_worlds()
    if text_spec in names:
        res = resources.files("octo_sitl") / "data" / "worlds" / f"{text_spec}.yaml"
        where, text = f"world '{text_spec}'", res.read_text()
    else:
        path = Path(text_spec)
        if not path.is_file():
            raise ConfigError(f"world {text_spec!r}: no such file and not a built-in world "
                              f"({', '.join(names)})")
        where = str(path)
        try:
            text = path.read_text()
        except (OSError, UnicodeDecodeError) as e:
            raise ConfigError(f"{where}: cannot read world: {e}") from None
    doc = yaml_io.load_mapping(text, where)
    return parse_world(doc, where)


def _unknown(d: dict, allowed: set[str], where: str, key: str) -> None:
    extra = sorted(str(k) for k in d if k not in allowed)
    if extra:
        raise ConfigError(f"{where}: unknown key {key}{extra[0]} (allowed: "
                          f"{', '.join(sorted(allowed))})")


def _num(v: Any, where: str, key: str, *, positive: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ConfigError(f"{where}: {key} must be a finite number, got {v!r}")
    if positive and not v > 0:
        raise ConfigError(f"{where}: {key} must be > 0, got {v!r}")
    return float(v)


def _vec(v: Any, where: str, key: str, *, positive: bool = False) -> tuple[float, float, float]:
    if not isinstance(v, list) or len(v) != 3:
        raise ConfigError(f"{where}: {key} must be a list of 3 numbers, got {v!r}")
    x, y, z = (_num(a, where, key, positive=positive) for a in v)
    return x, y, z


def _mapping(v: Any, where: str, key: str) -> dict:
    if not isinstance(v, dict):
        raise ConfigError(f"{where}: {key} must be a mapping, got {v!r}")
    return v


def _list(v: Any, where: str, key: str) -> list:
    if v is None:
        return []
    if not isinstance(v, list):
        raise ConfigError(f"{where}: {key} must be a list, got {v!r}")
    return v


def parse_world(doc: dict, where: str) -> World:
    """Build a World from a loaded YAML document; `where` names it in errors."""
    _unknown(doc, _TOP_KEYS, where, "")
    pos = doc.get("positioning")
    if pos is None:
        raise ConfigError(f"{where}: missing key positioning (one or more of "
                          f"{', '.join(POSITIONING)})")
    sources = [pos] if isinstance(pos, str) else pos
    if not isinstance(sources, list) or not sources:
        raise ConfigError(f"{where}: positioning must name one or more of "
                          f"{', '.join(POSITIONING)}, got {pos!r}")
    for s in sources:
        if s not in POSITIONING:
            raise ConfigError(f"{where}: positioning: unknown source {s!r} (one of "
                              f"{', '.join(POSITIONING)})")
    if "floor" not in doc:
        raise ConfigError(f"{where}: missing key floor (every world needs one: "
                          "floor: {height_m: 0})")
    floor = _mapping(doc["floor"], where, "floor")
    _unknown(floor, {"height_m"}, where, "floor.")
    h = _num(floor.get("height_m", 0.0), where, "floor.height_m")
    if h != 0.0:
        raise ConfigError(f"{where}: floor.height_m must be 0 (the floor is z = 0 of the "
                          f"local frame; place the other geometry relative to it), got {h:g}")
    ceiling = None
    if doc.get("ceiling") is not None:
        c = _mapping(doc["ceiling"], where, "ceiling")
        _unknown(c, {"height_m"}, where, "ceiling.")
        if "height_m" not in c:
            raise ConfigError(f"{where}: missing key ceiling.height_m")
        ceiling = _num(c["height_m"], where, "ceiling.height_m", positive=True)
    walls = []
    for k, w in enumerate(_list(doc.get("walls"), where, "walls")):
        key = f"walls[{k}]"
        w = _mapping(w, where, key)
        _unknown(w, _WALL_KEYS, where, f"{key}.")
        for req in ("centre_m", "size_m"):
            if req not in w:
                raise ConfigError(f"{where}: missing key {key}.{req}")
        walls.append(Wall(
            name=str(w.get("name", f"wall {k + 1}")),
            centre=_vec(w["centre_m"], where, f"{key}.centre_m"),
            size=_vec(w["size_m"], where, f"{key}.size_m", positive=True),
            yaw=math.radians(_num(w.get("yaw_deg", 0.0), where, f"{key}.yaw_deg")),
        ))
    pipes = []
    for k, p in enumerate(_list(doc.get("pipes"), where, "pipes")):
        key = f"pipes[{k}]"
        p = _mapping(p, where, key)
        _unknown(p, _PIPE_KEYS, where, f"{key}.")
        for req in ("centre_m", "axis", "radius_m", "length_m"):
            if req not in p:
                raise ConfigError(f"{where}: missing key {key}.{req}")
        axis = np.array(_vec(p["axis"], where, f"{key}.axis"))
        norm = float(np.linalg.norm(axis))
        if not norm > 1e-9:
            raise ConfigError(f"{where}: {key}.axis must not be zero")
        ax, ay, az = (float(v) for v in axis / norm)
        pipes.append(Pipe(
            name=str(p.get("name", f"pipe {k + 1}")),
            centre=_vec(p["centre_m"], where, f"{key}.centre_m"),
            axis=(ax, ay, az),
            radius=_num(p["radius_m"], where, f"{key}.radius_m", positive=True),
            length=_num(p["length_m"], where, f"{key}.length_m", positive=True),
            wall_thickness=_num(p.get("wall_thickness_m", PIPE_WALL_THICKNESS), where,
                                f"{key}.wall_thickness_m", positive=True),
        ))
    return World(
        name=str(doc.get("name", Path(where).stem)),
        source=where,
        positioning=tuple(dict.fromkeys(sources)),
        ceiling=ceiling,
        walls=tuple(walls),
        pipes=tuple(pipes),
        description=str(doc.get("description", "")),
        document=doc,
    )


def world_option(spec: str | None, hull_radius: float,
                 start: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> World:
    """The world of a `--world` option, its start pose checked (ConfigError: one line)."""
    world = load_world(spec)
    world.check_start(start, hull_radius)
    return world
