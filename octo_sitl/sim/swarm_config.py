"""The swarm's configuration: how many vehicles, their start positions (m, NED) on a grid or
given, and the checks that refuse overlapping hulls (`plant --vehicles N`, `px4 --vehicles N`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from octo_sitl.errors import ConfigError

MAX_VEHICLES = 64
DEFAULT_SPACING_HULLS = 8.0  # default grid spacing, in hull radii (1.43 m for octo_mini)


def parse_vehicle_count(text: str) -> int:
    """The --vehicles value: an integer in [1, MAX_VEHICLES] (ConfigError otherwise)."""
    try:
        n = int(text)
    except (TypeError, ValueError):
        raise ConfigError(f"--vehicles must be an integer in [1, {MAX_VEHICLES}], "
                          f"got {text!r}") from None
    if not 1 <= n <= MAX_VEHICLES:
        raise ConfigError(f"--vehicles must be in [1, {MAX_VEHICLES}], got {n}")
    return n


def grid_positions(n: int, spacing: float,
                   origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
                   ) -> list[tuple[float, float, float]]:
    """Start positions (m, NED) of n vehicles on a square grid: ceil(sqrt n) columns east of
    `origin`, rows to the north, `spacing` m apart; vehicle 0 at the origin."""
    cols = max(1, math.ceil(math.sqrt(n)))
    x0, y0, z0 = origin
    return [(x0 + (i // cols) * spacing, y0 + (i % cols) * spacing, z0) for i in range(n)]


@dataclass
class SwarmConfig:
    """Options of `plant --vehicles N` beyond the single plant's (SI)."""

    vehicles: int = 2
    spacing: float | None = None  # m between grid neighbours; None: DEFAULT_SPACING_HULLS hulls
    downwash: bool = False  # the momentum-theory wake force (physics/swarm.py), an assumption
    positions: tuple[tuple[float, float, float], ...] | None = None  # start poses, m NED
    #                                                     (e.g. formation slots); None: the grid

    def validate(self, hull_radius: float) -> None:
        """ConfigError for a count out of range or a spacing that puts hulls into each other."""
        if not 1 <= self.vehicles <= MAX_VEHICLES:
            raise ConfigError(f"--vehicles must be in [1, {MAX_VEHICLES}], got {self.vehicles}")
        if self.spacing is not None and not (math.isfinite(self.spacing)
                                             and self.spacing > 2 * hull_radius):
            raise ConfigError(f"--spacing must be more than the hull's diameter "
                              f"{2 * hull_radius:g} m, got {self.spacing}")
        if self.positions is not None:
            if len(self.positions) != self.vehicles:
                raise ConfigError(f"{len(self.positions)} start positions for "
                                  f"{self.vehicles} vehicles")
            p = np.array(self.positions, dtype=float)
            if p.shape != (self.vehicles, 3) or not np.isfinite(p).all():
                raise ConfigError("start positions must be finite (north, east, down) m")
            d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=2)
            d[np.diag_indices(self.vehicles)] = np.inf
            if d.min() <= 2 * hull_radius:
                i, j = np.unravel_index(int(np.argmin(d)), d.shape)
                raise ConfigError(f"vehicles {min(i, j)} and {max(i, j)} start "
                                  f"{d.min():.3f} m apart: their hulls (radius "
                                  f"{hull_radius:g} m) overlap")

    def grid_spacing(self, hull_radius: float) -> float:
        """The spacing in m."""
        return DEFAULT_SPACING_HULLS * hull_radius if self.spacing is None else self.spacing
