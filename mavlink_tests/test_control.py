"""The cascade: saturations, anti-windup, Eq. (26) signs, fixed gains, loop-rate check."""

from __future__ import annotations

import math

import numpy as np
import pytest

from octo_sitl.control import cascade as ctl
from octo_sitl.control.stability import stability_warnings, velocity_loop_margins
from octo_sitl.errors import ConfigError
from octo_sitl.scenario import Disturbance, ReferenceChange, Scenario
from octo_sitl.sim.loop import FlightConfig, fly


def _run(cm, meas, ref, steps, dt=1e-4, integ=None, gains=None):
    integ = np.zeros(ctl.N_INTEG) if integ is None else integ
    gains = cm.initial_gains() if gains is None else gains
    gamma, w, aux = np.zeros(4), np.zeros(8), np.zeros(4)
    for k in range(steps):
        ctl.control_step(k * dt, meas, ref, dt, True, cm.params, cm.pinv, cm.fuzzy_inputs,
                         cm.fuzzy_outputs, cm.fuzzy_rules, cm.fuzzy_input_max, integ, gains,
                         gamma, w, aux)
    return integ, gains, gamma, w, aux


def test_saturations_bound_every_output(airframe):
    cm = ctl.ControllerModel.build(airframe)
    meas = np.zeros(12)
    meas[6:9] = (0.9, -0.8, 2.5)  # large attitude errors
    meas[9:12] = (5.0, -4.0, 3.0)
    ref = np.array([50.0, -40.0, -30.0, 0.0, 0.0, 0.0, 0.0])  # far away
    _, _, gamma, w, aux = _run(cm, meas, ref, 10)
    lo, hi = airframe.torque_limit
    assert np.all(gamma[1:] >= lo) and np.all(gamma[1:] <= hi)
    assert abs(aux[ctl.A_PHI_D]) == pytest.approx(airframe.tilt_max)
    assert abs(aux[ctl.A_THETA_D]) == pytest.approx(airframe.tilt_max)
    assert np.all(w >= airframe.rotor_speed_min - 1e-9)
    assert np.all(w <= airframe.rotor_speed_max + 1e-9)
    assert aux[ctl.A_N_SAT] > 0
    # F_zd is saturated at Table 7's bound: f_T = (m g - F_z,min) / cos(phi) cos(theta).
    f_max = (airframe.mass * 9.81 - airframe.force_z_limit[0]) / (math.cos(0.9) * math.cos(0.8))
    assert gamma[0] == pytest.approx(f_max, rel=1e-9)


def test_anti_windup_holds_integrators_in_saturation(airframe):
    cm = ctl.ControllerModel.build(airframe, fuzzy=False)
    ref = np.zeros(7)
    ref[2] = -1.0
    # Saturating case: a huge roll error; the torque and the rotors saturate.
    meas = np.zeros(12)
    meas[6] = 1.2
    integ, *_ = _run(cm, meas, ref, 1000)
    assert integ[ctl.AX_ROLL] == 0.0
    # The same axis with a small error integrates ki e t (the integral term itself).
    meas[6] = 0.001
    meas[2] = -1.0
    integ, *_ = _run(cm, meas, ref, 1000)
    ki = airframe.fixed_gains[ctl.AX_ROLL, ctl.KI]
    assert integ[ctl.AX_ROLL] == pytest.approx(-ki * 0.001 * 0.1, rel=1e-9)
    # The navigation integrators stop while the tilt limit is active.
    meas[:] = 0.0
    meas[2] = -1.0
    ref[0] = 30.0
    integ, *_ = _run(cm, meas, ref, 1000)
    assert integ[ctl.AX_X] == 0.0


def test_yaw_error_is_wrapped(airframe):
    cm = ctl.ControllerModel.build(airframe, fuzzy=False)
    meas = np.zeros(12)
    meas[2] = -1.0
    meas[8] = math.radians(179.0)
    ref = np.zeros(7)
    ref[2] = -1.0
    ref[3] = math.radians(-179.0)  # 2 deg away, not 358
    _, _, gamma, _, _ = _run(cm, meas, ref, 1)
    kp = airframe.fixed_gains[ctl.AX_YAW, ctl.KP]
    assert gamma[3] == pytest.approx(kp * math.radians(2.0), rel=1e-6)


def _x_step(duration=10.0):
    return Scenario(name="x step", duration=duration,
                    initial={"x": 0.0, "y": 0.0, "z": 0.0, "psi": 0.0},
                    changes=(ReferenceChange(0.0, "z", -1.0), ReferenceChange(3.0, "x", 1.0)),
                    profile="smooth", transition_time=2.0,
                    disturbance=Disturbance(placement="off"))


def test_printed_eq26_diverges_corrected_tracks(airframe):
    good = fly(airframe, _x_step(), FlightConfig()).log
    bad = fly(airframe, _x_step(), FlightConfig(printed_eq26=True))
    assert abs(good["x"][-1] - 1.0) < 0.01
    assert np.max(np.abs(good["y"])) < 0.01
    # Printed signs: x runs away from the reference (or the vehicle crashes).
    assert bad.crash_time is not None or np.max(np.abs(bad.log["x"])) > 5.0


def test_fixed_gains_are_constant(airframe):
    log = fly(airframe, _x_step(8.0), FlightConfig(fuzzy=False)).log
    for i, axis in enumerate(("x", "y", "z", "phi", "theta", "psi")):
        for j, k in enumerate(("kp", "kv", "ki")):
            assert np.all(log[f"{k}_{axis}"] == airframe.fixed_gains[i, j])
    assert abs(log["x"][-1] - 1.0) < 0.05


def test_tilt_limit_option_bounds_the_references(airframe):
    tilt = math.radians(5.0)
    log = fly(airframe, _x_step(6.0), FlightConfig(tilt_max=tilt)).log
    assert np.max(np.abs(log["theta_ref"])) <= tilt + 1e-12
    assert np.max(np.abs(log["theta_ref"])) == pytest.approx(tilt)


def test_stability_check_flags_the_paper_gains_below_10khz(airframe):
    assert stability_warnings(airframe, 10_000.0, fuzzy=True) == []
    warnings = stability_warnings(airframe, 1_000.0, fuzzy=True)
    assert any(w.startswith("yaw:") for w in warnings)
    yaw = {m.axis: m for m in velocity_loop_margins(airframe, 1000.0, True)}["yaw"]
    assert yaw.ratio == pytest.approx(135.0 / 0.0079 / 1000.0)


def test_paper_gains_chatter_at_1khz(airframe):
    """SPEC §4 measured: at 1 kHz the paper's yaw loop chatters the rotors between limits."""
    res = fly(airframe, _x_step(4.0), FlightConfig(control_rate=1000.0, physics_rate=10_000.0))
    assert res.saturated_fraction > 0.2 or res.crash_time is not None


def test_attitude_layer_alone_tracks_a_rate_setpoint(airframe):
    """The inner layer on its own (the companion's `attitude` level): a body-rate setpoint
    gives tau = kv (Omega_d - Omega) and never touches the integrators."""
    cm = ctl.ControllerModel.build(airframe, fuzzy=False)
    meas = np.zeros(12)
    att_sp = np.zeros(ctl.N_ATT_SP)
    att_sp[ctl.AS_THRUST] = airframe.mass * 9.81
    att_sp[ctl.AS_P:ctl.AS_R + 1] = (0.01, -0.005, 0.001)
    att_sp[ctl.AS_RATES_ONLY] = 1.0
    integ, gains = np.zeros(ctl.N_INTEG), cm.initial_gains()
    gamma, w, aux = np.zeros(4), np.zeros(8), np.zeros(4)
    ctl.attitude_control(0.0, meas, att_sp, 1e-3, True, cm.params, cm.pinv, cm.fuzzy_inputs,
                         cm.fuzzy_outputs, cm.fuzzy_rules, cm.fuzzy_input_max, integ, gains,
                         gamma, w, aux)
    kv = airframe.fixed_gains[[ctl.AX_ROLL, ctl.AX_PITCH, ctl.AX_YAW], ctl.KV]
    np.testing.assert_allclose(gamma[1:], kv * np.array([0.01, -0.005, 0.001]), rtol=1e-12)
    assert gamma[0] == pytest.approx(airframe.mass * 9.81)
    assert np.all(integ[:6] == 0.0)
    # The commanded rotor speeds realise Gamma exactly (no rotor at a limit).
    from octo_sitl.vehicle.geometry import effectiveness
    np.testing.assert_allclose(effectiveness(airframe) @ w**2, gamma, rtol=1e-9)


def test_reference_acceleration_is_the_derivative_of_the_reference_velocity():
    """acceleration_at (the feedforward's input) = d/dt of reference_at's velocity, for the
    paper's scenario with smooth references; zero outside the transitions."""
    from octo_sitl.scenario import load_scenario
    from octo_sitl.sim.references import N_REF, acceleration_at, reference_at

    sc = load_scenario()
    axis, t0, delta, base = sc.change_arrays()
    dur = sc.transition_duration
    ref_a, ref_b, acc = np.zeros(N_REF), np.zeros(N_REF), np.zeros(3)
    h = 1e-5
    peak = 0.0
    for t in np.arange(0.0, 30.0, 0.01):
        reference_at(t - h, axis, t0, delta, base, dur, ref_a)
        reference_at(t + h, axis, t0, delta, base, dur, ref_b)
        acceleration_at(t, axis, t0, delta, dur, acc)
        np.testing.assert_allclose(acc, (ref_b[4:7] - ref_a[4:7]) / (2 * h), atol=1e-4)
        peak = max(peak, float(np.abs(acc).max()))
    assert peak == pytest.approx(5.7735 / dur**2, rel=1e-3)  # quintic: 10/sqrt(3) d / T^2
    acceleration_at(10.0, axis, t0, delta, dur, acc)  # between transitions
    assert (acc == 0.0).all()


def test_acceleration_feedforward_tilts_toward_the_acceleration():
    """+x (north) acceleration with psi = 0 pitches nose down (theta_d -= a/g); up (-z)
    acceleration adds m a thrust; the tilt limit still holds."""
    from octo_sitl.control import cascade as ctl
    from octo_sitl.control.airframe_tables import load_airframe
    from octo_sitl.control.feedforward import add_acceleration_feedforward

    af = load_airframe()
    cm = ctl.ControllerModel.build(af)
    meas = np.zeros(12)
    att = np.zeros(ctl.N_ATT_SP)
    att[ctl.AS_THRUST] = af.mass * af.gravity
    add_acceleration_feedforward(meas, np.array([1.0, 0.0, -2.0]), 1.0, cm.params, att)
    assert att[ctl.AS_THETA] == pytest.approx(-1.0 / af.gravity)
    assert att[ctl.AS_PHI] == pytest.approx(0.0)
    assert att[ctl.AS_THRUST] == pytest.approx(af.mass * (af.gravity + 2.0))
    add_acceleration_feedforward(meas, np.array([0.0, 100.0, 0.0]), 1.0, cm.params, att)
    assert att[ctl.AS_PHI] == pytest.approx(cm.params[ctl.C_TILT_MAX])


def _attitude_step(cm, meas, att_sp, integ, gains, dt=4e-3, schedule=False):
    gamma, w, aux = np.zeros(4), np.zeros(8), np.zeros(4)
    ctl.attitude_control(0.0, meas, att_sp, dt, schedule, cm.params, cm.pinv, cm.fuzzy_inputs,
                         cm.fuzzy_outputs, cm.fuzzy_rules, cm.fuzzy_input_max, integ, gains,
                         gamma, w, aux)
    return gamma


def test_a_gain_change_does_not_kick_the_stored_integral(airframe):
    """The integrator holds the integral term ki int(e) (N m), not int(e): when the scheduler
    moves ki (Z -> SP: x3.4), the torque the integral carries (here the 4 N m that cancels the
    paper's disturbance) stays where it is instead of jumping with ki."""
    cm = ctl.ControllerModel.build(airframe, fuzzy=False)
    meas = np.zeros(12)
    att_sp = np.zeros(ctl.N_ATT_SP)
    att_sp[ctl.AS_THRUST] = airframe.mass * 9.81
    integ, gains = np.zeros(ctl.N_INTEG), cm.initial_gains()
    integ[ctl.AX_ROLL] = -4.0  # N m, no attitude error, at rest
    low = _attitude_step(cm, meas, att_sp, integ.copy(), gains)[1]
    gains[ctl.AX_ROLL, ctl.KI] *= 3.4
    high = _attitude_step(cm, meas, att_sp, integ.copy(), gains)[1]
    assert low == pytest.approx(-4.0) and high == pytest.approx(-4.0)


def _filtered(airframe):
    """The paper's tables with the attitude schedulers of the 250 Hz gain sets
    (attitude_rate_input: filtered_setpoint_rate)."""
    from octo_sitl.control.gain_sets import GainSet, apply_gain_set

    gs = GainSet("t", "", 250.0, 0.02, np.ones((6, 3)),
                 attitude_rate_input="filtered_setpoint_rate")
    return apply_gain_set(airframe, gs)


def _roll_kv_after(airframe, p_meas, phi_d_rate, steps=250, dt=4e-3, jitter=0.0):
    """kv of the roll scheduler after `steps` steps with the roll setpoint ramping at
    `phi_d_rate` rad/s and the vehicle's roll rate p = p_meas (+ a +-jitter square wave)."""
    cm = ctl.ControllerModel.build(airframe)
    meas = np.zeros(12)
    att_sp = np.zeros(ctl.N_ATT_SP)
    att_sp[ctl.AS_THRUST] = airframe.mass * 9.81
    integ, gains = np.zeros(ctl.N_INTEG), cm.initial_gains()
    for k in range(steps):
        att_sp[ctl.AS_PHI] = phi_d_rate * k * dt
        meas[6] = att_sp[ctl.AS_PHI]  # tracking the setpoint exactly
        meas[9] = p_meas + (jitter if k % 2 else -jitter)
        _attitude_step(cm, meas, att_sp, integ, gains, dt, schedule=True)
    return gains[ctl.AX_ROLL, ctl.KV]


def test_roll_scheduler_reads_the_rate_error_against_the_setpoint_rate(airframe):
    """filtered_setpoint_rate (px4_250hz, px4_attitude): a manoeuvre tracked at 0.3 rad/s is
    no error, the scheduler stays at Z (the paper's Omega_d = 0 reads |p| = 0.3 as BP).
    Vehicle at rest while the setpoint moves at 0.3 rad/s: a real rate error, scheduled up."""
    af = _filtered(airframe)
    kv_z, kv_bp_side = (af.fuzzy.evaluate("roll", 0.0, r)[1] for r in (0.0, 0.3))
    assert _roll_kv_after(af, 0.3, 0.3) == pytest.approx(kv_z, rel=1e-6)
    assert _roll_kv_after(af, 0.0, 0.3) == pytest.approx(kv_bp_side, rel=1e-3)
    assert kv_bp_side > 1.5 * kv_z


def test_roll_scheduler_low_passes_ringing(airframe):
    """filtered_setpoint_rate: +-0.5 rad/s of 125 Hz ringing (or gyro noise) on p does not
    move the gains off Z; the unfiltered input would read it as BP."""
    af = _filtered(airframe)
    kv_z = af.fuzzy.evaluate("roll", 0.0, 0.0)[1]
    assert _roll_kv_after(af, 0.0, 0.0, jitter=0.5) == pytest.approx(kv_z, rel=1e-6)
    assert af.fuzzy.evaluate("roll", 0.0, 0.5)[1] > 3.0 * kv_z


def test_paper_tables_schedule_on_the_paper_inputs(airframe):
    """The paper's tables (fuzzy.attitude_rate_input: rate_error, SPEC §5): the roll
    scheduler reads |phi~| and |p~| = |p| (Omega_d = 0) of this very step, unfiltered: a
    tracked 0.3 rad/s manoeuvre is read as a rate error of 0.3, and the last step's p alone
    sets the gains (the filtered input would still be near 0 after one step)."""
    assert airframe.fuzzy.attitude_rate_input == "rate_error"
    kv_z, kv_03 = (airframe.fuzzy.evaluate("roll", 0.0, r)[1] for r in (0.0, 0.3))
    assert _roll_kv_after(airframe, 0.3, 0.3) == pytest.approx(kv_03, rel=1e-12)
    assert _roll_kv_after(airframe, 0.0, 0.0, jitter=0.5) == pytest.approx(
        airframe.fuzzy.evaluate("roll", 0.0, 0.5)[1], rel=1e-12)
    # one step: p = 0.2 and phi~ = 0.12 give exactly the tables' gains at (0.12, 0.2)
    cm = ctl.ControllerModel.build(airframe)
    meas, att_sp = np.zeros(12), np.zeros(ctl.N_ATT_SP)
    att_sp[ctl.AS_THRUST] = airframe.mass * 9.81
    att_sp[ctl.AS_PHI], meas[9] = 0.12, -0.2
    integ, gains = np.zeros(ctl.N_INTEG), cm.initial_gains()
    _attitude_step(cm, meas, att_sp, integ, gains, schedule=True)
    np.testing.assert_allclose(gains[ctl.AX_ROLL], airframe.fuzzy.evaluate("roll", 0.12, 0.2),
                               rtol=1e-12)
    assert kv_03 > 1.5 * kv_z


def test_extra_delay_steps_hold_the_rotors_back(airframe):
    """`extra_delay_steps` n: the command computed at step k reaches the motors at step k + n;
    before the first command the rotors idle (ideal motors: the logged speed is the applied)."""
    sc = _x_step(0.05)
    base = dict(control_rate=250.0, physics_rate=1000.0, log_rate=250.0, schedule_rate=250.0)
    w0 = fly(airframe, sc, FlightConfig(**base)).log["w1"]
    w2 = fly(airframe, sc, FlightConfig(**base, extra_delay_steps=2)).log["w1"]
    assert w0[0] > 2 * airframe.rotor_speed_min
    np.testing.assert_allclose(w2[:2], airframe.rotor_speed_min, rtol=1e-9)
    assert w2[2] > 2 * airframe.rotor_speed_min
    for bad in (-1, 1.5, True):
        with pytest.raises(ConfigError, match="extra-delay-steps"):
            fly(airframe, sc, FlightConfig(**base, extra_delay_steps=bad))


def test_gyro_noise_is_seeded_and_the_log_keeps_truth(airframe):
    """White noise on the controller's p, q, r: one seed one flight; the log stays the truth."""
    from octo_sitl.control.gain_sets import select_gain_set

    flown = select_gain_set(airframe, 250.0, 0.02, "px4_250hz")[1]
    sc = _x_step(1.0)
    base = dict(control_rate=250.0, physics_rate=1000.0, log_rate=250.0, schedule_rate=250.0,
                motor_time_constant=0.02)
    a = fly(flown, sc, FlightConfig(**base, gyro_noise_density=8.7e-4, noise_seed=3)).log
    b = fly(flown, sc, FlightConfig(**base, gyro_noise_density=8.7e-4, noise_seed=3)).log
    c = fly(flown, sc, FlightConfig(**base, gyro_noise_density=8.7e-4, noise_seed=4)).log
    np.testing.assert_array_equal(a["p"], b["p"])
    assert not np.array_equal(a["p"], c["p"])
    # Logged p is the body rate itself (sigma of the noise: 0.014 rad/s): it matches the
    # central difference of the logged roll angle.
    dphi = (a["phi"][2:] - a["phi"][:-2]) * 250.0 / 2.0
    assert np.max(np.abs(a["p"][1:-1] - dphi)) < 2e-3
    with pytest.raises(ConfigError, match="gyro-noise-density"):
        fly(flown, sc, FlightConfig(**base, gyro_noise_density=-1.0))
