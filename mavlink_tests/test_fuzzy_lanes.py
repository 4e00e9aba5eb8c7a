"""The fuzzy gain scheduling over lanes of vehicles (control/fuzzy_batch.py, the swarm kernel's
scheduling steps, docs/swarm.md 'Speed'): for every system of the airframe's tables and of
each gain set, `schedule_lanes` gives BITWISE `fuzzy.schedule`'s gains per lane over many
random inputs, the term vertices themselves, zero, the universe maxima, beyond them, negative,
NaN and inf; a lane with fuzzy scheduling off keeps its gains. Kernel level, no flight (the
flight-level checks are test_swarm_lanes.py's and the swarm/batch tests')."""

from __future__ import annotations

import numpy as np

from octo_sitl.control import fuzzy_batch as fzb
from octo_sitl.control.airframe_tables import load_airframe
from octo_sitl.control.fuzzy import SYSTEMS, schedule
from octo_sitl.control.gain_sets import select_gain_set

L = fzb.LANES
K_E, K_R, K_ON, K_GAIN, K_LAST = 0, 1, 2, 3, 6  # rows of the test's block


def _inputs(tables, s: int, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """n (error, rate error) pairs: uniform over 1.2x the universe with either sign, the
    vertices of the input terms exactly (and their neighbours in float), the specials."""
    e_max, r_max = tables.input_max[s]
    e = rng.uniform(-1.2 * e_max, 1.2 * e_max, n)
    r = rng.uniform(-1.2 * r_max, 1.2 * r_max, n)
    ve = tables.inputs[s, 0].ravel()
    vr = tables.inputs[s, 1].ravel()
    ve = np.concatenate([ve, np.nextafter(ve, -np.inf), np.nextafter(ve, np.inf)])
    vr = np.concatenate([vr, np.nextafter(vr, -np.inf), np.nextafter(vr, np.inf)])
    special = np.array([0.0, -0.0, e_max, -e_max, 2 * e_max, np.nan, np.inf, -np.inf])
    special_r = np.array([0.0, r_max, -r_max, 3 * r_max, np.nan, -np.inf, np.inf, 0.0])
    m = len(ve)
    e[:m] = ve
    r[:m] = rng.choice(vr, m)
    e[m : 2 * m] = rng.uniform(0.0, e_max, m)
    r[m : 2 * m] = np.resize(vr, m)
    e[2 * m : 2 * m + 8] = special
    r[2 * m : 2 * m + 8] = special_r
    return e, r


def _check_tables(tables, rng: np.random.Generator, n: int = 800) -> int:
    """Compare every system on n inputs, with the centroid per lane and its memory of the
    last strengths; returns the lanes compared."""
    rules = np.ascontiguousarray(tables.rules)
    wk = np.zeros(fzb.N_WORK)
    compared = 0
    for s in range(len(SYSTEMS)):
        e, r = _inputs(tables, s, rng, n)
        fz_in = np.ascontiguousarray(tables.inputs[s])
        fz_out = np.ascontiguousarray(tables.outputs[s])
        in_max = np.ascontiguousarray(tables.input_max[s])
        for i0 in range(0, n, L):
            b = np.zeros(9 * L)
            b[K_LAST * L :] = np.nan
            b[K_E * L : K_E * L + L] = e[i0 : i0 + L]
            b[K_R * L : K_R * L + L] = r[i0 : i0 + L]
            b[K_ON * L : K_ON * L + L] = 1.0
            b[K_ON * L + 5] = 0.0  # lane 5 scheduling off: its gains stay
            b[K_GAIN * L + 5] = b[(K_GAIN + 1) * L + 5] = b[(K_GAIN + 2) * L + 5] = -7.0
            fzb.schedule_lanes(fz_in, fz_out, rules, in_max, b, K_E, K_R, K_GAIN, K_ON, L, wk,
                               K_LAST)
            # The same strengths again: the gains kept are the same bits.
            before = b.copy()
            fzb.schedule_lanes(fz_in, fz_out, rules, in_max, b, K_E, K_R, K_GAIN, K_ON, L, wk,
                               K_LAST)
            assert b.tobytes() == before.tobytes()
            out = np.empty(3)
            for c in range(L):
                got = b[[(K_GAIN + o) * L + c for o in range(3)]]
                if c == 5:
                    assert (got == -7.0).all()
                    continue
                schedule(fz_in, fz_out, rules, in_max, abs(e[i0 + c]), abs(r[i0 + c]), out)
                assert got.tobytes() == out.tobytes(), (
                    f"system {SYSTEMS[s]}, error {e[i0 + c]!r}, "
                    f"rate {r[i0 + c]!r}: lanes "
                    f"{got.tolist()} != scalar {out.tolist()}")
                compared += 1
    return compared


def test_schedule_lanes_is_bitwise_the_scalar_schedule_for_every_table():
    """The airframe's (paper) tables and every gain set's rescaled ones, 6 systems x 800
    inputs each: the same bits as fuzzy.schedule, lane by lane."""
    airframe = load_airframe()
    rng = np.random.default_rng(15)
    seen = set()
    compared = _check_tables(airframe.fuzzy, rng)
    for rate in (250.0, 1000.0, 10_000.0):
        _, af, _ = select_gain_set(airframe, rate, airframe.motor_time_constant, None)
        key = af.fuzzy.outputs.tobytes() + af.fuzzy.inputs.tobytes()
        if key in seen:
            continue
        seen.add(key)
        compared += _check_tables(af.fuzzy, rng)
    assert compared >= 2 * 6 * 700

