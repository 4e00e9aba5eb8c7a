"""Vehicle-vehicle interaction kernels (octo_sitl/physics/swarm.py, docs/worlds.md "Several
vehicles"): hull contacts between vehicles (a 3 m/s head-on hit is a crash of both, 0.3 m/s a
contact; no interpenetration after the step; momentum conserved) and the momentum-theory
downwash (zero sideways beyond the wake and when off, growing with thrust). Pure kernels."""

from __future__ import annotations

import math

import numpy as np
import pytest

from octo_sitl.control.airframe_tables import load_airframe
from octo_sitl.physics import swarm

AF = load_airframe()
R = AF.hull_radius
RHO = 1.225


def pair(closing: float, masses=(AF.mass, AF.mass), overlap: float = 0.01):
    """Two hulls on the north axis overlapping by `overlap` m, approaching at `closing` m/s
    (vehicle 0 moving north at 2/3 of it, vehicle 1 south at 1/3), with a sideways drift."""
    pos = np.array([[0.0, 0.0, -2.0], [2 * R - overlap, 0.0, -2.0]])
    vel = np.array([[2 * closing / 3, 0.4, 0.0], [-closing / 3, -0.1, 0.2]])
    radius = np.array([R, R])
    mass = np.array(masses, dtype=float)
    crash = np.array([AF.hull_crash_speed, AF.hull_crash_speed])
    touching = np.zeros((2, 2), np.uint8)
    return pos, vel, radius, mass, crash, touching


def step(pos, vel, radius, mass, crash, touching, t=1.5):
    events = swarm.event_buffer(len(pos))
    n = swarm.vehicle_contacts(t, pos, vel, radius, mass, crash, touching, events)
    return events[:n]


def test_head_on_3_m_s_is_a_crash_of_both_and_stops_the_closing():
    pos, vel, radius, mass, crash, touching = pair(3.0)
    assert AF.hull_crash_speed < 3.0
    ev = step(pos, vel, radius, mass, crash, touching)
    assert len(ev) == 1
    t, i, j, speed, kind, striker = ev[0]
    assert (t, i, j, kind, striker) == (1.5, 0, 1, swarm.HIT_CRASH, 0)  # 0 moved faster
    assert speed == pytest.approx(3.0)
    assert vel[0, 0] == pytest.approx(vel[1, 0])  # no closing speed left, no bounce
    assert vel[0, 1] == 0.4 and vel[1, 2] == 0.2  # tangential velocity untouched
    assert touching[0, 1] == touching[1, 0] == 1
    # still touching: the same contact goes on, no new event
    assert len(step(pos, vel, radius, mass, crash, touching)) == 0


def test_head_on_0_3_m_s_is_a_contact():
    pos, vel, radius, mass, crash, touching = pair(0.3)
    ev = step(pos, vel, radius, mass, crash, touching)
    assert len(ev) == 1 and ev[0, swarm.EV_KIND] == swarm.HIT_CONTACT
    assert ev[0, swarm.EV_SPEED] == pytest.approx(0.3)


def test_crash_speed_is_the_lower_of_the_two():
    pos, vel, radius, mass, crash, touching = pair(1.0)
    crash[1] = 0.5
    assert step(pos, vel, radius, mass, crash, touching)[0, swarm.EV_KIND] == swarm.HIT_CRASH


@pytest.mark.parametrize("masses", [(AF.mass, AF.mass), (1.0, 3.0)])
def test_no_interpenetration_and_momentum_and_centre_of_mass_conserved(masses):
    pos, vel, radius, mass, crash, touching = pair(3.0, masses, overlap=0.05)
    p0 = (mass[:, None] * vel).sum(axis=0)
    c0 = (mass[:, None] * pos).sum(axis=0) / mass.sum()
    step(pos, vel, radius, mass, crash, touching)
    assert np.linalg.norm(pos[1] - pos[0]) >= 2 * R - 1e-12
    np.testing.assert_allclose((mass[:, None] * vel).sum(axis=0), p0, atol=1e-12)
    np.testing.assert_allclose((mass[:, None] * pos).sum(axis=0) / mass.sum(), c0, atol=1e-12)
    if masses[0] != masses[1]:  # the heavier one moved less
        assert abs(pos[1, 0] - (2 * R - 0.05)) < abs(pos[0, 0])


def test_apart_pair_and_separating_pair_untouched():
    pos, vel, radius, mass, crash, touching = pair(3.0, overlap=-0.01)  # 1 cm apart
    pos0, vel0 = pos.copy(), vel.copy()
    assert len(step(pos, vel, radius, mass, crash, touching)) == 0
    np.testing.assert_array_equal(pos, pos0)
    np.testing.assert_array_equal(vel, vel0)
    assert touching[0, 1] == 0
    pos, vel, radius, mass, crash, touching = pair(-1.0)  # overlapping but moving apart
    vel0 = vel.copy()
    ev = step(pos, vel, radius, mass, crash, touching)
    np.testing.assert_array_equal(vel, vel0)
    assert ev[0, swarm.EV_SPEED] == 0.0 and ev[0, swarm.EV_KIND] == swarm.HIT_CONTACT


def test_three_vehicles_events_in_pair_order():
    pos = np.array([[0.0, 0.0, -2.0], [2 * R - 0.01, 0.0, -2.0], [0.0, 2 * R - 0.01, -2.0],
                    [5.0, 5.0, -2.0]])
    vel = np.array([[0.0, 0.0, 0.0], [-3.0, 0.0, 0.0], [0.0, -0.3, 0.0], [0.0, 0.0, 0.0]])
    n = len(pos)
    ev = step(pos, vel, np.full(n, R), np.full(n, AF.mass), np.full(n, 2.0),
              np.zeros((n, n), np.uint8))
    assert [(int(e[1]), int(e[2]), int(e[4]), int(e[5])) for e in ev] == [
        (0, 1, swarm.HIT_CRASH, 1), (0, 2, swarm.HIT_CONTACT, 2)]


# ---------------------------------------------------------------------------- downwash


def dw(pos, thrust, on=True):
    out = np.full((len(pos), 3), np.nan)
    swarm.downwash_force(np.asarray(pos, float), np.asarray(thrust, float),
                         np.full(len(pos), R), RHO, on, out)
    return out


HOVER = AF.mass * 9.80665


def test_downwash_pushes_the_lower_vehicle_down_only():
    out = dw([[0, 0, -3.0], [0.05, 0, -2.0]], [HOVER, HOVER])
    assert out[1, 2] > 0.0 and out[1, 0] == out[1, 1] == 0.0
    assert np.all(out[0] == 0.0)  # the upper one feels nothing
    assert out[1, 2] < HOVER  # a fraction of the upper one's thrust at 1 m below


def test_downwash_zero_sideways_beyond_the_wake_and_when_off():
    r_w, w = swarm.wake(HOVER, R, RHO, 1.0)
    assert R / math.sqrt(2) < r_w and 0.0 < w
    far = r_w + R + 1e-3
    np.testing.assert_array_equal(dw([[0, 0, -3.0], [far, 0, -2.0]], [HOVER, HOVER]), 0.0)
    assert dw([[0, 0, -3.0], [far - 0.02, 0, -2.0]], [HOVER, HOVER])[1, 2] > 0.0
    np.testing.assert_array_equal(dw([[0, 0, -3.0], [0, 0, -2.0]], [HOVER, HOVER], on=False), 0)
    np.testing.assert_array_equal(dw([[0, 0, -3.0], [0, 0, -2.0]], [0.0, HOVER]), 0.0)


def test_downwash_monotonic_in_thrust_and_decays_with_depth():
    forces = [dw([[0, 0, -3.0], [0, 0, -2.0]], [t, HOVER])[1, 2] for t in
              np.linspace(0.1, 2.0, 12) * HOVER]
    assert np.all(np.diff(forces) > 0.0)
    deep = [dw([[0, 0, -6.0], [0, 0, -6.0 + h]], [HOVER, HOVER])[1, 2] for h in
            (0.5, 1.0, 2.0, 4.0)]
    assert np.all(np.diff(deep) < 0.0)


def test_momentum_theory_far_wake():
    """Without mixing, the wake far below has twice the induced velocity and R / sqrt 2."""
    v_i = math.sqrt(HOVER / (2 * RHO * math.pi * R * R))
    h = 1e4 * R
    r_w, w = swarm.wake(HOVER, R, RHO, h)
    r_mt = r_w - swarm.WAKE_SPREAD * h
    assert r_mt == pytest.approx(R / math.sqrt(2), rel=1e-6)
    assert w * r_w / r_mt == pytest.approx(2 * v_i, rel=1e-6)
