"""Mamdani fuzzy gain scheduling of the PIV gains (paper Sec. 4, Eq. 29, Tables 1-5; SPEC §5).

Six systems, one per controlled axis, in the log's gain order `SYSTEMS` = x, y, z, roll, pitch,
yaw (SPEC §11: x, y, z, phi, theta, psi). Each maps two crisp inputs, |error| and |rate error| of
its axis (SI units: m and m/s, or rad and rad/s), to three gains kp, kv, ki. Every input and
output has three trapezoidal terms Z, SP, BP given as [a, b, c, d]: membership rises from a to b,
is 1 on [b, c] and falls from c to d (a triangle has b == c; a == b is a left shoulder whose
membership is 1 at x = a, c == d a right shoulder).

Inference (SPEC §5): AND = min, implication = min (the consequent term is clipped at the rule
strength), aggregation = max over the nine rules of Table 1, defuzzification = centroid over the
output universe [0, max of its terms]. The aggregated membership is piecewise linear, so the
centroid is integrated exactly between its breakpoints; nothing is sampled.

The kernels `schedule` and `schedule_all` are numba-jitted and take only arrays, so that a jitted
controller loop can call them; `FuzzyTables.evaluate` / `evaluate_all` are Python conveniences
over the same kernels. The tables are read and checked from YAML by control/fuzzy_config.py.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

# Gain order of the log (SPEC §11): x, y, z, phi, theta, psi.
SYSTEMS: tuple[str, ...] = ("x", "y", "z", "roll", "pitch", "yaw")
INPUTS: tuple[str, ...] = ("error", "rate_error")
OUTPUTS: tuple[str, ...] = ("kp", "kv", "ki")
TERMS: tuple[str, ...] = ("Z", "SP", "BP")  # Eq. (29): zero, small positive, big positive

# What the attitude (roll, pitch, yaw) schedulers read as their rate-error input, a property of
# the tables flown (the YAML's fuzzy.attitude_rate_input and each gain set's):
# "rate_error": the paper's |Omega~| = |Omega_d - Omega| with Omega_d = 0 at an attitude
#   setpoint (SPEC §5), unfiltered;
# "filtered_setpoint_rate": |Omega_ref - Omega| low-passed, Omega_ref the attitude setpoint's
#   rate of change (docs/gain_sets.md, "The controller's structure").
ATTITUDE_RATE_INPUTS: tuple[str, ...] = ("rate_error", "filtered_setpoint_rate")
RATE_INPUT_KEY = "attitude_rate_input"

# Breakpoints of one aggregated output: 0 and the universe max, 4 vertices per term, the two
# sloped edges of each term against each of the 3 clip levels, and 4 edge-edge crossings for
# each of the 3 pairs of terms: at most 2 + 12 + 18 + 12 = 44.
_MAX_BREAKPOINTS = 48


# --------------------------------------------------------------------------------------------
# numba kernels
# --------------------------------------------------------------------------------------------


@numba.njit(cache=True, inline="always")
def _trap(x: float, a: float, b: float, c: float, d: float) -> float:
    """Membership of x in the trapezoid [a, b, c, d] (Eq. 29); shoulders give 1 at a / d."""
    if b <= x <= c:
        return 1.0
    if x <= a or x >= d:
        return 0.0
    if x < b:
        return (x - a) / (b - a)
    return (d - x) / (d - c)


@numba.njit(cache=True, inline="always")
def _membership(x: float, p: np.ndarray, k: int) -> float:
    """Membership of x in term k of p (terms x [a, b, c, d])."""
    return _trap(x, p[k, 0], p[k, 1], p[k, 2], p[k, 3])


@numba.njit(cache=True, inline="always")
def _crisp_input(value: float, vmax: float) -> float:
    """|value| clipped to the input universe [0, vmax]; NaN is treated as vmax (the BP side).

    NaN goes to the big-error side on purpose: an unknown error is scheduled like a large one
    instead of poisoning the gains with NaN.
    """
    v = abs(value)
    if not v <= vmax:  # also true for NaN
        return vmax
    return v


@numba.njit(cache=True)
def _firing(
    inputs_s: np.ndarray,
    rules: np.ndarray,
    input_max_s: np.ndarray,
    error_abs: float,
    rate_error_abs: float,
    w: np.ndarray,
) -> None:
    """Firing strength of each output term: w[k] = max over rules (i, j) -> k of min(mu_i, mu_j).

    Table 1 rules, AND = min, and max-aggregation of rules sharing a consequent (SPEC §5).
    The strengths are the same for kp, kv and ki.
    """
    e = _crisp_input(error_abs, input_max_s[0])
    r = _crisp_input(rate_error_abs, input_max_s[1])
    for k in range(3):
        w[k] = 0.0
    for i in range(3):
        mu_e = _membership(e, inputs_s[0], i)
        for j in range(3):
            s = min(mu_e, _membership(r, inputs_s[1], j))
            k = rules[i, j]
            if s > w[k]:
                w[k] = s


@numba.njit(cache=True, inline="always")
def _aggregate(terms: np.ndarray, w: np.ndarray, x: float) -> float:
    """Aggregated output membership at x: max over terms of min(w[k], mu_k(x))."""
    m = 0.0
    for k in range(3):
        if w[k] > 0.0:
            v = min(w[k], _membership(x, terms, k))
            if v > m:
                m = v
    return m


@numba.njit(cache=True, inline="always")
def _push(bp: np.ndarray, n: int, x: float, umax: float) -> int:
    """Append breakpoint x (clipped into [0, umax]) to bp[:n]; return the new count."""
    if x != x:  # NaN: ignore
        return n
    if x < 0.0:
        x = 0.0
    elif x > umax:
        x = umax
    bp[n] = x
    return n + 1


@numba.njit(cache=True)
def _clipped_centroid(terms: np.ndarray, w: np.ndarray, bp: np.ndarray) -> tuple[float, float]:
    """Exact (area, first moment) of the aggregated output max_k min(w[k], mu_k(x)) on [0, max].

    `terms` (3, 4) are the output terms, `w` (3,) the clip levels, `bp` a scratch buffer of at
    least _MAX_BREAKPOINTS floats. Between consecutive breakpoints (term vertices, each sloped
    edge at each clip level, crossings of sloped edges of different terms) the membership is
    linear; it is sampled at 1/3 and 2/3 of each piece (never on a possibly vertical edge) and
    integrated in closed form.
    """
    umax = 0.0
    for k in range(3):
        if terms[k, 3] > umax:
            umax = terms[k, 3]
    n = 0
    n = _push(bp, n, 0.0, umax)
    n = _push(bp, n, umax, umax)
    for k in range(3):
        if w[k] <= 0.0:
            continue
        a = terms[k, 0]
        b = terms[k, 1]
        c = terms[k, 2]
        d = terms[k, 3]
        for q in range(4):
            n = _push(bp, n, terms[k, q], umax)
        for m in range(3):
            lvl = w[m]
            if lvl <= 0.0 or lvl >= 1.0 or lvl > w[k]:
                continue  # at level 0 / 1: vertices; above w[k]: this clipped term never gets there
            if b > a:
                n = _push(bp, n, a + lvl * (b - a), umax)
            if d > c:
                n = _push(bp, n, d - lvl * (d - c), umax)
    # Crossings of sloped edges of different terms. Edge: y = s (x - x0), x0 where y = 0.
    for k in range(3):
        if w[k] <= 0.0:
            continue
        for m in range(k + 1, 3):
            if w[m] <= 0.0:
                continue
            for ek in range(2):
                if ek == 0:
                    if not terms[k, 1] > terms[k, 0]:
                        continue
                    s1 = 1.0 / (terms[k, 1] - terms[k, 0])
                    x1 = terms[k, 0]
                else:
                    if not terms[k, 3] > terms[k, 2]:
                        continue
                    s1 = -1.0 / (terms[k, 3] - terms[k, 2])
                    x1 = terms[k, 3]
                for em in range(2):
                    if em == 0:
                        if not terms[m, 1] > terms[m, 0]:
                            continue
                        s2 = 1.0 / (terms[m, 1] - terms[m, 0])
                        x2 = terms[m, 0]
                    else:
                        if not terms[m, 3] > terms[m, 2]:
                            continue
                        s2 = -1.0 / (terms[m, 3] - terms[m, 2])
                        x2 = terms[m, 3]
                    if s1 == s2:
                        continue  # parallel edges: no single crossing
                    xc = (s1 * x1 - s2 * x2) / (s1 - s2)
                    yc = s1 * (xc - x1)
                    # Only a crossing below both clip levels is a kink of the aggregate.
                    if 0.0 <= xc <= umax and 0.0 < yc < min(w[k], w[m]):
                        n = _push(bp, n, xc, umax)
    # Insertion sort: n <= 44 and nearly sorted per term; cheaper than a general sort here.
    for i in range(1, n):
        v = bp[i]
        j = i - 1
        while j >= 0 and bp[j] > v:
            bp[j + 1] = bp[j]
            j -= 1
        bp[j + 1] = v
    area = 0.0
    moment = 0.0
    for i in range(n - 1):
        xa = bp[i]
        xb = bp[i + 1]
        h = xb - xa
        if h <= 0.0:
            continue
        m13 = _aggregate(terms, w, xa + h / 3.0)
        m23 = _aggregate(terms, w, xa + 2.0 * h / 3.0)
        if m13 == 0.0 and m23 == 0.0:
            continue
        # Linear on the open piece: extrapolate the end values from the interior samples.
        m0 = 2.0 * m13 - m23
        m1 = 2.0 * m23 - m13
        area += 0.5 * h * (m0 + m1)
        moment += h / 6.0 * (m0 * (2.0 * xa + xb) + m1 * (xa + 2.0 * xb))
    return area, moment


@numba.njit(cache=True)
def _defuzz(terms: np.ndarray, w: np.ndarray, bp: np.ndarray) -> float:
    """Centroid of the clipped, max-aggregated output terms (exact).

    Fallback when no rule fires (all w == 0; impossible with tables accepted by `parse_fuzzy`):
    the centroid of the whole, unclipped Z term (index 0), i.e. the low-gain end; if that has
    no area either, the middle of its support.
    """
    area, moment = _clipped_centroid(terms, w, bp)
    if area > 0.0:
        return moment / area
    w_z = np.zeros(3)
    w_z[0] = 1.0
    area, moment = _clipped_centroid(terms, w_z, bp)
    if area > 0.0:
        return moment / area
    return 0.5 * (terms[0, 0] + terms[0, 3])


@numba.njit(cache=True)
def schedule(
    inputs_s: np.ndarray,
    outputs_s: np.ndarray,
    rules: np.ndarray,
    input_max_s: np.ndarray,
    error_abs: float,
    rate_error_abs: float,
    out: np.ndarray,
) -> None:
    """Schedule one system's gains: writes (kp, kv, ki) into `out` (3,).

    `inputs_s` (2, 3, 4): input [error, rate_error] x term [Z, SP, BP] x point [a, b, c, d];
    `outputs_s` (3, 3, 4): output [kp, kv, ki] x term x point; `rules` (3, 3) int: output term
    index for error term i and rate-error term j (Table 1); `input_max_s` (2,) input universe
    maxima. The inputs are |error| and |rate error| in the axis' SI units; their absolute value
    is taken and clipped into [0, max], and NaN is treated as max (the BP side).
    """
    scratch = np.empty(3 + _MAX_BREAKPOINTS)
    w = scratch[:3]
    bp = scratch[3:]
    _firing(inputs_s, rules, input_max_s, error_abs, rate_error_abs, w)
    for o in range(3):
        out[o] = _defuzz(outputs_s[o], w, bp)


@numba.njit(cache=True)
def schedule_all(
    inputs: np.ndarray,
    outputs: np.ndarray,
    rules: np.ndarray,
    input_max: np.ndarray,
    errors_abs: np.ndarray,
    rate_errors_abs: np.ndarray,
    gains: np.ndarray,
) -> None:
    """Schedule all six systems (order `SYSTEMS`): writes gains[s] = (kp, kv, ki), (6, 3).

    `inputs` (6, 2, 3, 4), `outputs` (6, 3, 3, 4), `rules` (3, 3), `input_max` (6, 2),
    `errors_abs` and `rate_errors_abs` (6,) in the axes' SI units (see `schedule`).
    """
    for s in range(inputs.shape[0]):
        schedule(
            inputs[s], outputs[s], rules, input_max[s], errors_abs[s], rate_errors_abs[s], gains[s]
        )


# --------------------------------------------------------------------------------------------
# Tables
# --------------------------------------------------------------------------------------------


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class FuzzyTables:
    """The six Mamdani systems as arrays (Tables 1-5), ready for the numba kernels.

    inputs (6, 2, 3, 4): system x input [error, rate_error] x term [Z, SP, BP] x [a, b, c, d];
    outputs (6, 3, 3, 4): system x output [kp, kv, ki] x term x point; rules (3, 3) int64 term
    indices (Table 1); input_max (6, 2) and output_max (6, 3) the universe maxima. Systems are in
    the order `SYSTEMS`. The arrays are read-only. `attitude_rate_input` (one of
    `ATTITUDE_RATE_INPUTS`) is what the roll, pitch and yaw systems read as rate error.
    """

    inputs: np.ndarray
    outputs: np.ndarray
    rules: np.ndarray
    input_max: np.ndarray
    output_max: np.ndarray
    attitude_rate_input: str = ATTITUDE_RATE_INPUTS[0]

    def __post_init__(self) -> None:
        if self.attitude_rate_input not in ATTITUDE_RATE_INPUTS:
            raise ValueError(f"FuzzyTables.attitude_rate_input: {self.attitude_rate_input!r}, "
                             f"expected one of {ATTITUDE_RATE_INPUTS}")
        for name, shape, dtype in (
            ("inputs", (6, 2, 3, 4), np.float64),
            ("outputs", (6, 3, 3, 4), np.float64),
            ("rules", (3, 3), np.int64),
            ("input_max", (6, 2), np.float64),
            ("output_max", (6, 3), np.float64),
        ):
            a = np.asarray(getattr(self, name), dtype=dtype)
            if a.shape != shape:
                raise ValueError(f"FuzzyTables.{name}: shape {a.shape}, expected {shape}")
            object.__setattr__(self, name, _readonly(a.copy()))

    @staticmethod
    def system_index(system: str | int) -> int:
        """Index of a system given by name (`SYSTEMS`) or index."""
        if isinstance(system, str):
            try:
                return SYSTEMS.index(system)
            except ValueError:
                raise KeyError(f"unknown fuzzy system {system!r}; one of {SYSTEMS}") from None
        s = int(system)
        if not 0 <= s < len(SYSTEMS):
            raise IndexError(f"fuzzy system index {s} out of range 0..{len(SYSTEMS) - 1}")
        return s

    def evaluate(
        self, system: str | int, error: float, rate_error: float
    ) -> tuple[float, float, float]:
        """(kp, kv, ki) of one system for an error and a rate error (sign ignored, SI units)."""
        s = self.system_index(system)
        out = np.empty(3)
        schedule(
            self.inputs[s], self.outputs[s], self.rules, self.input_max[s],
            float(error), float(rate_error), out,
        )
        return float(out[0]), float(out[1]), float(out[2])

    def evaluate_all(self, errors: np.ndarray, rate_errors: np.ndarray) -> np.ndarray:
        """Gains (6, 3) [kp, kv, ki] of all systems for errors and rate errors (6,) each."""
        e = np.ascontiguousarray(errors, dtype=np.float64)
        r = np.ascontiguousarray(rate_errors, dtype=np.float64)
        if e.shape != (6,) or r.shape != (6,):
            raise ValueError(f"expected errors and rate errors of shape (6,), got {e.shape}, "
                             f"{r.shape}")
        gains = np.empty((6, 3))
        schedule_all(self.inputs, self.outputs, self.rules, self.input_max, e, r, gains)
        return gains
