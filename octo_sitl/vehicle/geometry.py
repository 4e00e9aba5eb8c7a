"""Rotor geometry -> control effectiveness C_A and its Moore-Penrose allocation (Eq. 8-11).

Gamma = (f_T, tau_phi, tau_theta, tau_psi) = C_A u with u_k = omega_k^2 (SPEC §2):
  f_T = c_T sum u_k; tau_phi = sum(-y_k) c_T u_k; tau_theta = sum x_k c_T u_k;
  tau_psi = c_Q sum s_k u_k.
"""

from __future__ import annotations

import numpy as np

from octo_sitl.vehicle.airframe import Airframe


def effectiveness(airframe: Airframe) -> np.ndarray:
    """C_A (4 x 8): Gamma = C_A u, u = omega^2 in (rad/s)^2 (Eq. 8/9)."""
    c_t, c_q = airframe.thrust_coefficient, airframe.torque_coefficient
    x = airframe.rotor_position[:, 0]
    y = airframe.rotor_position[:, 1]
    return np.vstack([
        np.full(len(x), c_t),
        -y * c_t,
        x * c_t,
        airframe.rotor_spin * c_q,
    ])


def allocation(c_a: np.ndarray) -> np.ndarray:
    """The Moore-Penrose inverse C_A^T (C_A C_A^T)^-1 (Eq. 10), 8 x 4.

    The printed Eq. (12)/(27) is not this matrix (SPEC §2 erratum): it doubles roll and pitch.
    """
    return c_a.T @ np.linalg.inv(c_a @ c_a.T)


def collective_thrust_max(airframe: Airframe) -> float:
    """f_T with every rotor at its maximum speed, N: the thrust that a normalised collective
    thrust of 1 means in SET_ATTITUDE_TARGET (thrust_N = thrust_norm * this)."""
    return len(airframe.rotor_spin) * airframe.thrust_coefficient * airframe.rotor_speed_max**2
