"""The default `octo-sitl fly`: acceptance figures, the log contract and re-integration."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from octo_sitl.log import LOG_COLUMNS, FlightLog
from octo_sitl.scenario import load_scenario
from octo_sitl.sim.loop import FlightConfig, fly

RPM = 60.0 / (2.0 * math.pi)


def test_default_flight_tracks_within_a_centimetre(paper_flight):
    log = paper_flight.log
    assert paper_flight.crash_time is None and paper_flight.flip_time is None
    assert log["t"][-1] == pytest.approx(30.0 - 1e-3)
    for axis in "xyz":
        err = log[axis] - log[f"{axis}_ref"]
        assert math.sqrt(np.mean(err**2)) <= 0.01, axis
    assert paper_flight.saturated_fraction <= 0.01
    # The command-placed disturbance shows in the commanded roll torque (Fig. 15a).
    i = int(round(9.0 * 1000))
    assert log["dist_phi_cmd"][i] == pytest.approx(4.0, rel=1e-9)
    assert log["dist_phi"][i] == 0.0


def test_hover_rotor_speed_and_thrust(paper_flight, airframe):
    log = paper_flight.log
    window = (log["t"] >= 5.0) & (log["t"] < 6.0)
    w = np.sqrt(np.mean(log.data[window][:, [LOG_COLUMNS.index(f"w{k}") for k in range(1, 9)]]
                        ** 2))
    assert w * RPM == pytest.approx(20_139, rel=0.005)
    assert np.mean(log["thrust"][window]) == pytest.approx(airframe.mass * 9.81, rel=1e-3)


def test_log_columns_and_csv_round_trip(paper_flight, tmp_path):
    log = paper_flight.log
    assert log.columns[: len(LOG_COLUMNS)] == LOG_COLUMNS
    path = tmp_path / "log.csv"
    small = FlightLog(log.columns, log.data[::1000])
    small.write_csv(path)
    back = FlightLog.read_csv(path)
    assert back.columns == small.columns
    np.testing.assert_allclose(back.data, small.data, rtol=1e-14, atol=0)


def test_fuzzy_gains_move_during_the_flight(paper_flight, airframe):
    log = paper_flight.log
    for name in ("kp_phi", "kv_phi", "kp_theta", "kv_theta"):
        assert np.ptp(log[name]) > 0, name
    # As in the paper's Fig. 13, the translation errors stay in the Z terms of Table 4, so
    # the x and y gains stay at the centroid of Z (only the (Z, Z) rule fires).
    for name in ("kp_x", "kv_x", "kp_y"):
        assert np.ptp(log[name]) == 0, name
    assert log["kp_x"][0] == pytest.approx(airframe.fuzzy.evaluate("x", 0.0, 0.0)[0])
    # Each gain stays inside its output universe.
    for i, axis in enumerate(("x", "y", "z", "phi", "theta", "psi")):
        for j, k in enumerate(("kp", "kv", "ki")):
            col = log[f"{k}_{axis}"]
            assert col.min() >= 0 and col.max() <= airframe.fuzzy.output_max[i, j] + 1e-9


# -- re-integration with an independent model (Euler angles, Eq. 1-6, scipy) -----------------

def _euler_model(airframe):
    """Right-hand side of Eq. (1)-(6) in Euler angles, written independently of the plant."""
    m, g = airframe.mass, airframe.gravity
    c_t, c_q = airframe.thrust_coefficient, airframe.torque_coefficient
    x_k, y_k = airframe.rotor_position[:, 0], airframe.rotor_position[:, 1]
    spin = airframe.rotor_spin
    inertia = airframe.inertia
    inertia_inv = np.linalg.inv(inertia)

    def rhs(t, y, w, dist):
        phi, th, psi = y[6:9]
        omega = y[9:12]
        u = w**2
        f_t = c_t * u.sum()
        tau = np.array([c_t * np.sum(-y_k * u), c_t * np.sum(x_k * u), c_q * np.sum(spin * u)])
        tau[0] -= dist
        cf, sf, ct, st, cp, sp = (math.cos(phi), math.sin(phi), math.cos(th), math.sin(th),
                                  math.cos(psi), math.sin(psi))
        r3 = np.array([cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct])  # Eq. (5) col 3
        e = np.array([[1, sf * st / ct, cf * st / ct], [0, cf, -sf], [0, sf / ct, cf / ct]])
        dv = -f_t * r3 / m + np.array([0, 0, g])
        domega = inertia_inv @ (tau - np.cross(omega, inertia @ omega))
        return np.concatenate([y[3:6], dv, e @ omega, domega])

    return rhs


@pytest.mark.parametrize("start", [4.0, 7.5, 8.95, 12.5, 18.3, 24.6])
def test_log_reintegrates(paper_flight, airframe, start):
    log = paper_flight.log
    rhs = _euler_model(airframe)
    i0 = int(round(start * 1000))
    n = 100  # 0.1 s of 1 kHz rows
    state_cols = ["x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "p", "q", "r"]
    idx = [log.columns.index(c) for c in state_cols]
    w_idx = [log.columns.index(f"w{k}") for k in range(1, 9)]
    y = log.data[i0, idx].copy()
    for i in range(i0, i0 + n):
        t0, t1 = log["t"][i], log["t"][i + 1]
        sol = solve_ivp(rhs, (t0, t1), y, method="DOP853", rtol=1e-11, atol=1e-12,
                        args=(log.data[i, w_idx], log["dist_phi"][i]))
        y = sol.y[:, -1]
    logged = log.data[i0 + n, idx]
    np.testing.assert_allclose(y[0:3], logged[0:3], atol=1e-4)
    np.testing.assert_allclose(y[6:9], logged[6:9], atol=1e-3)


def test_step_references_overshoot(airframe, paper_flight):
    """Step references overshoot in x many times more than the smooth (quintic) ones (SPEC §6;
    ours: about 30 % against 2.5 %; SPEC's independent model measured about 70 %)."""
    sc = load_scenario()
    sc = sc.with_options(profile="step", duration=12.0,
                         disturbance=type(sc.disturbance)(placement="off"))
    step = fly(airframe, sc, FlightConfig()).log
    smooth = paper_flight.log

    def overshoot(log):
        window = (log["t"] >= 6.0) & (log["t"] < 12.0)
        return log["x"][window].max() - 1.0

    assert overshoot(step) > 0.2
    assert overshoot(smooth) < 0.05
