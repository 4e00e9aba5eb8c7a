"""Coefficients of the PX4 v1.15 filters the attitude model's gyro path uses (PX4
`lib/mathlib/math/filter/LowPassFilter2p.hpp`, `lib/mathlib/math/filter/AlphaFilter.hpp`; read,
not copied): rates and cutoffs in Hz."""

from __future__ import annotations

import math


def lowpass2p_coefficients(rate_hz: float, cutoff_hz: float) -> tuple[float, ...]:
    """(b0, b1, b2, a1, a2, enabled) of PX4's LowPassFilter2p (2nd-order Butterworth,
    bilinear); disabled (pass-through) for cutoff <= 0 or >= rate / 2."""
    if not (cutoff_hz > 0.0 and rate_hz > 0.0 and cutoff_hz < rate_hz / 2.0):
        return 1.0, 0.0, 0.0, 0.0, 0.0, 0.0
    ohm = math.tan(math.pi * cutoff_hz / rate_hz)
    k = 2.0 * math.cos(math.pi / 4.0) * ohm
    c = 1.0 + k + ohm * ohm
    b0 = ohm * ohm / c
    return b0, 2.0 * b0, b0, 2.0 * (ohm * ohm - 1.0) / c, (1.0 - k + ohm * ohm) / c, 1.0


def alpha_coefficient(rate_hz: float, cutoff_hz: float) -> float:
    """alpha of PX4's AlphaFilter at `rate_hz` for `cutoff_hz` (1 = pass-through)."""
    if not (cutoff_hz > 0.0 and rate_hz > 0.0 and cutoff_hz < rate_hz / 2.0):
        return 1.0
    dt = 1.0 / rate_hz
    return dt / (dt + 1.0 / (2.0 * math.pi * cutoff_hz))
