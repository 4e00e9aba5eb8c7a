"""Benchmark: where a control step's time goes, part by part (CPU ns per call, best of 5 runs
of 200,000 calls; 20,000 for the scheduling calls), on the state of the paper's flight 5 s
in (10 kHz, the 10 kHz gain set): the measurement (quaternion -> Euler: two atan2, one asin),
the reference, the failure detector's observer without and with isolation, the position and
attitude laws without and with fuzzy scheduling (the scheduling steps: 1 in 10 at 10 kHz),
and the libm calls alone (sin + cos, atan2, asin, the angle wrap's fmod).

    python tools/bench_swarm_control.py

What it showed is in docs/swarm.md 'Speed' (the control step over lanes).
"""

from __future__ import annotations

import math
import time

import numba as nb
import numpy as np

from octo_sitl.control import cascade as ctl
from octo_sitl.control import failsafe
from octo_sitl.control import failure_detector as fd
from octo_sitl.control.airframe_tables import load_airframe
from octo_sitl.control.gain_sets import select_gain_set
from octo_sitl.physics import dynamics as dyn
from octo_sitl.physics.plant import PhysicsModel, initial_state
from octo_sitl.scenario import load_scenario
from octo_sitl.sim import loop
from octo_sitl.sim.references import N_REF, reference_at
from octo_sitl.vehicle.geometry import effectiveness

DT = 1e-4  # s


@nb.njit
def _meas(n, s, meas):
    acc = 0.0
    for _ in range(n):
        s[3] += 1e-12
        ctl.measurement_from_state(s, meas)
        acc += meas[8]
    return acc


@nb.njit
def _ref(n, axis, t0, delta, base, duration, ref):
    acc = 0.0
    for i in range(n):
        reference_at(5.0 + i * DT, axis, t0, delta, base, duration, ref)
        acc += ref[0]
    return acc


@nb.njit
def _detect(n, meas, w, c_a, inertia, dp, ds, isolate):
    acc = 0
    for i in range(n):
        acc += fd.detect(5.0 + i * DT, meas, w, DT, isolate, c_a, inertia, dp, ds)
    return acc


@nb.njit
def _position(n, meas, ref, cp, fz_in, fz_out, rules, in_max, integ, gains, att, sched):
    acc = 0.0
    for _ in range(n):
        ctl.position_control(meas, ref, DT, sched, cp, fz_in, fz_out, rules, in_max, integ,
                             gains, att)
        acc += att[0]
    return acc


@nb.njit
def _attitude(n, meas, att, cp, pinv, fz_in, fz_out, rules, in_max, integ, gains, gamma, w,
              aux, sched):
    acc = 0.0
    for i in range(n):
        ctl.attitude_control(5.0 + i * DT, meas, att, DT, sched, cp, pinv, fz_in, fz_out,
                             rules, in_max, integ, gains, gamma, w, aux)
        acc += w[0]
    return acc


@nb.njit
def _sincos(n, x):
    acc = 0.0
    for i in range(n):
        y = x + i * 1e-9
        acc += math.sin(y) + math.cos(y)
    return acc


@nb.njit
def _atan2(n, x):
    acc = 0.0
    for i in range(n):
        acc += math.atan2(x + i * 1e-9, 0.9)
    return acc


@nb.njit
def _asin(n, x):
    acc = 0.0
    for i in range(n):
        acc += math.asin(x + i * 1e-12)
    return acc


@nb.njit
def _wrap(n, x):
    acc = 0.0
    for i in range(n):
        acc += ctl._wrap_pi(x + i * 1e-9)
    return acc


def cpu_ns(f, *args, n: int = 200_000) -> float:
    """CPU ns per call of f's loop body, best of 5."""
    f(10, *args)
    best = math.inf
    for _ in range(5):
        c = time.process_time()
        f(n, *args)
        best = min(best, time.process_time() - c)
    return best / n * 1e9


def main() -> None:
    af = load_airframe()
    _, af, _ = select_gain_set(af, 1.0 / DT, af.motor_time_constant, None)
    sc = load_scenario()
    pm = PhysicsModel.build(af, disturbance=sc.disturbance)
    cm = ctl.ControllerModel.build(af, disturbance=sc.disturbance)
    dm = fd.DetectorModel.build(af, pm.params[dyn.P_MOTOR_TAU], 1.0 / DT)
    s = initial_state((sc.initial["x"], sc.initial["y"], 0.0), yaw=sc.initial["psi"])
    integ, gains = np.zeros(ctl.N_INTEG), cm.initial_gains()
    c_a = np.ascontiguousarray(effectiveness(af))
    ds, fs = dm.state(), failsafe.failsafe_state()
    axis, t0, delta, base = sc.change_arrays()
    rows = 5000  # 5 s of the flight, to a state in the air (hovering 1 m up)
    log = np.full((rows, loop.N_COLUMNS), np.nan)
    loop.fly_rows(0, 0, rows, 10, 1, 10, DT, s, pm.params, pm.inertia, pm.inertia_inv,
                  pm.torque_map, cm.params, cm.pinv, cm.fuzzy_inputs, cm.fuzzy_outputs,
                  cm.fuzzy_rules, cm.fuzzy_input_max, integ, gains, axis, t0, delta, base,
                  sc.transition_duration, log, np.array([np.nan, np.nan, 0.0, 0.0]), c_a,
                  dm.params, ds, True, fs, np.zeros((0, 3)), np.zeros((0, 8)),
                  np.zeros((0, 3)), pm.world)
    meas, ref = np.zeros(12), np.zeros(N_REF)
    att, gamma, aux = np.zeros(ctl.N_ATT_SP), np.zeros(4), np.zeros(4)
    w = np.full(8, 400.0)
    ctl.measurement_from_state(s, meas)
    reference_at(5.0, axis, t0, delta, base, sc.transition_duration, ref)
    fz = (cm.fuzzy_inputs, cm.fuzzy_outputs, cm.fuzzy_rules, cm.fuzzy_input_max)
    print(f"state after {rows / 1000:g} s: z = {s[2]:.3f} m")
    print(f"measurement (2 atan2, asin)   {cpu_ns(_meas, s.copy(), meas):6.0f} ns")
    print(f"reference ({len(axis)} changes)         "
          f"{cpu_ns(_ref, axis, t0, delta, base, sc.transition_duration, ref):6.0f} ns")
    for iso in (False, True):
        print(f"detector, isolate {iso!s:5}       "
              f"{cpu_ns(_detect, meas, w, c_a, pm.inertia, dm.params, ds.copy(), iso):6.0f} ns")
    for sched in (False, True):
        n = 20_000 if sched else 200_000
        pos = cpu_ns(_position, meas, ref, cm.params, *fz, integ.copy(), gains.copy(), att,
                     sched, n=n)
        att_ns = cpu_ns(_attitude, meas, att, cm.params, cm.pinv, *fz, integ.copy(),
                        gains.copy(), gamma, w, aux, sched, n=n)
        print(f"position law, schedule {sched!s:5}  {pos:6.0f} ns")
        print(f"attitude law, schedule {sched!s:5}  {att_ns:6.0f} ns")
    print(f"sin + cos                     {cpu_ns(_sincos, 0.3):6.1f} ns")
    print(f"atan2                         {cpu_ns(_atan2, 0.3):6.1f} ns")
    print(f"asin                          {cpu_ns(_asin, 0.3):6.1f} ns")
    print(f"angle wrap (fmod)             {cpu_ns(_wrap, 0.3):6.1f} ns")


if __name__ == "__main__":
    main()
