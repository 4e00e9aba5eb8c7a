"""The batched physics step (octo_sitl/physics/dynamics_batch.py, docs/swarm.md 'Speed'): the
RK4 vectorised across vehicles is bitwise the scalar `dynamics.physics_steps`, vehicle by
vehicle, over every branch the derivative has (resting on the ground and lifting off, drag,
the body disturbance, no lag / a lag / a stiff lag, a rotor loss and a stuck rotor, a payload
change, a wall contact), for a count of vehicles that leaves a block partly filled. Pure
kernels, no flight."""

from __future__ import annotations

import math

import numpy as np

from octo_sitl.control.airframe_tables import load_airframe
from octo_sitl.physics import collision as col
from octo_sitl.physics import dynamics as dyn
from octo_sitl.physics import dynamics_batch as db
from octo_sitl.physics.faults import RotorFault
from octo_sitl.physics.payload import Payload
from octo_sitl.physics.plant import PhysicsModel, initial_state
from octo_sitl.scenario import load_scenario

N = 13  # two blocks of db.LANES = 8, the second with 3 unused lanes
DT = 1e-4  # s


CEILING = -2.5  # m NED: a ceiling that two vehicles rise into (one slowly, one fast)


def _models():
    af = load_airframe()
    disturbance = load_scenario().disturbance
    models = []
    for v in range(N):
        faults = ()
        if v % 3 == 0:
            faults = (RotorFault(rotor=1 + v % 8, time=0.01 * v,
                                 mode="stuck" if v % 2 else "loss"),)
        models.append(PhysicsModel.build(
            af, motor_time_constant=(0.0, 0.02, 1e-5, 0.005)[v % 4],
            disturbance=disturbance if v % 2 else None, rotor_faults=faults,
            drag=v % 5 == 1, payload=Payload(0.4, 0.05) if v % 4 == 2 else None))
    return af, models


def test_batched_step_is_bitwise_the_scalar_step():
    rng = np.random.default_rng(7)
    af, models = _models()
    world = np.zeros((1, col.W_FIELDS))
    world[0, 0], world[0, 1] = col.W_CEILING, CEILING
    # Vehicles hovering, two on the ground, two rising into the ceiling.
    s = np.stack([initial_state((rng.normal(), rng.normal(), 0.0 if v % 6 == 0 else
                                 -1.0 - rng.random()), yaw=rng.normal()) for v in range(N)])
    s[:, dyn.VEL:dyn.VEL + 3] = rng.normal(size=(N, 3)) * 0.5
    s[:, dyn.OMEGA:dyn.OMEGA + 3] = rng.normal(size=(N, 3)) * 0.3
    for v, up in ((5, 0.5), (7, 3.0)):
        s[v, dyn.POS + 2] = CEILING + af.hull_radius + 0.02
        s[v, dyn.VEL + 2] = -up
    pp = np.stack([m.params.copy() for m in models])
    pp[:, dyn.P_AIR:dyn.P_AIR + 3] = rng.normal(size=(N, 3))
    inertia = np.stack([m.inertia.copy() for m in models])
    inertia_inv = np.stack([m.inertia_inv.copy() for m in models])
    tmap = np.stack([m.torque_map for m in models])
    s2, pp2, j2, ji2 = s.copy(), pp.copy(), inertia.copy(), inertia_inv.copy()
    hover = math.sqrt(af.mass * af.gravity / (8 * pp[0, dyn.P_CT]))
    u1, u2 = np.zeros((N, 8)), np.zeros((N, 8))
    work, u_mean = np.zeros((6, dyn.N_STATE)), np.zeros(8)
    blocks, idx, codes = db.scratch(N), np.arange(N), np.zeros(N, dtype=np.int64)
    seen = set()
    for step in range(1500):
        t = step * DT
        w = hover * (1.0 + 0.15 * rng.normal(size=(N, 8)))
        scalar = [dyn.physics_steps(t, s[v], w[v], DT, 1, pp[v], inertia[v], inertia_inv[v],
                                    tmap[v], work, u_mean, u1[v], world)
                  for v in range(N)]
        db.physics_batch(t, idx, N, s2, w, DT, pp2, j2, ji2, tmap, u2, world, codes,
                         blocks)
        assert codes.tolist() == scalar, step
        seen.update(scalar)
    assert np.array_equal(s, s2) and np.array_equal(u1, u2)
    assert np.array_equal(pp, pp2, equal_nan=True)
    assert np.array_equal(inertia, j2) and np.array_equal(inertia_inv, ji2)
    # The paths ran: faults and the payload applied, a rotor stuck, a vehicle resting.
    assert (pp[:, dyn.P_HEALTH:dyn.P_HEALTH + 8] == 0.0).any() and (pp[:, dyn.P_N_STUCK] > 0).any()
    assert not np.isnan(pp[2, dyn.P_PAYLOAD_APPLIED_T])
    assert pp[5, col.P_CONTACTS] >= 1 and pp[7, col.P_WALL_CRASHES] >= 1
    assert {dyn.STEP_OK, dyn.STEP_CRASH} <= seen


def test_a_subset_of_vehicles_steps_and_the_others_stay():
    """Only the vehicles listed (the flying ones) move; a crashed one's state is untouched."""
    af, models = _models()
    s = np.stack([initial_state((float(v), 0.0, -1.0), yaw=0.0) for v in range(N)])
    before = s.copy()
    pp = np.stack([m.params.copy() for m in models])
    w = np.full((N, 8), af.rotor_speed_max)
    idx = np.array([1, 4, 12] + [0] * (N - 3))
    db.physics_batch(0.0, idx, 3, s, w, DT, pp, np.stack([m.inertia for m in models]),
                     np.stack([m.inertia_inv for m in models]),
                     np.stack([m.torque_map for m in models]), np.zeros((N, 8)),
                     np.zeros((0, 12)), np.zeros(N, dtype=np.int64), db.scratch(N))
    moved = np.any(s != before, axis=1)
    assert moved.tolist() == [v in (1, 4, 12) for v in range(N)]
