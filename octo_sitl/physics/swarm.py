"""Vehicle-vehicle interaction for N vehicles in one world, compiled: hull contacts and downwash.

Arrays hold one row per vehicle; world NED frame (z down), SI units (m, m/s, kg, N, s).

Hull contacts (`vehicle_contacts`, called after every physics step of all vehicles)
    Every hull is a sphere of radius `radius[i]` (the airframe's hull.radius_m) around its
    centre of gravity. Pairs (i < j, in index order: deterministic) whose spheres overlap, at
    centre distance d < r_i + r_j, are pushed apart along the normal n (from i to j) by the
    overlap, shared inversely to mass (the heavier one moves less; the centre of mass stays put),
    and their closing velocity along n is removed: both end with the common normal velocity of
    a perfectly inelastic impact (no bounce, no friction; tangential velocity, attitude and
    body rates unchanged; linear momentum is conserved). Coincident centres use n = north.
    A contact starts at the first step a pair overlaps while it was not touching, and lasts
    while the pair stays within CONTACT_MARGIN of touching. Its first step is classified by the
    closing speed along n: above the lower of the two crash speeds (hull.crash_speed_m_s) it is
    a crash FOR BOTH vehicles, else a contact. The "striker" is the vehicle that moved faster
    toward the other along n. Pairs are resolved one after the other, so three or more hulls
    in one cluster are separated over a few steps, not in one.
    The floor and the world geometry are not considered here: the caller's next physics step
    (ground model, physics/collision.py) resolves a hull pushed into them.

Downwash (`downwash_force`): a simple momentum-theory wake. ASSUMPTION, NOT VALIDATED: no anchor
(the paper, PX4 or a measurement we hold) models rotor-rotor interaction; the model is switchable
and off unless the caller turns it on.
    Vehicle i (total rotor thrust T_i >= 0, N) is one actuator disk of radius R_i (m), area
    A_i = pi R_i^2, its wake straight down the world z axis (not tilted with the vehicle).
    Induced velocity at the disk v_i = sqrt(T_i / (2 rho A_i)). At depth h below the disk
    (h = z_j - z_i > 0) the axial wake velocity of momentum theory is
    v_i (1 + h / sqrt(h^2 + R_i^2)) (-> 2 v_i far below) and, by continuity, its radius
    R_i sqrt(v_i / that) (-> R_i / sqrt(2)). Mixing then spreads the wake: its radius grows
    by WAKE_SPREAD * h and its velocity falls in proportion (the momentum flux, ~ r^2 w^2,
    is kept), so the wake decays like 1/h far below. The profile is uniform (top hat).
    The force on vehicle j below is the wake's momentum flux through the part of j's disk
    (radius R_j) that the wake covers, rho w^2 A_overlap, pointing down (+z NED): as if j stopped
    that air (an upper bound). Zero for a vehicle level with or above i, for a sideways offset
    beyond r_wake + R_j, for T_i = 0, and everywhere when switched off. Forces from several
    vehicles above add up.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

CONTACT_MARGIN = 1e-3  # m: a pair within this of touching is still in contact
WAKE_SPREAD = 0.2  # wake radius growth per metre of depth (m/m), a round jet's edge spreading

# Contact kinds (as physics/collision.py).
HIT_NONE = 0
HIT_CONTACT = 1
HIT_CRASH = 2

# Columns of the events array written by vehicle_contacts: one row per contact started.
EV_T, EV_I, EV_J, EV_SPEED, EV_KIND, EV_STRIKER = 0, 1, 2, 3, 4, 5
EV_FIELDS = 6

_JIT = {"cache": True, "nogil": True, "fastmath": False, "error_model": "numpy"}


def event_buffer(n_vehicles: int) -> np.ndarray:
    """An events array big enough for one step of `vehicle_contacts` (every pair at once)."""
    return np.zeros((max(n_vehicles * (n_vehicles - 1) // 2, 1), EV_FIELDS))


@nb.njit(**_JIT)
def vehicle_contacts(t, pos, vel, radius, mass, crash_speed, touching, events):
    """Separate overlapping hulls, remove their closing velocity and record new contacts.

    t: time, s. pos, vel: (N, 3) NED, m and m/s, changed in place. radius: (N,) hull radii, m.
    mass: (N,) kg. crash_speed: (N,) m/s. touching: (N, N) uint8, the contact state, updated
    in place (symmetric; the caller keeps it between steps, zeros at start). events:
    (>= N(N-1)/2, EV_FIELDS) float64, filled with one row [t, i, j, closing speed m/s, kind,
    striker] per contact started this step (i < j). Returns the number of rows written.
    """
    n = pos.shape[0]
    count = 0
    for i in range(n):
        for j in range(i + 1, n):
            dx = pos[j, 0] - pos[i, 0]
            dy = pos[j, 1] - pos[i, 1]
            dz = pos[j, 2] - pos[i, 2]
            reach = radius[i] + radius[j]
            d2 = dx * dx + dy * dy + dz * dz
            lim = reach + CONTACT_MARGIN
            if d2 >= lim * lim:
                touching[i, j] = 0
                touching[j, i] = 0
                continue
            d = math.sqrt(d2)
            depth = reach - d
            if depth <= 0.0:  # within the margin: a contact goes on, none starts
                continue
            if d > 1e-12:
                nx, ny, nz = dx / d, dy / d, dz / d
            else:
                nx, ny, nz = 1.0, 0.0, 0.0
            mi, mj = mass[i], mass[j]
            share_i = mj / (mi + mj)
            share_j = mi / (mi + mj)
            pos[i, 0] -= depth * share_i * nx
            pos[i, 1] -= depth * share_i * ny
            pos[i, 2] -= depth * share_i * nz
            pos[j, 0] += depth * share_j * nx
            pos[j, 1] += depth * share_j * ny
            pos[j, 2] += depth * share_j * nz
            vin = vel[i, 0] * nx + vel[i, 1] * ny + vel[i, 2] * nz  # i toward j
            vjn = vel[j, 0] * nx + vel[j, 1] * ny + vel[j, 2] * nz
            closing = vin - vjn
            if closing > 0.0:  # perfectly inelastic along n: the impulse closing * reduced mass
                dvi = closing * share_i
                dvj = closing * share_j
                vel[i, 0] -= dvi * nx
                vel[i, 1] -= dvi * ny
                vel[i, 2] -= dvi * nz
                vel[j, 0] += dvj * nx
                vel[j, 1] += dvj * ny
                vel[j, 2] += dvj * nz
            if touching[i, j] == 0:
                speed = max(closing, 0.0)
                events[count, EV_T] = t
                events[count, EV_I] = i
                events[count, EV_J] = j
                events[count, EV_SPEED] = speed
                limit = min(crash_speed[i], crash_speed[j])
                events[count, EV_KIND] = HIT_CRASH if speed > limit else HIT_CONTACT
                events[count, EV_STRIKER] = i if vin >= -vjn else j
                count += 1
            touching[i, j] = 1
            touching[j, i] = 1
    return count


@nb.njit(inline="always", **_JIT)
def _overlap_area(r1, r2, d):
    """Area (m^2) shared by two circles of radii r1, r2 whose centres are d apart."""
    if d >= r1 + r2:
        return 0.0
    lo = min(r1, r2)
    if d <= abs(r1 - r2):
        return math.pi * lo * lo
    a1 = math.acos(min(max((d * d + r1 * r1 - r2 * r2) / (2.0 * d * r1), -1.0), 1.0))
    a2 = math.acos(min(max((d * d + r2 * r2 - r1 * r1) / (2.0 * d * r2), -1.0), 1.0))
    k = (-d + r1 + r2) * (d + r1 - r2) * (d - r1 + r2) * (d + r1 + r2)
    return r1 * r1 * a1 + r2 * r2 * a2 - 0.5 * math.sqrt(max(k, 0.0))


@nb.njit(**_JIT)
def wake(thrust, radius, rho, depth):
    """(radius m, downward velocity m/s) of the wake `depth` m below a disk of `radius` m
    carrying `thrust` N in air of density rho kg/m^3 (the module docstring's model)."""
    if thrust <= 0.0 or depth <= 0.0:
        return radius, 0.0
    v_i = math.sqrt(thrust / (2.0 * rho * math.pi * radius * radius))
    w_mt = v_i * (1.0 + depth / math.sqrt(depth * depth + radius * radius))
    r_mt = radius * math.sqrt(v_i / w_mt)
    r_w = r_mt + WAKE_SPREAD * depth
    return r_w, w_mt * r_mt / r_w


@nb.njit(**_JIT)
def downwash_force(pos, thrust, radius, rho, on, out):
    """NED force (N) of the other vehicles' wakes on each vehicle, into out (N, 3).

    pos: (N, 3) NED, m. thrust: (N,) total rotor thrust, N. radius: (N,) disk radius, m.
    rho: air density, kg/m^3. on: False gives zeros. Only out[:, 2] (down) is non-zero.
    """
    n = pos.shape[0]
    for j in range(n):
        out[j, 0] = 0.0
        out[j, 1] = 0.0
        out[j, 2] = 0.0
    if not on:
        return
    for i in range(n):
        if thrust[i] <= 0.0:
            continue
        for j in range(n):
            if j == i:
                continue
            h = pos[j, 2] - pos[i, 2]
            if h <= 0.0:
                continue
            r_w, w = wake(thrust[i], radius[i], rho, h)
            dx = pos[j, 0] - pos[i, 0]
            dy = pos[j, 1] - pos[i, 1]
            area = _overlap_area(r_w, radius[j], math.sqrt(dx * dx + dy * dy))
            out[j, 2] += rho * w * w * area
