"""The reference generator every navigation mode flies (compiled): toward a target the reference
velocity is limited by MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP / MPC_Z_VEL_MAX_DN and a braking curve,
its acceleration by MPC_ACC_HOR / MPC_ACC_UP_MAX / MPC_ACC_DOWN_MAX and its jerk by
MPC_JERK_AUTO; yaw slews at MPC_YAWRAUTO_MAX. Local NED (m, m/s, m/s^2), yaw rad. The cascade
gets the reference position and velocity, and the reference acceleration as feedforward.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

# trajectory modes
T_GOTO, T_VELOCITY, T_TRACK, T_DESCEND = 0, 1, 2, 3
# trajectory state r: position (3), velocity (3), acceleration (3), yaw
R_P, R_V, R_A, R_PSI = 0, 3, 6, 9
N_R = 10
# limits; L_KXY / L_KZ: the gains (1/s) with which the reference velocity closes on the
# desired one (0: K_VEL); L_PXY / L_PZ: PX4's position gains MPC_XY_P / MPC_Z_P (1/s) for
# T_TRACK (0: PX4's defaults)
L_VXY, L_VUP, L_VDN, L_AXY, L_AUP, L_ADN, L_JERK, L_YAWRATE, L_KXY, L_KZ, L_PXY, L_PZ = range(12)
N_L = 12
K_POS = 1.0  # 1/s, position gain of the reference near its target
K_VEL = 3.0  # 1/s, velocity gain of the reference
PX4_XY_P = 0.95  # 1/s, PX4 MPC_XY_P default (offboard position + velocity setpoints)
PX4_Z_P = 1.0  # 1/s, PX4 MPC_Z_P default
BRAKE = 0.8  # fraction of the acceleration limit used by the braking curve

_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}


@nb.njit(**_JIT)
def _clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else (hi if v > hi else v)


@nb.njit(**_JIT)
def _brake_extra(v: float, a_now: float, a: float, jerk: float) -> float:
    """The distance a stop from speed v costs beyond v^2 / (2 A), A = BRAKE a: turning the
    acceleration from a_now (along the motion) to -A at the jerk limit, and the velocity
    loop's lag v / K_VEL, m."""
    A = BRAKE * a
    a0 = max(a_now, 0.0)
    t1 = (a0 + A) / jerk  # time to reach full braking
    d1 = v * t1 + 0.5 * a0 * t1 * t1 - jerk * t1 * t1 * t1 / 6.0
    v1 = max(v + a0 * t1 - 0.5 * jerk * t1 * t1, 0.0)
    return max(d1 + v1 * v1 / (2.0 * A) - v * v / (2.0 * A) + v / K_VEL, 0.0)


@nb.njit(**_JIT)
def _brake_speed(d: float, v: float, a_now: float, a: float, jerk: float, k: float
                 ) -> float:
    """The speed toward a target d m away from which the reference still stops there: the
    braking curve sqrt(2 A d'), A = BRAKE a, where d' = d less `_brake_extra`; linear
    (k d, k in 1/s) near the target."""
    de = max(d - _brake_extra(v, a_now, a, jerk), 0.0)
    return min(math.sqrt(2.0 * BRAKE * a * de), k * d)


@nb.njit(**_JIT)
def _constrain_xy(an: float, ae: float, bn: float, be: float, vmax: float
                  ) -> tuple[float, float]:
    """a + s b with the largest s in [0, 1] whose norm stays <= vmax; a alone scaled to
    vmax if it is already longer (PX4 ControlMath::constrainXY: the first vector has
    priority)."""
    sn, se = an + bn, ae + be
    if sn * sn + se * se <= vmax * vmax:
        return sn, se
    a2 = an * an + ae * ae
    if a2 >= vmax * vmax:
        k = vmax / math.sqrt(a2)
        return an * k, ae * k
    b2 = bn * bn + be * be
    if b2 <= 0.0:
        return an, ae
    # |a + s b| = vmax: s^2 b.b + 2 s a.b + a.a - vmax^2 = 0, the positive root
    ab = an * bn + ae * be
    s = (-ab + math.sqrt(max(ab * ab - b2 * (a2 - vmax * vmax), 0.0))) / b2
    return an + s * bn, ae + s * be


@nb.njit(**_JIT)
def traj_step(r, mode, tp, tv, tpsi, lim, dt, z_floor, ref, acc):
    """Advance the reference `r` by dt toward target position `tp` (T_GOTO), velocity `tv`
    (T_VELOCITY; T_DESCEND: horizontal go-to, vertical velocity tv[2]) or position with
    velocity feedforward (T_TRACK: PX4's position controller on a position + velocity
    setpoint without an auto trajectory, velocity-limited: offboard, follow-target).
    `z_floor`: the reference z is kept <= it (NaN: no bound). Writes the cascade reference
    `ref` (x, y, z, psi, vx, vy, vz) and the acceleration feedforward `acc`."""
    # PX4 PositionControl.cpp constrains every velocity setpoint to the climb / descent
    # limits, whatever the trajectory holds: a mode entered at a faster vertical speed (after
    # offboard attitude, say) brakes with the velocity loop (PX4: at minimum thrust), not
    # along the trajectory's MPC_ACC_DOWN_MAX
    vz = _clamp(r[R_V + 2], -lim[L_VUP], lim[L_VDN])
    if vz != r[R_V + 2]:
        r[R_V + 2] = vz
        r[R_A + 2] = 0.0  # at the limit: no acceleration beyond it
    # and horizontally to MPC_XY_VEL_MAX (PositionControl::_positionControl constrainXY): a
    # mode entered faster than that (after offboard attitude, a manual mode, a lowered
    # limit) brakes to it with the velocity loop, not along the trajectory's MPC_ACC_HOR
    h = math.sqrt(r[R_V] * r[R_V] + r[R_V + 1] * r[R_V + 1])
    if h > lim[L_VXY]:
        k = lim[L_VXY] / h
        r[R_V] *= k
        r[R_V + 1] *= k
        r[R_A] = r[R_A + 1] = 0.0
    # desired velocity
    vd = np.zeros(3)
    if mode == T_TRACK:
        # PX4 PositionControl::_positionControl: the position error through MPC_XY_P /
        # MPC_Z_P plus the velocity feedforward, limited to MPC_XY_VEL_MAX with the
        # position part first (ControlMath::constrainXY), vertically to the climb/descent
        # limits. The reference reaches it within the acceleration limits below, so the
        # position part also keeps to the braking curve (PX4's velocity loop brakes harder
        # than MPC_ACC_HOR and does not overshoot). The curve is that of the setpoint's
        # frame: the closing speed is the reference's velocity less the feedforward (a
        # setpoint moving at tv, a followed target, is caught up with, not braked for)
        pxy = lim[L_PXY] if lim[L_PXY] > 0.0 else PX4_XY_P
        pz = lim[L_PZ] if lim[L_PZ] > 0.0 else PX4_Z_P
        dn, de = tp[0] - r[R_P], tp[1] - r[R_P + 1]
        d = math.sqrt(dn * dn + de * de)
        pn = pe = 0.0
        if d > 1e-9:
            a_now = (r[R_A] * dn + r[R_A + 1] * de) / d
            closing = ((r[R_V] - tv[0]) * dn + (r[R_V + 1] - tv[1]) * de) / d
            s = _brake_speed(d, max(closing, 0.0), a_now, lim[L_AXY], lim[L_JERK], pxy)
            pn, pe = dn / d * s, de / d * s
        vd[0], vd[1] = _constrain_xy(pn, pe, tv[0], tv[1], lim[L_VXY])
        dz = tp[2] - r[R_P + 2]
        a_brake = lim[L_ADN] if dz < 0.0 else lim[L_AUP]
        a_now = r[R_A + 2] if dz > 0.0 else -r[R_A + 2]
        closing = (r[R_V + 2] - tv[2]) if dz > 0.0 else (tv[2] - r[R_V + 2])
        s = _brake_speed(abs(dz), max(closing, 0.0), a_now, a_brake, lim[L_JERK], pz)
        vd[2] = _clamp(tv[2] + (s if dz > 0.0 else -s), -lim[L_VUP], lim[L_VDN])
    elif mode == T_VELOCITY:
        vd[0], vd[1] = tv[0], tv[1]
        h = math.sqrt(vd[0] * vd[0] + vd[1] * vd[1])
        if h > lim[L_VXY]:
            vd[0] *= lim[L_VXY] / h
            vd[1] *= lim[L_VXY] / h
        vd[2] = _clamp(tv[2], -lim[L_VUP], lim[L_VDN])
    else:
        dn, de = tp[0] - r[R_P], tp[1] - r[R_P + 1]
        d = math.sqrt(dn * dn + de * de)
        if d > 1e-9:
            a_now = (r[R_A] * dn + r[R_A + 1] * de) / d
            s = min(lim[L_VXY], _brake_speed(d, math.hypot(r[R_V], r[R_V + 1]), a_now,
                                             lim[L_AXY], lim[L_JERK], K_POS))
            vd[0], vd[1] = dn / d * s, de / d * s
        if mode == T_DESCEND:
            vd[2] = _clamp(tv[2], -lim[L_VUP], lim[L_VDN])
        else:
            dz = tp[2] - r[R_P + 2]
            a_brake = lim[L_ADN] if dz < 0.0 else lim[L_AUP]  # decelerating a climb: down
            a_now = r[R_A + 2] if dz > 0.0 else -r[R_A + 2]
            s = _brake_speed(abs(dz), abs(r[R_V + 2]), a_now, a_brake, lim[L_JERK], K_POS)
            vd[2] = _clamp(s if dz > 0.0 else -s, -lim[L_VUP], lim[L_VDN])
    # desired acceleration, limited, then jerk-limited; never more than the jerk limit can
    # take back before the velocity reaches vd (sqrt(2 J |dv|)), so the reference velocity
    # does not overshoot its limits (PX4's jerk-limited setpoints stay within MPC_*_VEL_MAX)
    jerk = lim[L_JERK]
    kxy = lim[L_KXY] if lim[L_KXY] > 0.0 else K_VEL
    kz = lim[L_KZ] if lim[L_KZ] > 0.0 else K_VEL
    en, ee = vd[0] - r[R_V], vd[1] - r[R_V + 1]
    an, ae = kxy * en, kxy * ee
    h = math.sqrt(an * an + ae * ae)
    axy = min(lim[L_AXY], math.sqrt(2.0 * jerk * math.sqrt(en * en + ee * ee)))
    if h > axy:
        an *= axy / h
        ae *= axy / h
    ez = vd[2] - r[R_V + 2]
    az = math.sqrt(2.0 * jerk * abs(ez))
    ad = _clamp(_clamp(kz * ez, -az, az), -lim[L_AUP], lim[L_ADN])
    dj = jerk * dt
    r[R_A] += _clamp(an - r[R_A], -dj, dj)
    r[R_A + 1] += _clamp(ae - r[R_A + 1], -dj, dj)
    r[R_A + 2] += _clamp(ad - r[R_A + 2], -dj, dj)
    for i in range(3):
        r[R_P + i] += r[R_V + i] * dt + 0.5 * r[R_A + i] * dt * dt
        r[R_V + i] += r[R_A + i] * dt
    if z_floor == z_floor and r[R_P + 2] > z_floor:
        r[R_P + 2] = z_floor
    # yaw slew
    e = tpsi - r[R_PSI]
    e = math.pi - (math.pi - e) % (2.0 * math.pi)
    step = lim[L_YAWRATE] * dt
    r[R_PSI] += _clamp(e, -step, step)
    r[R_PSI] = math.pi - (math.pi - r[R_PSI]) % (2.0 * math.pi)
    ref[0], ref[1], ref[2] = r[R_P], r[R_P + 1], r[R_P + 2]
    ref[3] = r[R_PSI]
    ref[4], ref[5], ref[6] = r[R_V], r[R_V + 1], r[R_V + 2]
    acc[0], acc[1], acc[2] = r[R_A], r[R_A + 1], r[R_A + 2]

