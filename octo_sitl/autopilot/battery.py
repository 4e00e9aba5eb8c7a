"""The autopilot's battery estimate, a documented model (not the paper's).

A 4S LiPo of BAT1_CAPACITY mAh. Electrical
power = 5 W of avionics + sum over rotors of f_k^1.5 / sqrt(2 rho A) / (FM eta), momentum
theory with rho = 1.225 kg/m^3, A = pi R^2 for R = d sin(22.5 deg) (the largest propeller that
fits between neighbouring arms, 44 mm), figure of merit FM = 0.6 and motor/ESC efficiency
eta = 0.8 (octo_mini hovers at about 440 W). The pack's open-circuit voltage follows a
typical LiPo curve of the state of charge (4.2 V/cell full, 3.3 V/cell empty) minus
I BAT1_R_INTERNAL; remaining = 1 - energy drawn / nominal energy (3.7 V/cell x capacity).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

_OCV = ((0.0, 3.30), (0.05, 3.60), (0.10, 3.69), (0.20, 3.73), (0.50, 3.82), (0.80, 3.98),
        (0.90, 4.08), (1.00, 4.20))  # state of charge -> V per cell


def _ocv(soc: float) -> float:
    s = min(1.0, max(0.0, soc))
    for (s0, v0), (s1, v1) in zip(_OCV, _OCV[1:], strict=False):
        if s <= s1:
            return v0 + (v1 - v0) * (s - s0) / (s1 - s0)
    return _OCV[-1][1]


@dataclass
class Battery:
    """4S LiPo energy model (see the module docstring). SI: J, W, V, A."""

    cells: int = 4
    capacity_mah: float = 5000.0
    r_internal: float = 0.02  # ohm, pack
    rotor_radius: float = 0.044  # m
    figure_of_merit: float = 0.6
    efficiency: float = 0.8
    avionics_w: float = 5.0
    used_j: float = 0.0
    voltage: float = field(default=16.8)
    current: float = 0.0

    @property
    def nominal_j(self) -> float:
        return self.capacity_mah * 1e-3 * 3600.0 * 3.7 * self.cells

    @property
    def remaining(self) -> float:
        return min(1.0, max(0.0, 1.0 - self.used_j / self.nominal_j))

    def power(self, thrust_1p5_sum: float) -> float:
        """Electrical power (W) for sum over rotors of f_k^1.5 (N^1.5)."""
        area = math.pi * self.rotor_radius ** 2
        induced = thrust_1p5_sum / math.sqrt(2.0 * 1.225 * area)
        return self.avionics_w + induced / (self.figure_of_merit * self.efficiency)

    def draw(self, thrust_1p5_sum: float, dt: float) -> None:
        """Draw the power of `thrust_1p5_sum` for dt s; update voltage and current."""
        p = self.power(thrust_1p5_sum)
        self.used_j += p * dt
        ocv = self.cells * _ocv(self.remaining)
        i = p / max(ocv, 1.0)
        self.current = i
        self.voltage = max(0.0, ocv - i * self.r_internal)
