"""The swarm's control step over lanes of vehicles (issue 15's batched kernel, docs/swarm.md
'Speed'): `vector_step` (a control step without gain scheduling) and `sched_vector_step` (a
scheduling step, with the log row on a row's first step) do for every vehicle marked in
`use` what `loop.vehicle_step` does, BITWISE, with the PIV laws, the allocation and the fuzzy
systems' firing of all of them run together by control/cascade_batch.py and
control/fuzzy_batch.py (SIMD across vehicles).

Per vehicle, scalar and with the functions vehicle_step calls: the measurement (the Euler
angles: atan2, asin), the reference, the gyro noise, the failure detector (its observer over
the lanes on steps without scheduling; with its isolation per vehicle on scheduling steps),
the landing failsafe, the fuzzy centroids; then the libm calls of the laws (sin and cos of the
Euler angles, the two yaw wraps, the command disturbance's exp). The controller state
`integ`, the gains and the parameters stay in the lane blocks between such steps
(`pack_state` / `unpack_state`), so a step copies in only the measurement, the reference and
those libm results, and copies out the commands.

Not covered here, flown by the caller with loop.vehicle_step: vehicles with a rotor switched
off (reduced allocation), including on the step their detector names the rotor.
"""

from __future__ import annotations

import math

import numba as nb

from octo_sitl.control import cascade as ctl
from octo_sitl.control import cascade_batch as cb
from octo_sitl.control import failsafe
from octo_sitl.control import failure_detector as fd
from octo_sitl.control import failure_detector_batch as fdb
from octo_sitl.physics import dynamics as dyn
from octo_sitl.sim.loop import (
    E_SAT_STEPS,
    E_STEPS,
    L_DETECTED,
    L_DIST,
    L_DIST_CMD,
    L_EULER,
    L_GAINS,
    L_HEALTH,
    L_PHI_REF,
    L_POS,
    L_PSI_REF,
    L_RATES,
    L_REF,
    L_T,
    L_THETA_REF,
    L_VEL,
    L_VREF,
)

LANES = cb.LANES
_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}


BLOCK = cb.BLOCK  # lane blocks for n vehicles: (ceil(n / LANES), BLOCK), vehicle v in lane
# v % LANES of block v // LANES


@nb.njit(inline="always", **_JIT)
def _measurement(s, v, meas):
    """cascade.measurement_from_state(s[v], meas), its expressions (dynamics.euler_from_quat's
    for the angles), indexing the rows."""
    for i in range(6):
        meas[i] = s[v, dyn.POS + i]
    w, x, y, z = s[v, dyn.QUAT], s[v, dyn.QUAT + 1], s[v, dyn.QUAT + 2], s[v, dyn.QUAT + 3]
    meas[6] = math.atan2(2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))
    st = 2.0 * (w * y - x * z)
    st = min(1.0, max(-1.0, st))
    meas[7] = math.asin(st)
    meas[8] = math.atan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z))
    for i in range(3):
        meas[9 + i] = s[v, dyn.OMEGA + i]


@nb.njit(inline="always", **_JIT)
def _reference(t, r_axis, r_t0, r_delta, r_base, v, duration, ref):
    """references.reference_at(t, r_axis[v], r_t0[v], r_delta[v], r_base[v], duration, ref),
    its expressions (and references.transition's), indexing the rows."""
    for a in range(4):
        ref[a] = r_base[v, a]
    for a in range(4, 7):
        ref[a] = 0.0
    for i in range(r_axis.shape[1]):
        tau = t - r_t0[v, i]
        if tau < 0.0:
            tr, dtr = 0.0, 0.0
        elif duration <= 0.0 or tau >= duration:
            tr, dtr = 1.0, 0.0
        else:
            u = tau / duration
            tr = u * u * u * (10.0 - 15.0 * u + 6.0 * u * u)
            dtr = 30.0 * u * u * (1.0 - u) ** 2 / duration
        a = r_axis[v, i]
        ref[a] += r_delta[v, i] * tr
        if a < 3:
            ref[4 + a] += r_delta[v, i] * dtr


@nb.njit(inline="always", **_JIT)
def _lane_inputs(t, v, s, cp, inertia, meas, ref, blocks):
    """Vehicle v's lane := its measurement, reference, inertia and the libm results of the
    laws at t (sin and cos of the Euler angles, the two yaw wraps, the command disturbance)."""
    b = blocks[v // LANES]
    c = v % LANES
    for i in range(12):
        b[(cb.K_MEAS + i) * LANES + c] = meas[i]
    for i in range(7):
        b[(cb.K_REF + i) * LANES + c] = ref[i]
    q = cb.K_TRIG * LANES + c
    b[q + cb.T_SIN_PHI * LANES] = math.sin(meas[6])
    b[q + cb.T_COS_PHI * LANES] = math.cos(meas[6])
    b[q + cb.T_SIN_THETA * LANES] = math.sin(meas[7])
    b[q + cb.T_COS_THETA * LANES] = math.cos(meas[7])
    b[q + cb.T_SIN_PSI * LANES] = math.sin(meas[8])
    b[q + cb.T_COS_PSI * LANES] = math.cos(meas[8])
    for i in range(3):
        for j in range(3):
            b[(cb.K_J + 3 * i + j) * LANES + c] = inertia[v, i, j]
    prev_psi = b[(cb.K_INTEG + ctl.I_PREV_SP + 2) * LANES + c]
    b[q + cb.T_WRAP_DPSI * LANES] = ctl._wrap_pi(ref[3] - prev_psi)
    b[q + cb.T_E_PSI * LANES] = ctl._wrap_pi(ref[3] - meas[8])
    dist = 0.0
    if cp[v, ctl.C_DIST_CMD] != 0.0:
        dc = t - cp[v, ctl.C_DIST_B]
        dist = cp[v, ctl.C_DIST_A] * math.exp(-dc * dc / (2.0 * cp[v, ctl.C_DIST_C]
                                                          * cp[v, ctl.C_DIST_C]))
    b[q + cb.T_DIST * LANES] = dist


@nb.njit(inline="always", **_JIT)
def _lane_outputs(k, v, blocks, w_cmd, g_sum, n_sat, events, w_delay, w_apply):
    """Vehicle v's commands, thrust sums, saturation count and step counts := its lane's
    (loop.vehicle_step's tail at control step k); with a transport delay its lane's command
    rows := the command applied over step k, which its detector reads at step k + 1."""
    b = blocks[v // LANES]
    c = v % LANES
    for m in range(8):
        w_cmd[v, m] = b[(cb.K_W + m) * LANES + c]
    for a in range(4):
        g_sum[v, a] += b[(cb.K_GAMMA + a) * LANES + c]
    ns = b[cb.K_NSAT * LANES + c]
    n_sat[v] = ns
    if ns > 0:
        events[v, E_SAT_STEPS] += 1.0
    events[v, E_STEPS] += 1.0
    n_delay = w_delay.shape[1]
    if n_delay > 0:
        slot = k % n_delay
        for m in range(8):
            w_apply[v, m] = w_delay[v, slot, m]
            w_delay[v, slot, m] = w_cmd[v, m]
            b[(cb.K_W + m) * LANES + c] = w_apply[v, m]  # what the detector sees next step
    else:
        for m in range(8):
            w_apply[v, m] = w_cmd[v, m]


@nb.njit(**_JIT)
def uses_lanes(flying, cp, use):
    """use[v] := vehicle v is flown by `vector_step` on a step without scheduling (flying,
    full allocation). Returns how many are."""
    n = 0
    for v in range(flying.shape[0]):
        use[v] = flying[v] and cp[v, ctl.C_REALLOC] == 0.0
        if use[v]:
            n += 1
    return n


@nb.njit(**_JIT)
def pack_state(use, integ, gains, cp, pinv, w_apply, ds, c_a, dp, blocks):
    """The lanes of the vehicles in `use` := their integ, gains, parameters, allocation, the
    commands applied over the last step (the detector's input) and detector."""
    for v in range(use.shape[0]):
        if not use[v]:
            continue
        b = blocks[v // LANES]
        c = v % LANES
        for i in range(ctl.N_INTEG):
            b[(cb.K_INTEG + i) * LANES + c] = integ[v, i]
        for a in range(6):
            for g in range(3):
                b[(cb.K_GAIN + 3 * a + g) * LANES + c] = gains[v, a, g]
                b[(cb.K_FZ_LAST + 3 * a + g) * LANES + c] = math.nan  # not scheduled here yet
        cb.pack_params(b, c, cp[v], pinv[v])
        for m in range(8):
            b[(cb.K_W + m) * LANES + c] = w_apply[v, m]
        fdb.pack(b, c, ds[v], c_a[v], dp[v])


@nb.njit(**_JIT)
def unpack_vehicle(v, integ, gains, ds, blocks):
    """integ, gains and ds of vehicle v := its lane's (after lane steps)."""
    b = blocks[v // LANES]
    c = v % LANES
    for i in range(ctl.N_INTEG):
        integ[v, i] = b[(cb.K_INTEG + i) * LANES + c]
    for a in range(6):
        for g in range(3):
            gains[v, a, g] = b[(cb.K_GAIN + 3 * a + g) * LANES + c]
    fdb.unpack(b, c, ds[v])


@nb.njit(**_JIT)
def unpack_state(use, integ, gains, ds, blocks):
    """integ, gains and ds of the vehicles in `use` := their lanes' (after lane steps)."""
    for v in range(use.shape[0]):
        if use[v]:
            unpack_vehicle(v, integ, gains, ds, blocks)


@nb.njit(**_JIT)
def vector_step(k, dt_c, jj, use, s, cp, r_axis, r_t0, r_delta, r_base, r_duration, events,
                c_a, inertia, dp, ds, realloc, fs, gyro_noise, w_delay, w_cmd, w_apply, g_sum,
                n_sat, meas, ref, blocks):
    """Control step k (t = k dt_c s, not a scheduling step) of the vehicles in `use`, each as
    loop.vehicle_step(k, row, False, dt_c, False, ...) on its rows of the stacked arrays
    (s (N, N_STATE), cp, r_* (N, m), events, c_a, inertia, dp, ds, fs, gyro_noise (N, m, 3)
    at index jj, w_delay (N, n, 8), w_cmd, w_apply (N, 8), g_sum (N, 4)); their integ and
    gains are in `blocks` (`pack_state`). n_sat[v] := vehicle v's rotors at a limit."""
    t = k * dt_c
    nv = s.shape[0]
    for v in range(nv):
        if not use[v]:
            continue
        _measurement(s, v, meas)
        _reference(t, r_axis, r_t0, r_delta, r_base, v, r_duration, ref)
        if gyro_noise.shape[1] > 0:
            for a in range(3):
                meas[9 + a] += gyro_noise[v, jj, a]
        if realloc:
            failsafe.land_reference(t, ds[v, fd.S_COUNT], meas, ref, fs[v])
        _lane_inputs(t, v, s, cp, inertia, meas, ref, blocks)
    for i in range(blocks.shape[0]):
        for c in range(LANES):
            v = i * LANES + c
            if v < nv and use[v]:
                fdb.observe_lanes(blocks[i], dt_c)
                cb.control_lanes(blocks[i], dt_c)
                break
    for v in range(nv):
        if use[v]:
            _lane_outputs(k, v, blocks, w_cmd, g_sum, n_sat, events, w_delay, w_apply)


@nb.njit(**_JIT)
def sched_vector_step(k, first, row, dt_c, jj, use, s, pp, cp, fuzzy, reference, log, events,
                      detector, realloc, fs, gyro_noise, w_delay, w_cmd, w_apply, g_sum, n_sat,
                      detected, integ, gains, meas, ref, ds_save, wk, blocks):
    """A scheduling step k (t = k dt_c s) of the vehicles in `use` as `vector_step`, each as
    loop.vehicle_step(k, row, first, dt_c, True, ...): the failure detector with its
    isolation per vehicle (failure_detector.detect on the lane's state), the PIV laws with the
    six fuzzy systems over the lanes (cascade_batch.control_lanes_sched), log row `row` of
    log (N, rows, N_COLUMNS) on the row's `first` step. fuzzy = (inputs, outputs, rules,
    input_max); reference = (r_axis, r_t0, r_delta, r_base, r_duration); detector = (c_a,
    inertia, dp, ds); detected (N,) the rotor named so far per vehicle. A vehicle whose
    detector names a rotor this step with `realloc` leaves `use` (its detector state as it
    was before, its integ and gains unpacked): the caller flies its step with
    loop.vehicle_step (the reduced allocation). ds_save (N_DSTATE,), wk
    (fuzzy_batch.N_WORK,) scratch."""
    t = k * dt_c
    fz_in, fz_out, rules, in_max = fuzzy
    r_axis, r_t0, r_delta, r_base, r_duration = reference
    c_a, inertia, dp, ds = detector
    nv = s.shape[0]
    for v in range(nv):
        if not use[v]:
            continue
        _measurement(s, v, meas)
        _reference(t, r_axis, r_t0, r_delta, r_base, v, r_duration, ref)
        if gyro_noise.shape[1] > 0:
            for a in range(3):
                meas[9 + a] += gyro_noise[v, jj, a]
        b = blocks[v // LANES]
        c = v % LANES
        fdb.unpack(b, c, ds[v])
        for i in range(fd.N_DSTATE):
            ds_save[i] = ds[v, i]
        named = fd.detect(t, meas, w_apply[v], dt_c, True, c_a[v], inertia[v], dp[v], ds[v])
        if named > 0:
            if realloc:
                for i in range(fd.N_DSTATE):
                    ds[v, i] = ds_save[i]
                unpack_vehicle(v, integ, gains, ds, blocks)
                use[v] = False
                continue
            detected[v] = named
        fdb.pack_ds(b, c, ds[v])
        if realloc:
            failsafe.land_reference(t, ds[v, fd.S_COUNT], meas, ref, fs[v])
        _lane_inputs(t, v, s, cp, inertia, meas, ref, blocks)
        if first:
            lg = log[v]
            lg[row, L_T] = t
            for a in range(3):
                lg[row, L_POS + a] = meas[a]
                lg[row, L_VEL + a] = meas[3 + a]
                lg[row, L_EULER + a] = meas[6 + a]
                lg[row, L_RATES + a] = s[v, dyn.OMEGA + a]
                lg[row, L_REF + a] = ref[a]
                lg[row, L_VREF + a] = ref[4 + a]
            lg[row, L_PSI_REF] = ref[3]
    for i in range(blocks.shape[0]):
        n_lanes = min(LANES, nv - i * LANES)
        for c in range(n_lanes):
            if use[i * LANES + c]:
                cb.control_lanes_sched(blocks[i], dt_c, n_lanes, fz_in, fz_out, rules, in_max,
                                       wk)
                break
    for v in range(nv):
        if not use[v]:
            continue
        _lane_outputs(k, v, blocks, w_cmd, g_sum, n_sat, events, w_delay, w_apply)
        if first:
            b = blocks[v // LANES]
            c = v % LANES
            lg = log[v]
            lg[row, L_PHI_REF] = b[cb.K_PHI_D * LANES + c]
            lg[row, L_THETA_REF] = b[cb.K_THETA_D * LANES + c]
            lg[row, L_DIST] = (dyn.disturbance_torque(t, pp[v]) if pp[v, dyn.P_DIST_BODY] != 0.0
                               else 0.0)
            lg[row, L_DIST_CMD] = b[(cb.K_TRIG + cb.T_DIST) * LANES + c]
            for a in range(6):
                for g in range(3):
                    lg[row, L_GAINS + 3 * a + g] = b[(cb.K_GAIN + 3 * a + g) * LANES + c]
            for m in range(8):
                stuck = pp[v, dyn.P_STUCK_W + m] >= 0.0
                lg[row, L_HEALTH + m] = -1.0 if stuck else pp[v, dyn.P_HEALTH + m]
            lg[row, L_DETECTED] = detected[v]
