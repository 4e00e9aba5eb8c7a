"""Acceleration feedforward between the navigation and attitude layers (beyond the paper).

The paper's navigation PIV (Eq. 24-26) commands tilt from the position and velocity errors
only, so a reference that accelerates is tracked with a lag of about a_ref / (g kp). PX4's
position controller, and our autopilot's position level, add the reference acceleration
a = (a_N, a_E, a_D) (NED, m/s^2) as feedforward: the NED-corrected Eq. (26) applied to a / g
on the tilt, and -m a_D / (cos phi cos theta) on the collective thrust; the tilt limit is
applied again after it.
"""

from __future__ import annotations

import math

import numba as nb

from octo_sitl.control import cascade as ctl


@nb.njit(cache=True, nogil=True, error_model="numpy")
def add_acceleration_feedforward(meas, acc, weight, cp, att_sp):
    """Add `weight` x the feedforward of `acc` (NED m/s^2) to `att_sp` in place (phi_d,
    theta_d rad, within the tilt limit; thrust N, >= 0). `meas`: the cascade's state vector
    (phi, theta, psi at 6..8)."""
    if weight == 0.0:
        return
    psi = meas[8]
    g = cp[ctl.C_G]
    s, c = math.sin(psi), math.cos(psi)
    an, ae, ad = weight * acc[0], weight * acc[1], weight * acc[2]
    tilt = cp[ctl.C_TILT_MAX]
    th = att_sp[ctl.AS_THETA] + (-an * c - ae * s) / g
    ph = att_sp[ctl.AS_PHI] + (-an * s + ae * c) / g
    att_sp[ctl.AS_THETA] = min(tilt, max(-tilt, th))
    att_sp[ctl.AS_PHI] = min(tilt, max(-tilt, ph))
    cc = max(math.cos(meas[6]) * math.cos(meas[7]), cp[ctl.C_MIN_COS])
    att_sp[ctl.AS_THRUST] = max(0.0, att_sp[ctl.AS_THRUST] - cp[ctl.C_MASS] * ad / cc)
