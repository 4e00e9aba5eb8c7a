"""The model of PX4 v1.15's multicopter control (octo_sitl/control/px4_multicopter.py):
allocation normalisation and desaturation (control_allocator), attitude law (mc_att_control
AttitudeControl.cpp), rate PID (lib/rate_control), thrust model (FunctionMotors), gyro
filters (VehicleAngularVelocity), and a closed loop on our plant."""

from __future__ import annotations

import math

import numpy as np
import pytest

from octo_sitl.actuators import ActuatorMap
from octo_sitl.control import px4_multicopter as px
from octo_sitl.errors import ConfigError
from octo_sitl.physics import dynamics as dyn
from octo_sitl.physics.plant import PhysicsModel, Plant, initial_state
from octo_sitl.px4.airframe_files import px4_params


@pytest.fixture(scope="module")
def params(airframe):
    return px4_params(airframe)


@pytest.fixture(scope="module")
def model(params):
    return px.Px4McModel.from_params(params)


def test_normalisation_matches_the_geometry(airframe, model):
    """Roll and pitch share one scale: normalised 1 = 2 CT sqrt(sum y^2) N m for our
    symmetric octorotor; yaw 1 = 8 CT |KM|; thrust 1 = every rotor at full thrust."""
    ct = airframe.thrust_coefficient * airframe.rotor_speed_max ** 2
    y = airframe.rotor_position[:, 1]
    km = airframe.torque_coefficient / airframe.thrust_coefficient
    assert model.torque_scale[0] == pytest.approx(2 * ct * math.sqrt(np.sum(y * y)), rel=1e-5)
    assert model.torque_scale[1] == pytest.approx(model.torque_scale[0])
    assert model.torque_scale[2] == pytest.approx(8 * ct * km, rel=1e-5)
    assert model.thrust_scale == pytest.approx(8 * ct, rel=1e-5)
    # unsaturated: what is asked is allocated
    assert model.eff[:3] @ model.mix[:, :3] == pytest.approx(np.eye(3), abs=1e-9)
    assert np.allclose(model.mix[:, 3], -1.0)


def test_allocation_unsaturated_is_exact_and_saturated_reduces_thrust_first(model):
    act, un = np.zeros(8), np.zeros(3)
    torque = np.array([0.05, -0.03, 0.02])
    px.allocate(torque, 0.4, model.mix, model.eff, model.params, act, un)
    assert np.abs(un).max() < 1e-12
    assert act.mean() == pytest.approx(0.4)
    # full thrust and a roll demand: thrust gives way, roll is kept (airmode off)
    px.allocate(np.array([0.3, 0.0, 0.0]), 1.0, model.mix, model.eff, model.params, act, un)
    assert act.max() <= 1.0 and act.min() >= 0.0
    assert abs(un[0]) < 1e-9
    assert act.mean() < 1.0
    # zero thrust: nothing to take roll torque from (thrust is never raised)
    px.allocate(np.array([0.3, 0.0, 0.0]), 0.0, model.mix, model.eff, model.params, act, un)
    assert act.min() >= 0.0 and un[0] > 0.1


def test_thrust_model_inverts_px4_thrust_curve(model):
    f = model.params[px.P_THR_FAC]
    x = np.linspace(0.0, 1.0, 11)
    u = np.zeros(11)
    px.motor_controls(x, f, 11, u)
    assert f * u * u + (1 - f) * u == pytest.approx(x, abs=1e-12)


def test_attitude_law_gains_yaw_weight_and_rate_limits(params):
    p = dict(params, MC_ROLL_P=5.0, MC_PITCH_P=4.0, MC_YAW_P=2.0, MC_YAW_WEIGHT=0.5,
             MC_ROLLRATE_MAX=30.0)
    m = px.Px4McModel.from_params(p)
    out = np.zeros(3)
    q = np.array(px.euler_to_quaternion(0.0, 0.0, 0.0))
    px.attitude_law(q, np.array(px.euler_to_quaternion(0.0, 0.01, 0.0)), 0.0, m.params, out)
    assert out == pytest.approx([0.0, 4.0 * 0.01, 0.0], rel=1e-4, abs=1e-9)
    # pure yaw error: the yaw weight scales the error, MC_YAW_P / w undoes it
    px.attitude_law(q, np.array(px.euler_to_quaternion(0.0, 0.0, 0.02)), 0.0, m.params, out)
    assert out[2] == pytest.approx(2.0 * 0.02, rel=1e-3)
    # a large roll error saturates at MC_ROLLRATE_MAX
    px.attitude_law(q, np.array(px.euler_to_quaternion(0.5, 0.0, 0.0)), 0.0, m.params, out)
    assert out[0] == pytest.approx(math.radians(30.0))
    # yaw rate feedforward about world z, seen in the body of a rolled vehicle
    qr = np.array(px.euler_to_quaternion(0.3, 0.0, 0.0))
    px.attitude_law(qr, qr, 1.0, m.params, out)
    assert out == pytest.approx([0.0, math.sin(0.3), math.cos(0.3)], abs=1e-9)


def test_rate_pid_terms_integrator_limit_and_landed_freeze(params):
    p = dict(params, MC_ROLLRATE_P=0.1, MC_ROLLRATE_I=2.0, MC_ROLLRATE_D=0.0,
             MC_ROLLRATE_K=1.5, MC_RR_INT_LIM=0.05, IMU_GYRO_CUTOFF=0.0, IMU_DGYRO_CUTOFF=0.0)
    c = px.Px4MulticopterControl(px.Px4McModel.from_params(p))
    gyro = np.zeros(3)
    c.rates(gyro, (0.2, 0.0, 0.0), 0.4, landed=True)
    assert c.torque_sp[0] == pytest.approx(1.5 * 0.1 * 0.2)
    assert c.integral[0] == 0.0  # landed: no integration
    for _ in range(500):
        c.rates(gyro, (0.2, 0.0, 0.0), 0.4, landed=False)
    assert c.integral[0] == pytest.approx(0.05)  # MC_RR_INT_LIM
    c.reset()
    assert c.integral[0] == 0.0


def test_integrator_holds_against_allocator_saturation(params):
    p = dict(params, MC_ROLLRATE_I=5.0, MC_RR_INT_LIM=10.0)
    c = px.Px4MulticopterControl(px.Px4McModel.from_params(p))
    for _ in range(5):  # zero thrust: no roll torque can be made
        c.rates(np.zeros(3), (3.0, 0.0, 0.0), 0.0)
    held = c.integral[0]
    assert 0.0 < held < 0.15  # grew until the first allocator status (5 ms)
    for _ in range(200):
        c.rates(np.zeros(3), (3.0, 0.0, 0.0), 0.0)
    assert c.unallocated[0] > 0.0
    assert c.integral[0] == held  # then held


def test_gyro_lowpass_dc_gain_and_cutoff():
    b0, b1, b2, a1, a2, on = px.lowpass2p_coefficients(250.0, 40.0)
    assert on == 1.0
    z = np.exp(1j * 2 * np.pi * np.array([0.0, 40.0]) / 250.0)
    h = (b0 + b1 / z + b2 / z ** 2) / (1 + a1 / z + a2 / z ** 2)
    assert abs(h[0]) == pytest.approx(1.0)
    assert abs(h[1]) == pytest.approx(1 / math.sqrt(2), rel=1e-6)  # -3 dB at the cutoff
    assert px.lowpass2p_coefficients(250.0, 200.0)[5] == 0.0  # above Nyquist: off


def test_bad_parameters_give_one_line_errors(params):
    with pytest.raises(ConfigError, match="THR_MDL_FAC"):
        px.Px4McModel.from_params(dict(params, THR_MDL_FAC=1.5))
    with pytest.raises(ConfigError, match="MC_ROLL_P"):
        px.Px4McModel.from_params(dict(params, MC_ROLL_P=float("nan")))
    with pytest.raises(ConfigError, match="CA_ROTOR_COUNT"):
        px.Px4McModel.from_params(dict(params, CA_ROTOR_COUNT=0))


def _fly_step(airframe, params, euler_sp, seconds=2.0):
    amap = ActuatorMap.from_airframe(airframe)
    c = px.Px4MulticopterControl(px.Px4McModel.from_params(params))
    s0 = initial_state((0.0, 0.0, -2.0))
    s0[dyn.ROTOR:dyn.ROTOR + 8] = airframe.hover_rotor_speed
    plant = Plant(airframe, PhysicsModel.build(airframe, motor_time_constant=0.02), state=s0)
    q_sp = np.array(px.euler_to_quaternion(*euler_sp))
    hist = []
    for _ in range(int(seconds / 0.004)):
        s = plant.s
        u = c.attitude(s[dyn.QUAT:dyn.QUAT + 4], s[dyn.OMEGA:dyn.OMEGA + 3], q_sp,
                       params["MPC_THR_HOVER"])
        plant.step(np.array([amap.speed(x) for x in u]), 0.004)
        hist.append(dyn.euler_from_quat(plant.s[dyn.QUAT:dyn.QUAT + 4]))
    return np.array(hist)


def test_closed_loop_on_our_plant_tracks_an_attitude_step(airframe, params):
    """Our plant (20 ms motor lag) under the model with the airframe's gains: a 10 deg roll
    and 5 deg pitch step settles, with no sustained oscillation."""
    sp = (math.radians(10.0), math.radians(-5.0), 0.0)
    h = _fly_step(airframe, params, sp)
    final = h[-50:]
    assert np.abs(final[:, 0] - sp[0]).max() < math.radians(0.5)
    assert np.abs(final[:, 1] - sp[1]).max() < math.radians(0.5)
    assert np.abs(final[:, 2]).max() < math.radians(1.0)
    assert h[:, 0].max() < sp[0] * 1.3  # overshoot bounded


def test_autopilot_defines_px4_parameters_with_the_airframe_values(airframe, params):
    """The autopilot's ParamStore carries MC_* / CA_* / THR_MDL_FAC with our airframe file's
    values, and a change reaches the attitude level's PX4 model."""
    from octo_sitl.autopilot.core import AutopilotCore
    core = AutopilotCore(airframe)
    for name in ("MC_ROLLRATE_P", "MC_PITCH_P", "MC_YAW_WEIGHT", "THR_MDL_FAC",
                 "CA_ROTOR3_PY", "CA_ROTOR5_KM"):
        assert core.params.get(name) == pytest.approx(params[name], rel=1e-6), name
    model = core.fc.px4.model
    assert model.params[px.P_P_R] == pytest.approx(params["MC_ROLLRATE_P"], rel=1e-6)
    core.params.set("MC_ROLL_P", 3.0)
    core.params.set("MC_ROLLRATE_K", 2.0)
    core._apply_params()
    p = core.fc.px4.model.params
    assert p[px.P_KP_R] == pytest.approx(3.0)
    assert p[px.P_P_R] == pytest.approx(2.0 * params["MC_ROLLRATE_P"], rel=1e-6)
    with pytest.raises(ValueError):
        core.params.set("MC_ROLL_P", 50.0)  # outside PX4's bounds
