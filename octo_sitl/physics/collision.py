"""The hull against the world's geometry, compiled (called after every physics step).

The hull is a sphere of radius P_HULL_RADIUS (m) around the centre of gravity. The world is a
(n, W_FIELDS) float64 array of primitives (physics/world.py packs it), world NED, m:

  W_BOX      [kind, cx, cy, cz, hx, hy, hz, cos yaw, sin yaw, bound, -, -]: a box of half sizes
             (hx, hy, hz) along its own axes, yawed about z (down) by yaw from north
  W_PIPE     [kind, cx, cy, cz, ax, ay, az, r_in, r_out, half_len, bound, -]: a cylindrical shell
             (inner radius r_in, outer r_out) along the unit axis a, open at both ends
  W_CEILING  [kind, z, ...]: the plane z (NED, < 0), solid above it

`bound` is the radius of a sphere around the primitive's centre that holds it: a hull farther
than bound + radius from the centre cannot touch it (one distance test per primitive).

A hull that reaches into a primitive is pushed back out along the surface normal and loses its
velocity into the surface (it slides along it, no friction, no bounce). While it touches, the
surface's normal is kept (P_CONTACT_NORMAL): the surface's reaction cancels the acceleration
into it, which the accelerometer feels (dynamics.specific_force) as it feels the ground's.
A contact starts at the first step the hull reaches into a surface and lasts while it stays
within CONTACT_MARGIN of one; its first step is classified by the speed into the surface:
above P_HULL_CRASH_SPEED a crash, else a contact; params record the count, time, speed and
primitive (P_CONTACTS ...).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

W_BOX, W_PIPE, W_CEILING = 0.0, 1.0, 2.0
W_FIELDS = 12
CONTACT_MARGIN = 1e-3  # m: a hull within this of a surface is still touching it

# The state layout of physics/dynamics.py (which asserts it): position, velocity, m and m/s NED.
POS, VEL = 0, 3
# Slots of the dynamics params array (dynamics.N_PARAMS counts them).
P_HULL_RADIUS = 59  # m
P_HULL_CRASH_SPEED = 60  # m/s: a contact faster than this into a surface is a crash
P_IN_CONTACT = 61  # 1 while the hull touches a primitive
P_CONTACTS = 62  # contacts so far (crashes included)
P_WALL_CRASHES = 63  # contacts faster than the crash speed so far
P_HIT_SPEED = 64  # m/s into the surface at the start of the last contact
P_HIT_INDEX = 65  # primitive (world row) of the last contact
P_MAX_HIT_SPEED = 66  # m/s, the fastest contact so far
P_FIRST_CONTACT_T = 67  # s, time of the first contact (inf: none yet)
P_CONTACT_NORMAL = 68  # 3 slots: outward unit normal NED of the surface touched (0: none)
N_CONTACT_PARAMS = 12

# Contact results.
HIT_NONE = 0
HIT_CONTACT = 1
HIT_CRASH = 2

_JIT = {"cache": True, "nogil": True, "fastmath": False, "error_model": "numpy"}


def no_world() -> np.ndarray:
    """The empty world array (no geometry but the ground)."""
    return np.zeros((0, W_FIELDS))


@nb.njit(inline="always", **_JIT)
def _box(w, i, x, y, z, r):
    """(depth m, > 0 inside; outward unit normal nx, ny, nz NED) of a sphere at (x, y, z) of
    radius r against the box in row i of the world array w; depth -inf when it is farther than r."""
    dx, dy, dz = x - w[i, 1], y - w[i, 2], z - w[i, 3]
    c, s = w[i, 7], w[i, 8]
    lx = c * dx + s * dy  # into the box frame (rotate by -yaw about z)
    ly = -s * dx + c * dy
    lz = dz
    ox = abs(lx) - w[i, 4]
    oy = abs(ly) - w[i, 5]
    oz = abs(lz) - w[i, 6]
    if ox > r or oy > r or oz > r:  # separated along one of the box's axes
        return -math.inf, 0.0, 0.0, 0.0
    nx = ny = nz = 0.0
    if ox <= 0.0 and oy <= 0.0 and oz <= 0.0:  # centre inside: out through the nearest face
        if ox >= oy and ox >= oz:
            nx = 1.0 if lx >= 0.0 else -1.0
            depth = r - ox
        elif oy >= oz:
            ny = 1.0 if ly >= 0.0 else -1.0
            depth = r - oy
        else:
            nz = 1.0 if lz >= 0.0 else -1.0
            depth = r - oz
    else:
        qx = max(ox, 0.0) * (1.0 if lx >= 0.0 else -1.0)
        qy = max(oy, 0.0) * (1.0 if ly >= 0.0 else -1.0)
        qz = max(oz, 0.0) * (1.0 if lz >= 0.0 else -1.0)
        d = math.sqrt(qx * qx + qy * qy + qz * qz)
        depth = r - d
        if depth <= -CONTACT_MARGIN:
            return depth, 0.0, 0.0, 0.0
        nx, ny, nz = qx / d, qy / d, qz / d
    return depth, c * nx - s * ny, s * nx + c * ny, nz  # the normal back in NED


@nb.njit(inline="always", **_JIT)
def _pipe(w, i, x, y, z, r):
    """(depth, normal) of a sphere against the pipe shell in row i of w, as `_box`."""
    dx, dy, dz = x - w[i, 1], y - w[i, 2], z - w[i, 3]
    ax, ay, az = w[i, 4], w[i, 5], w[i, 6]
    along = dx * ax + dy * ay + dz * az
    if abs(along) > w[i, 9]:  # beyond an open end
        return -math.inf, 0.0, 0.0, 0.0
    rx, ry, rz = dx - along * ax, dy - along * ay, dz - along * az
    rho = math.sqrt(rx * rx + ry * ry + rz * rz)
    r_in, r_out = w[i, 7], w[i, 8]
    if rho < 1e-12:  # on the axis: pushed out sideways (never, for a hull thinner than it)
        return r - r_in, 0.0, 0.0, 1.0
    if rho <= 0.5 * (r_in + r_out):  # inside (or in the inner half of the shell)
        return rho + r - r_in, -rx / rho, -ry / rho, -rz / rho  # pushed toward the axis
    return r_out + r - rho, rx / rho, ry / rho, rz / rho


@nb.njit(inline="always", **_JIT)
def _depth(w, i, x, y, z, r):
    """(depth, normal) of a sphere against the primitive in row i of w: the bounding-sphere test
    first, then the primitive's own."""
    kind = w[i, 0]
    if kind == W_CEILING:
        return w[i, 1] + r - z, 0.0, 0.0, 1.0  # the ceiling at z = w[i, 1] (NED), normal down
    dx, dy, dz = x - w[i, 1], y - w[i, 2], z - w[i, 3]
    lim = (w[i, 10] if kind == W_PIPE else w[i, 9]) + r
    if dx * dx + dy * dy + dz * dz > lim * lim:
        return -math.inf, 0.0, 0.0, 0.0
    if kind == W_BOX:
        return _box(w, i, x, y, z, r)
    return _pipe(w, i, x, y, z, r)


@nb.njit(**_JIT)
def penetration(world, x, y, z, r, normal):
    """Deepest penetration (m; <= 0: clear) of a sphere at (x, y, z) NED of radius r into any
    primitive, its normal in `normal` and the primitive's index (-1: none)."""
    best = -math.inf
    best_i = -1
    for i in range(world.shape[0]):
        d, nx, ny, nz = _depth(world, i, x, y, z, r)
        if d > best:
            best = d
            best_i = i
            normal[0], normal[1], normal[2] = nx, ny, nz
    return best, best_i


@nb.njit(**_JIT)
def world_contact(t, s, world, p):
    """Push the hull out of every primitive it reaches into, remove its velocity into the
    surface and classify a new contact (HIT_NONE, HIT_CONTACT, HIT_CRASH); time t, s."""
    r = p[P_HULL_RADIUS]
    touching = False
    result = HIT_NONE
    nrm = p[P_CONTACT_NORMAL:P_CONTACT_NORMAL + 3]  # a view: written in place
    nrm[0] = nrm[1] = nrm[2] = 0.0
    for i in range(world.shape[0]):
        d, nx, ny, nz = _depth(world, i, s[POS], s[POS + 1], s[POS + 2], r)
        if d <= -CONTACT_MARGIN:
            continue
        if d <= 0.0:  # near the surface: a contact goes on, none starts
            if p[P_IN_CONTACT] != 0.0:
                touching = True
                nrm[0], nrm[1], nrm[2] = nx, ny, nz
            continue
        touching = True
        nrm[0], nrm[1], nrm[2] = nx, ny, nz
        s[POS] += d * nx
        s[POS + 1] += d * ny
        s[POS + 2] += d * nz
        vn = s[VEL] * nx + s[VEL + 1] * ny + s[VEL + 2] * nz
        if vn < 0.0:
            s[VEL] -= vn * nx
            s[VEL + 1] -= vn * ny
            s[VEL + 2] -= vn * nz
        if p[P_IN_CONTACT] == 0.0 and result == HIT_NONE:
            speed = max(-vn, 0.0)
            p[P_CONTACTS] += 1.0
            p[P_HIT_SPEED] = speed
            p[P_HIT_INDEX] = i
            if p[P_CONTACTS] == 1.0:
                p[P_FIRST_CONTACT_T] = t
            if speed > p[P_MAX_HIT_SPEED]:
                p[P_MAX_HIT_SPEED] = speed
            if speed > p[P_HULL_CRASH_SPEED]:
                result = HIT_CRASH
                p[P_WALL_CRASHES] += 1.0
            else:
                result = HIT_CONTACT
    p[P_IN_CONTACT] = 1.0 if touching else 0.0
    return result
