"""The in-process swarm's vehicle-vehicle interactions, compiled (called by `swarm_loop`'s
kernel after each batched physics step): hull contacts among the vehicles still flying
(physics/swarm.py), the distance bound that skips their pair test while no two hulls can
meet, and the momentum-theory downwash of a vehicle on those below it."""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from octo_sitl.physics import dynamics as dyn
from octo_sitl.physics import swarm as sw

AIR_DENSITY = 1.225  # kg/m^3, ISA sea level, for the downwash model
H_RADIUS, H_MASS, H_CRASH_SPEED = 0, 1, 2  # columns of the hull array (m, kg, m/s)
MAX_EVENTS = 10_000  # vehicle-vehicle contact rows kept (the count goes on)


@nb.njit(cache=True, nogil=True)
def _contacts(t, s, flying, hull, touching, work, ev_buf, ev_log, n_ev):
    """Vehicle-vehicle hull contacts (physics/swarm.py) among the vehicles still flying, at
    time t (s, the end of the physics step); new contacts are appended to ev_log (vehicle
    indices), n_ev[0] counts them. Returns the number of new rows."""
    nv = s.shape[0]
    m = 0
    for v in range(nv):
        if flying[v]:
            m += 1
    if m < 2:
        return 0
    if m == nv:
        count = sw.vehicle_contacts(t, s[:, dyn.POS:dyn.POS + 3], s[:, dyn.VEL:dyn.VEL + 3],
                                    hull[:, H_RADIUS], hull[:, H_MASS],
                                    hull[:, H_CRASH_SPEED], touching, ev_buf)
        if count == 0:
            return 0
        idx = np.arange(nv)
    else:  # the flying ones only, compacted (work: pos, vel, hull, idx rows; touching)
        idx = np.zeros(m, dtype=np.int64)
        c = 0
        for v in range(nv):
            if flying[v]:
                idx[c] = v
                c += 1
        pos = np.empty((m, 3))
        vel = np.empty((m, 3))
        h = np.empty((m, 3))
        tc = np.empty((m, m), dtype=np.uint8)
        for a in range(m):
            for b in range(3):
                pos[a, b] = s[idx[a], dyn.POS + b]
                vel[a, b] = s[idx[a], dyn.VEL + b]
                h[a, b] = hull[idx[a], b]
            for b in range(m):
                tc[a, b] = touching[idx[a], idx[b]]
        count = sw.vehicle_contacts(t, pos, vel, h[:, H_RADIUS], h[:, H_MASS],
                                    h[:, H_CRASH_SPEED], tc, ev_buf)
        for a in range(m):
            for b in range(3):
                s[idx[a], dyn.POS + b] = pos[a, b]
                s[idx[a], dyn.VEL + b] = vel[a, b]
            for b in range(m):
                touching[idx[a], idx[b]] = tc[a, b]
    for e in range(count):
        for f in range(sw.EV_FIELDS):
            work[f] = ev_buf[e, f]
        work[sw.EV_I] = idx[int(ev_buf[e, sw.EV_I])]
        work[sw.EV_J] = idx[int(ev_buf[e, sw.EV_J])]
        work[sw.EV_STRIKER] = idx[int(ev_buf[e, sw.EV_STRIKER])]
        for f in range(sw.EV_FIELDS):
            ev_buf[e, f] = work[f]
        if n_ev[0] < ev_log.shape[0]:
            for f in range(sw.EV_FIELDS):
                ev_log[n_ev[0], f] = work[f]
        n_ev[0] += 1
    return count


@nb.njit(cache=True, nogil=True)
def _can_meet(s, flying, hull, bound):
    """False when no two flying hulls can be within CONTACT_MARGIN of touching (then the pair
    test of `_contacts` would only confirm that none touches: it is skipped, bitwise the same).
    bound (N + 1, 3): rows 0..N-1 the positions (m NED) at the last full test, bound[N, 0] the
    smallest gap then, min over flying pairs of |p_i - p_j| - r_i - r_j - CONTACT_MARGIN (m).
    Since then no pair came closer than that gap minus the two largest displacements
    (triangle inequality). When the bound fails, the gap is measured again at the current
    positions and True is returned (the caller runs the pair test)."""
    nv = s.shape[0]
    d1 = 0.0
    d2 = 0.0
    for v in range(nv):
        if flying[v]:
            dx = s[v, dyn.POS] - bound[v, 0]
            dy = s[v, dyn.POS + 1] - bound[v, 1]
            dz = s[v, dyn.POS + 2] - bound[v, 2]
            d = math.sqrt(dx * dx + dy * dy + dz * dz)
            if d > d1:
                d2 = d1
                d1 = d
            elif d > d2:
                d2 = d
    if bound[nv, 0] - d1 - d2 > 1e-9:
        return False
    gap = math.inf
    for i in range(nv):
        if not flying[i]:
            continue
        for a in range(3):
            bound[i, a] = s[i, dyn.POS + a]
        for j in range(i + 1, nv):
            if not flying[j]:
                continue
            dx = s[j, dyn.POS] - s[i, dyn.POS]
            dy = s[j, dyn.POS + 1] - s[i, dyn.POS + 1]
            dz = s[j, dyn.POS + 2] - s[i, dyn.POS + 2]
            g = (math.sqrt(dx * dx + dy * dy + dz * dz) - hull[i, H_RADIUS] - hull[j, H_RADIUS]
                 - sw.CONTACT_MARGIN)
            if g < gap:
                gap = g
    bound[nv, 0] = gap
    return True


@nb.njit(cache=True, nogil=True)
def _downwash(s, pp, w_apply, flying, hull, wind_down, thrust, force):
    """Each flying vehicle's down force from the wakes above it (physics/swarm.py), set as its
    constant force's down component on top of the configured `wind_down` (N)."""
    nv = s.shape[0]
    for v in range(nv):
        thrust[v] = 0.0
        if flying[v]:
            u = 0.0
            for m in range(8):
                u += pp[v, dyn.P_HEALTH + m] * w_apply[v, m] * w_apply[v, m]
            thrust[v] = pp[v, dyn.P_CT] * u
    sw.downwash_force(s[:, dyn.POS:dyn.POS + 3], thrust, hull[:, H_RADIUS], AIR_DENSITY, True,
                      force)
    for v in range(nv):
        pp[v, dyn.P_WIND + 2] = wind_down + force[v, 2]
