"""The Mamdani gain scheduling of control/fuzzy.py over lanes of vehicles (issue 15's batched
kernel, docs/swarm.md 'Speed'): `schedule_lanes` schedules one system for the LANES vehicles
of a lane block (control/cascade_batch.py's rows), BITWISE as `fuzzy.schedule` per vehicle.

The six systems' tables are shared by the vehicles of a swarm (or a campaign batch), so the
crisp inputs, the input memberships and the rules' min/max run across the lanes (SIMD: the
trapezoid's branches as selects of the same float, its one division on the operands the
branch would take). The exact centroid (control/fuzzy.py `_defuzz`) runs per lane with fuzzy.py's
own function on that lane's clip levels (a centroid across the lanes, each lane's breakpoint
list padded and sorted by one sorting network, was built, bitwise too, and measured slower:
it pays for the longest list of the block and every piece of it; docs/swarm.md 'Speed').
SI units as fuzzy.py.
"""

from __future__ import annotations

import numba as nb

from octo_sitl.control import fuzzy

LANES = 8  # control/cascade_batch.py's LANES (not imported: cascade_batch imports this)
# Rows of the work array `wk` (each LANES wide).
W_E = 0  # crisp |error|
W_R = 1  # crisp |rate error|
W_MU_E = 2  # 3: memberships of the error in Z, SP, BP
W_MU_R = 5  # 3: of the rate error
W_W = 8  # 3: rule strengths per output term
W_BP = 11  # fuzzy._MAX_BREAKPOINTS + 3 scratch floats for the per-lane centroid
N_WORK = (W_BP + 1 + fuzzy._MAX_BREAKPOINTS // LANES) * LANES


_JIT = {"cache": True, "nogil": True, "fastmath": False, "error_model": "numpy"}


@nb.njit(inline="always", **_JIT)
def _trap(x, a, b, c, d):
    """fuzzy._trap as selects: the same float (one division, on the branch's operands)."""
    flat = (b <= x) & (x <= c)
    out = (x <= a) | (x >= d)
    left = x < b
    num = (x - a) if left else (d - x)
    den = (b - a) if left else (d - c)
    q = num / den
    return 1.0 if flat else (0.0 if out else q)


@nb.njit(inline="always", **_JIT)
def _crisp(value, vmax):
    """fuzzy._crisp_input of |value| (schedule's caller takes abs first, as here)."""
    v = abs(abs(value))
    return vmax if not v <= vmax else v


@nb.njit(**_JIT)
def firing_lanes(inputs_s, rules, input_max_s, b, k_err, k_rate, wk):
    """fuzzy._firing for every lane: error b[k_err * LANES + c], rate error b[k_rate * LANES
    + c] (signed; |.| taken) -> rule strengths in wk's W_W rows."""
    L = LANES
    e_max, r_max = input_max_s[0], input_max_s[1]
    for c in range(L):
        wk[W_E * L + c] = _crisp(b[k_err * L + c], e_max)
        wk[W_R * L + c] = _crisp(b[k_rate * L + c], r_max)
    for i in range(3):
        pa, pb, pc, pd = inputs_s[0, i, 0], inputs_s[0, i, 1], inputs_s[0, i, 2], inputs_s[0, i, 3]
        qa, qb, qc, qd = inputs_s[1, i, 0], inputs_s[1, i, 1], inputs_s[1, i, 2], inputs_s[1, i, 3]
        for c in range(L):
            wk[(W_MU_E + i) * L + c] = _trap(wk[W_E * L + c], pa, pb, pc, pd)
            wk[(W_MU_R + i) * L + c] = _trap(wk[W_R * L + c], qa, qb, qc, qd)
    for k in range(3):
        for c in range(L):
            wk[(W_W + k) * L + c] = 0.0
    for i in range(3):
        for j in range(3):
            k = rules[i, j]
            for c in range(L):
                s = min(wk[(W_MU_E + i) * L + c], wk[(W_MU_R + j) * L + c])
                w_old = wk[(W_W + k) * L + c]
                wk[(W_W + k) * L + c] = s if s > w_old else w_old


@nb.njit(**_JIT)
def schedule_lanes(inputs_s, outputs_s, rules, input_max_s, b, k_err, k_rate, k_gain, k_on,
                   n_lanes, wk, k_last=-1):
    """fuzzy.schedule(inputs_s, outputs_s, rules, input_max_s, |err|, |rate|, gains) for the
    first n_lanes lanes of block b whose row k_on is not 0 (fuzzy scheduling on): error and
    rate error from rows k_err, k_rate; (kp, kv, ki) into rows k_gain .. k_gain + 2. `wk`
    (N_WORK,) scratch. The centroid per lane with fuzzy._defuzz. `k_last` >= 0: rows
    k_last .. k_last + 2 hold the rule strengths the lane's gains rows were last scheduled
    from (NaN: none); a lane whose strengths are bitwise those keeps its gains (the centroid
    is a function of the strengths and the tables alone: the same bits), else it schedules
    and stores them."""
    L = LANES
    firing_lanes(inputs_s, rules, input_max_s, b, k_err, k_rate, wk)
    w = wk[W_BP * L : W_BP * L + 3]
    bp = wk[W_BP * L + 3 : W_BP * L + 3 + fuzzy._MAX_BREAKPOINTS]
    for c in range(n_lanes):
        if b[k_on * L + c] == 0.0:
            continue
        for k in range(3):
            w[k] = wk[(W_W + k) * L + c]
        if k_last >= 0:
            if (w[0] == b[k_last * L + c] and w[1] == b[(k_last + 1) * L + c]
                    and w[2] == b[(k_last + 2) * L + c]):
                continue
            for k in range(3):
                b[(k_last + k) * L + c] = w[k]
        for o in range(3):
            b[(k_gain + o) * L + c] = fuzzy._defuzz(outputs_s[o], w, bp)
