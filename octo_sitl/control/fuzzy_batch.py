"""The Mamdani gain scheduling of control/fuzzy.py over lanes of vehicles (issue 15's batched
kernel, docs/swarm.md 'Speed'): `schedule_lanes` schedules one system for the LANES vehicles
of a lane block (control/cascade_batch.py's rows), BITWISE as `fuzzy.schedule` per vehicle.

The six systems' tables are shared by the vehicles of a swarm (or a campaign batch), so the
crisp inputs, the input memberships and the rules' min/max run across the lanes (SIMD: the
trapezoid's branches as selects of the same float, its one division on the operands the
branch would take). The exact centroid (control/fuzzy.py `_defuzz`) runs per lane with fuzzy.py's
own function on that lane's clip levels. `centroid_lanes` does it across the lanes, the same
bits: each lane's breakpoint list (its length depends on the vehicle's rule strengths) padded
with duplicates, sorted by one sorting network for all lanes, integrated piece by piece across
the lanes; it pays for the longest list of the block and every piece of it where the scalar
code integrates only its own, and measured slower (docs/swarm.md 'Speed'), so the swarm does
not use it. SI units as fuzzy.py.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from octo_sitl.control import fuzzy

LANES = 8  # control/cascade_batch.py's LANES (not imported: cascade_batch imports this)
# Rows of the work array `wk` (each LANES wide).
W_E = 0  # crisp |error|
W_R = 1  # crisp |rate error|
W_MU_E = 2  # 3: memberships of the error in Z, SP, BP
W_MU_R = 5  # 3: of the rate error
W_W = 8  # 3: rule strengths per output term
W_BP = 11  # fuzzy._MAX_BREAKPOINTS + 3 scratch floats for the per-lane centroid
W_LIST = W_BP + 1 + fuzzy._MAX_BREAKPOINTS // LANES  # MAX_LIST rows: the breakpoint lists
MAX_LIST = 64  # the smallest power of 2 >= fuzzy._MAX_BREAKPOINTS
W_AREA = W_LIST + MAX_LIST  # area and first moment per lane
W_MOMENT = W_AREA + 1
W_M13 = W_MOMENT + 1  # the aggregate at 1/3 and 2/3 of a piece
W_M23 = W_M13 + 1
W_COUNT = W_M23 + 1  # breakpoints per lane
N_WORK = (W_COUNT + 1) * LANES


def _merge(lo: int, hi: int, r: int) -> list[tuple[int, int]]:
    step = 2 * r
    if step < hi - lo:
        return (_merge(lo, hi, step) + _merge(lo + r, hi, step)
                + [(i, i + r) for i in range(lo + r, hi - r, step)])
    return [(lo, lo + r)]


def _sort_range(lo: int, hi: int) -> list[tuple[int, int]]:
    if hi - lo < 1:
        return []
    mid = lo + (hi - lo) // 2
    return _sort_range(lo, mid) + _sort_range(mid + 1, hi) + _merge(lo, hi, 1)


def sorting_network(n: int) -> np.ndarray:
    """Batcher's odd-even merge sort of n (a power of 2) values: (comparators, 2) index pairs
    (i < j: exchange so that v[i] <= v[j]), a fixed sequence, so it runs across lanes."""
    return np.array(_sort_range(0, n - 1), dtype=np.int64).reshape(-1, 2)


# Networks for 2, 4, ..., MAX_LIST values, concatenated; network of 2**p at _NET_AT[p].
_NETS = [sorting_network(2**p) for p in range(1, 7)]
NET = np.ascontiguousarray(np.concatenate(_NETS))
NET_AT = np.array([0] + list(np.cumsum([len(n) for n in _NETS])), dtype=np.int64)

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
                   n_lanes, wk, network=False, k_last=-1):
    """fuzzy.schedule(inputs_s, outputs_s, rules, input_max_s, |err|, |rate|, gains) for the
    first n_lanes lanes of block b whose row k_on is not 0 (fuzzy scheduling on): error and
    rate error from rows k_err, k_rate; (kp, kv, ki) into rows k_gain .. k_gain + 2. `wk`
    (N_WORK,) scratch. The centroid per lane with fuzzy._defuzz; `network`: over the lanes
    (`centroid_lanes`, the same bits, slower: docs/swarm.md 'Speed'). `k_last` >= 0 (per
    lane, not with `network`): rows k_last .. k_last + 2 hold the rule strengths the lane's
    gains rows were last scheduled from (NaN: none); a lane whose strengths are bitwise those
    keeps its gains (the centroid is a function of the strengths and the tables alone: the
    same bits), else it schedules and stores them."""
    L = LANES
    firing_lanes(inputs_s, rules, input_max_s, b, k_err, k_rate, wk)
    if network:
        for o in range(3):
            centroid_lanes(outputs_s[o], b, k_on, k_gain + o, n_lanes, wk)
        return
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


@nb.njit(inline="always", **_JIT)
def _breakpoints(terms, w, bp, umax):
    """The breakpoints of max_k min(w[k], mu_k(x)) on [0, umax] into bp, unsorted: the list
    fuzzy._clipped_centroid builds (its code, kept here so that the single-vehicle loop's
    kernel stays as it is; test_fuzzy_lanes checks the two agree bit for bit); returns their
    count. Duplicates are harmless: they give zero-width pieces."""
    n = 0
    n = fuzzy._push(bp, n, 0.0, umax)
    n = fuzzy._push(bp, n, umax, umax)
    for k in range(3):
        if w[k] <= 0.0:
            continue
        a = terms[k, 0]
        b = terms[k, 1]
        c = terms[k, 2]
        d = terms[k, 3]
        for q in range(4):
            n = fuzzy._push(bp, n, terms[k, q], umax)
        for m in range(3):
            lvl = w[m]
            if lvl <= 0.0 or lvl >= 1.0 or lvl > w[k]:
                continue  # at level 0 / 1: vertices; above w[k]: this clipped term never gets there
            if b > a:
                n = fuzzy._push(bp, n, a + lvl * (b - a), umax)
            if d > c:
                n = fuzzy._push(bp, n, d - lvl * (d - c), umax)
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
                        n = fuzzy._push(bp, n, xc, umax)
    return n


@nb.njit(**_JIT)
def centroid_lanes(terms, b, k_on, k_out, n_lanes, wk):
    """fuzzy._defuzz(terms, w, .) of the first n_lanes lanes whose row k_on is not 0, with the
    rule strengths w in wk's W_W rows, into row k_out of b. Per lane, fuzzy.py's own
    `_breakpoints` builds the list; padded with 0.0 (always a breakpoint: duplicates give
    zero-width pieces, which the integration skips) to the next power of 2 of the longest,
    the lists are sorted together by a sorting network (sorting the same values gives the
    same list) and integrated across the lanes piece by piece with fuzzy.py's expressions,
    a piece's terms added where fuzzy.py adds them (selects). A lane with no area (no rule
    fired) takes fuzzy._defuzz's fallback."""
    L = LANES
    umax = 0.0
    for k in range(3):
        if terms[k, 3] > umax:
            umax = terms[k, 3]
    w = wk[W_BP * L : W_BP * L + 3]
    bp = wk[W_BP * L + 3 : W_BP * L + 3 + fuzzy._MAX_BREAKPOINTS]
    n_max = 0
    active = 0
    for c in range(L):
        n = 0
        if c < n_lanes and b[k_on * L + c] != 0.0:
            for k in range(3):
                w[k] = wk[(W_W + k) * L + c]
                if w[k] > 0.0:
                    active |= 1 << k
            n = _breakpoints(terms, w, bp, umax)
            for i in range(n):
                wk[(W_LIST + i) * L + c] = bp[i]
        wk[W_COUNT * L + c] = n
        n_max = max(n_max, n)
    if n_max == 0:
        return
    p = 1
    while (1 << p) < n_max:
        p += 1
    size = 1 << p
    for c in range(L):
        for i in range(int(wk[W_COUNT * L + c]), size):
            wk[(W_LIST + i) * L + c] = 0.0
    for q in range(NET_AT[p - 1], NET_AT[p]):
        i0 = (W_LIST + NET[q, 0]) * L
        j0 = (W_LIST + NET[q, 1]) * L
        for c in range(L):
            lo = wk[i0 + c]
            hi = wk[j0 + c]
            swap = hi < lo
            wk[i0 + c] = hi if swap else lo
            wk[j0 + c] = lo if swap else hi
    for c in range(L):
        wk[W_AREA * L + c] = 0.0
        wk[W_MOMENT * L + c] = 0.0
    for i in range(size - 1):
        r0 = (W_LIST + i) * L
        for c in range(L):
            wk[W_M13 * L + c] = 0.0
            wk[W_M23 * L + c] = 0.0
        for k in range(3):
            if not active & (1 << k):
                continue
            ta, tb, tc, td = terms[k, 0], terms[k, 1], terms[k, 2], terms[k, 3]
            for c in range(L):
                xa = wk[r0 + c]
                h = wk[r0 + L + c] - xa
                wc = wk[(W_W + k) * L + c]
                on = wc > 0.0
                v = min(wc, _trap(xa + h / 3.0, ta, tb, tc, td))
                m = wk[W_M13 * L + c]
                wk[W_M13 * L + c] = v if on & (v > m) else m
                v = min(wc, _trap(xa + 2.0 * h / 3.0, ta, tb, tc, td))
                m = wk[W_M23 * L + c]
                wk[W_M23 * L + c] = v if on & (v > m) else m
        for c in range(L):
            xa = wk[r0 + c]
            xb = wk[r0 + L + c]
            h = xb - xa
            m13 = wk[W_M13 * L + c]
            m23 = wk[W_M23 * L + c]
            keep = (h > 0.0) & ((m13 != 0.0) | (m23 != 0.0))
            m0 = 2.0 * m13 - m23
            m1 = 2.0 * m23 - m13
            area = wk[W_AREA * L + c]
            moment = wk[W_MOMENT * L + c]
            wk[W_AREA * L + c] = area + 0.5 * h * (m0 + m1) if keep else area
            wk[W_MOMENT * L + c] = (moment + h / 6.0 * (m0 * (2.0 * xa + xb) + m1 * (xa + 2.0 * xb))
                                    if keep else moment)
    for c in range(n_lanes):
        if wk[W_COUNT * L + c] == 0.0:
            continue
        area = wk[W_AREA * L + c]
        if area > 0.0:
            b[k_out * L + c] = wk[W_MOMENT * L + c] / area
        else:
            for k in range(3):
                w[k] = wk[(W_W + k) * L + c]
            b[k_out * L + c] = fuzzy._defuzz(terms, w, bp)
