"""The roll disturbance of the paper (Sec. 5.3): a Gaussian torque pulse, N m, about body x.

Data for the plant (placement "body": applied to the rigid body) and the controller
(placement "command": added to its roll torque command); a scenario carries one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

PLACEMENTS = ("command", "body", "off")


@dataclass(frozen=True)
class Disturbance:
    """Gaussian roll torque D_phi(t) = a exp(-(t - b)^2 / (2 c^2)), N m (Sec. 5.3)."""

    amplitude: float = 4.0  # a, N m
    peak_time: float = 9.0  # b, s
    width: float = 1.0  # c, s
    placement: str = "command"  # command | body | off

    def torque(self, t: float) -> float:
        """D_phi at time t (N m); 0 when the placement is `off`."""
        if self.placement == "off":
            return 0.0
        return self.amplitude * math.exp(-((t - self.peak_time) ** 2) / (2.0 * self.width**2))
