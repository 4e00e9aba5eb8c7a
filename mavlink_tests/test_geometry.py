"""C_A (Eq. 8) against hand-derived rows, and the Moore-Penrose allocation (Eq. 10-11)."""

from __future__ import annotations

import math

import numpy as np

from octo_sitl.vehicle.geometry import allocation, effectiveness


def test_rotor_positions_match_spec(airframe):
    d = airframe.arm_length
    big, small = d * math.cos(math.pi / 8), d * math.sin(math.pi / 8)  # L, l
    expected = [(big, -small), (big, small), (small, big), (-small, big),
                (-big, small), (-big, -small), (-small, -big), (small, -big)]
    np.testing.assert_allclose(airframe.rotor_position[:, :2], expected, atol=1e-12)
    assert math.isclose(big, 0.10625, abs_tol=5e-6) and math.isclose(small, 0.04401, abs_tol=5e-6)


def test_effectiveness_rows_by_hand(airframe):
    c_t, c_q, d = airframe.thrust_coefficient, airframe.torque_coefficient, airframe.arm_length
    big, small = d * math.cos(math.pi / 8), d * math.sin(math.pi / 8)
    c_a = effectiveness(airframe)
    np.testing.assert_allclose(c_a[0], [c_t] * 8, rtol=1e-12)
    # tau_phi = sum(-y_k) c_T u_k
    np.testing.assert_allclose(
        c_a[1], c_t * np.array([small, -small, -big, -big, -small, small, big, big]), rtol=1e-12)
    # tau_theta = sum x_k c_T u_k
    np.testing.assert_allclose(
        c_a[2], c_t * np.array([big, big, small, -small, -big, -big, -small, small]), rtol=1e-12)
    # tau_psi = c_Q sum s_k u_k, s = (+1, +1, -1, -1, +1, +1, -1, -1)
    np.testing.assert_allclose(c_a[3], c_q * np.array([1, 1, -1, -1, 1, 1, -1, -1]), rtol=1e-12)


def test_allocation_round_trip(airframe):
    c_a = effectiveness(airframe)
    pinv = allocation(c_a)
    np.testing.assert_allclose(c_a @ pinv, np.eye(4), atol=1e-9)
    np.testing.assert_allclose(pinv, np.linalg.pinv(c_a), rtol=1e-9)
    rng = np.random.default_rng(1)
    for _ in range(100):
        gamma = np.array([rng.uniform(5, 25), *rng.uniform(-0.5, 0.5, 2), rng.uniform(-0.05, 0.05)])
        np.testing.assert_allclose(c_a @ (pinv @ gamma), gamma, rtol=1e-9, atol=1e-12)


def test_printed_eq12_doubles_roll_and_pitch(airframe):
    """SPEC §2 erratum: 1/(4 c_T l), 1/(4 c_T L) entries give C_A M = diag(1, 2, 2, 1)."""
    c_t, c_q = airframe.thrust_coefficient, airframe.torque_coefficient
    x, y = airframe.rotor_position[:, 0], airframe.rotor_position[:, 1]
    printed = np.column_stack([
        np.full(8, 1 / (8 * c_t)), 1 / (4 * c_t * -y), 1 / (4 * c_t * x),
        airframe.rotor_spin / (8 * c_q),
    ])
    np.testing.assert_allclose(effectiveness(airframe) @ printed, np.diag([1, 2, 2, 1]), atol=1e-9)
