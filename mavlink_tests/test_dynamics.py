"""The plant: hover equilibrium, free fall, torque response, ground contact, tumbling."""

from __future__ import annotations

import math

import numpy as np
import pytest

from octo_sitl.physics import dynamics as dyn
from octo_sitl.physics.plant import PhysicsModel, Plant, initial_state
from octo_sitl.vehicle.geometry import allocation, effectiveness

RPM = 60.0 / (2.0 * math.pi)


def make_plant(airframe, z=0.0, rate=10_000.0, **kw):
    return Plant(airframe, PhysicsModel.build(airframe, **kw), physics_rate=rate,
                 state=initial_state((0.0, 0.0, z)))


def test_hover_speed_at_table6_mass(airframe):
    w = airframe.hover_rotor_speed
    assert w * RPM == pytest.approx(20_139, rel=0.005)
    assert 8 * airframe.thrust_coefficient * w**2 == pytest.approx(airframe.mass * 9.81, rel=1e-12)


def test_hover_equilibrium_holds(airframe):
    plant = make_plant(airframe, z=-1.0)
    plant.step(np.full(8, airframe.hover_rotor_speed), 5.0)
    st = plant.snapshot()
    np.testing.assert_allclose(st.position, [0, 0, -1], atol=1e-9)
    np.testing.assert_allclose(st.velocity, 0, atol=1e-9)
    np.testing.assert_allclose(st.euler, 0, atol=1e-12)
    np.testing.assert_allclose(st.specific_force, [0, 0, -9.81], atol=1e-9)


def test_free_fall(airframe):
    plant = make_plant(airframe, z=-100.0)
    w = np.full(8, airframe.rotor_speed_min)
    plant.step(w, 2.0)
    a = 9.81 - 8 * airframe.thrust_coefficient * airframe.rotor_speed_min**2 / airframe.mass
    st = plant.snapshot()
    assert st.position[2] == pytest.approx(-100 + 0.5 * a * 4.0, abs=1e-9)
    assert st.velocity[2] == pytest.approx(2.0 * a, abs=1e-9)
    # An accelerometer in free fall reads only the rotor thrust.
    assert st.specific_force[2] == pytest.approx(a - 9.81, abs=1e-9)


def test_pure_torque_spins_up_at_j_inverse_tau(airframe):
    pinv = allocation(effectiveness(airframe))
    tau = np.array([0.05, -0.03, 0.01])
    u = pinv @ np.array([airframe.mass * 9.81, *tau])
    plant = make_plant(airframe, z=-1.0)
    dt = 1e-3
    plant.step(np.sqrt(u), dt)
    omega_dot = plant.snapshot().body_rates / dt
    expected = np.linalg.solve(airframe.inertia, tau)
    np.testing.assert_allclose(omega_dot, expected, rtol=1e-4)
    assert expected[2] != pytest.approx(tau[2] / airframe.inertia[2, 2], rel=1e-6), \
        "full inertia: products of inertia couple the axes"


def test_ground_holds_and_lift_off(airframe):
    plant = make_plant(airframe)
    plant.step(np.full(8, 0.9 * airframe.hover_rotor_speed), 2.0)
    st = plant.snapshot()
    assert st.position[2] == 0.0 and np.all(st.velocity == 0.0)
    assert st.on_ground
    assert st.specific_force[2] == pytest.approx(-9.81, abs=1e-12)
    plant.step(np.full(8, 1.1 * airframe.hover_rotor_speed), 0.5)
    st = plant.snapshot()
    assert st.position[2] < -0.1 and not st.on_ground


def test_tumbling_never_gives_nan(airframe):
    s = initial_state((0.0, 0.0, -1e6))
    s[dyn.OMEGA:dyn.OMEGA + 3] = (40.0, -25.0, 30.0)
    plant = Plant(airframe, PhysicsModel.build(airframe), physics_rate=10_000.0, state=s)
    for _ in range(20):
        plant.step(np.full(8, airframe.rotor_speed_min), 0.5)
        st = plant.snapshot()
        assert np.all(np.isfinite(st.euler)) and np.all(np.isfinite(st.quaternion))
        assert np.linalg.norm(st.quaternion) == pytest.approx(1.0, abs=1e-12)
    # Upside down at some point: Euler angles report it without a singularity.
    assert np.isfinite(plant.snapshot().euler).all()


def test_fast_ground_impact_is_a_crash(airframe):
    plant = make_plant(airframe, z=-5.0)
    code = plant.step(np.full(8, airframe.rotor_speed_min), 2.0)
    assert code == dyn.STEP_CRASH and plant.crashed
    assert plant.snapshot().position[2] == 0.0


def test_gentle_touchdown_is_not_a_crash(airframe):
    plant = make_plant(airframe, z=-0.05)
    code = plant.step(np.full(8, 0.95 * airframe.hover_rotor_speed), 1.0)
    assert code != dyn.STEP_CRASH and not plant.crashed
    assert plant.snapshot().on_ground


def test_motor_lag_is_first_order(airframe):
    tau = 0.02
    plant = make_plant(airframe, motor_time_constant=tau)
    w0, w1 = airframe.rotor_speed_min, airframe.rotor_speed_max
    plant.s[dyn.ROTOR:dyn.ROTOR + 8] = w0
    plant.step(np.full(8, w1), tau)
    w = plant.snapshot().rotor_speed
    np.testing.assert_allclose(w, w1 + (w0 - w1) * math.exp(-1.0), rtol=1e-6)


@pytest.mark.parametrize("tau", [17.5e-6, 20.7e-6, 49e-6])
def test_a_motor_lag_shorter_than_the_step_is_exact_not_unstable(airframe, tau):
    """Lags the default SPEC draws (uniform 0-5 ms) below RK4's stability limit at 10 kHz
    (dt / tau > 2.785) blew the rotor speeds up and crashed the flight at 0.6 ms (2 of 200
    flights); they take the exact exponential step (physics/dynamics.py, STIFF_LAG_STEPS)."""
    plant = make_plant(airframe, z=-1.0, motor_time_constant=tau)
    w0, w1 = airframe.rotor_speed_min, airframe.hover_rotor_speed
    plant.s[dyn.ROTOR:dyn.ROTOR + 8] = w0
    plant.step(np.full(8, w1), 1e-4)  # one physics step
    np.testing.assert_allclose(plant.snapshot().rotor_speed,
                               w1 + (w0 - w1) * math.exp(-1e-4 / tau), rtol=1e-12)
    plant.step(np.full(8, w1), 0.5)
    st = plant.snapshot()
    np.testing.assert_allclose(st.rotor_speed, w1, rtol=1e-9)
    assert np.all(np.isfinite(st.position)) and abs(st.position[2] + 1.0) < 0.01


def test_nan_commands_never_reach_the_state(airframe):
    plant = make_plant(airframe, z=-1.0)
    cmd = np.full(8, airframe.hover_rotor_speed)
    cmd[2] = np.nan
    cmd[5] = np.inf
    plant.step(cmd, 0.1)
    assert np.all(np.isfinite(plant.s))
    with pytest.raises(ValueError, match="8 rotor speeds"):
        plant.step(np.ones(7), 0.1)


def test_wind_force_accelerates(airframe):
    plant = make_plant(airframe, z=-10.0, wind_force=(1.772, 0.0, 0.0))
    plant.step(np.full(8, airframe.hover_rotor_speed), 1.0)
    st = plant.snapshot()
    assert st.velocity[0] == pytest.approx(1.0, rel=1e-9)
    assert st.position[0] == pytest.approx(0.5, rel=1e-9)
