"""Rotor faults in the plant, the failure detector and the reconfigured allocation.

Figures (issue 9): one rotor lost at t = 12 s, each of the eight in turn, at the default
settings: the scenario completes, no crash, RMSE <= 5 cm per axis; two rotors lost (adjacent
and opposite pairs): the vehicle lands upright with touchdown < 1 m/s. The detector works from
the commanded rotor speeds and the measured body rates only, and names the failed rotor within
0.2 s. The baseline (`reallocation=False`) is flown beside each for comparison.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from octo_sitl.control import allocation as alloc
from octo_sitl.errors import ConfigError
from octo_sitl.physics import dynamics as dyn
from octo_sitl.physics.faults import RotorFault, parse_rotor_fault
from octo_sitl.physics.plant import PhysicsModel, Plant
from octo_sitl.report.fault_report import rmse, touchdown
from octo_sitl.scenario import load_scenario
from octo_sitl.sim.loop import FlightConfig, fly
from octo_sitl.vehicle.geometry import effectiveness

T_FAIL = 12.0


def _fly(airframe, specs, reallocation=True, duration=None):
    scenario = load_scenario()
    if duration is not None:
        scenario = scenario.with_options(duration=duration)
    cfg = FlightConfig(rotor_faults=tuple(parse_rotor_fault(s) for s in specs),
                       reallocation=reallocation)
    return fly(airframe, scenario, cfg)


def test_parse_rotor_failure_specs():
    assert parse_rotor_fault("3@12") == RotorFault(3, 12.0, "loss", 0.0)
    assert parse_rotor_fault("8@0.5:stuck") == RotorFault(8, 0.5, "stuck", 1.0)
    assert parse_rotor_fault("1@2:0.6") == RotorFault(1, 2.0, "efficiency", 0.6)
    for bad in ("0@1", "9@1", "3", "3@-1", "3@nan", "3@1:1.5", "3@1:jammed", "x@1"):
        with pytest.raises(ConfigError):
            parse_rotor_fault(bad)


def _hover_plant(airframe, faults):
    model = PhysicsModel.build(airframe, rotor_faults=faults)
    plant = Plant(airframe, model, physics_rate=1000.0)
    return plant, np.full(8, airframe.hover_rotor_speed)


def test_lost_rotor_gives_no_thrust_and_no_torque(airframe):
    plant, w = _hover_plant(airframe, (RotorFault(1, 0.0),))
    plant.s[dyn.POS + 2] = -1.0  # airborne
    plant.step(w, 0.01)
    c_a = effectiveness(airframe)
    u = np.full(8, airframe.hover_rotor_speed**2)
    u[0] = 0.0
    gamma = c_a @ u
    acc = plant.snapshot().specific_force
    assert acc[2] == pytest.approx(-gamma[0] / airframe.mass, rel=1e-3)
    # Angular acceleration (at near-zero rates) is J^-1 tau of the seven remaining rotors.
    omega_dot = plant.s[dyn.OMEGA:dyn.OMEGA + 3] / 0.01
    np.testing.assert_allclose(airframe.inertia @ omega_dot, gamma[1:], rtol=2e-2)
    assert plant.model.params[dyn.P_HEALTH] == 0.0


def test_efficiency_scales_thrust_and_stuck_rotor_holds_its_speed(airframe):
    plant, w = _hover_plant(airframe, (RotorFault(2, 0.0, "efficiency", 0.6),
                                       RotorFault(5, 0.05, "stuck", 1.0)))
    plant.s[dyn.POS + 2] = -1.0
    plant.step(w, 0.05)
    assert plant.model.params[dyn.P_HEALTH + 1] == 0.6
    w2 = w.copy()
    w2[4] = 0.5 * w[4]
    plant.step(w2, 0.05)  # rotor 5 commanded to half speed, stays at its speed at 0.05 s
    assert plant.s[dyn.ROTOR + 4] == pytest.approx(w[4])
    assert plant.rotor_command[4] == pytest.approx(0.5 * w[4])  # the command itself is kept
    plant.reset()  # the fault state is part of the model and starts over
    assert plant.model.params[dyn.P_HEALTH + 1] == 1.0
    assert plant.model.params[dyn.P_STUCK_W + 4] == -1.0


def test_a_removal_that_leaves_no_allocation_is_refused_and_the_allocation_kept(airframe):
    """Rotors 1, 2, 3 and 8 switched off leave C_on without rank 4 (one of the octorotor's
    ten singular sets of four): remove_rotor returned an inverse of a singular matrix
    (numba raised LinAlgError mid-flight: a tuned 250 Hz set's false detections named four
    rotors, and the flight became an error row). Now it refuses that rotor and keeps the
    allocation it had; a fourth rotor that leaves rank 4 (rotor 5) is still taken."""
    c_a = np.ascontiguousarray(effectiveness(airframe))
    pinv = np.zeros((8, 4))
    tail = np.zeros(11)
    for k in (0, 1, 2):
        assert alloc.remove_rotor(c_a, tail, pinv, k)
    kept_pinv, kept_tail = pinv.copy(), tail.copy()
    assert not alloc.remove_rotor(c_a, tail, pinv, 7)  # rotor 8: (1, 2, 3, 8) is singular
    np.testing.assert_array_equal(pinv, kept_pinv)
    np.testing.assert_array_equal(tail, kept_tail)
    assert np.linalg.matrix_rank(np.delete(c_a, [0, 1, 2, 7], axis=1)) < 4  # it is singular
    assert alloc.remove_rotor(c_a, tail, pinv, 4)  # rotor 5: (1, 2, 3, 5) keeps rank 4
    # its layout (P3, d, y) still gives the exact pseudo-inverse on rotors 4, 6, 7, 8
    gamma = np.array([airframe.mass * 9.81, 0.02, -0.01, 0.005])
    u = pinv[:, :3] @ gamma[:3] + pinv[:, 3] * (gamma[3] - tail[8:11] @ gamma[:3])
    keep = [3, 5, 6, 7]
    np.testing.assert_allclose(u[keep], np.linalg.pinv(c_a[:, keep]) @ gamma, rtol=1e-7)
    np.testing.assert_allclose(u[[0, 1, 2, 4]], 0.0, atol=1e-6 * float(np.abs(u).max()))


def test_reduced_allocation_is_exact_without_the_rotor_and_gives_up_yaw_first(airframe):
    c_a = np.ascontiguousarray(effectiveness(airframe))
    u_lo, u_hi = airframe.rotor_speed_min**2, airframe.rotor_speed_max**2
    pinv = np.zeros((8, 4))
    tail = np.zeros(11)
    alloc.remove_rotor(c_a, tail, pinv, 2)  # rotor 3 off
    gamma = np.array([airframe.mass * 9.81, 0.1, -0.05, 0.02])
    w = np.zeros(8)
    assert alloc.allocate_reduced(gamma, pinv, u_lo, u_hi, tail, w) == 0
    assert w[2] == pytest.approx(airframe.rotor_speed_min)
    u = w**2
    u[2] = 0.0
    np.testing.assert_allclose(c_a @ u, gamma, rtol=1e-9, atol=1e-9)
    # The Moore-Penrose inverse of the seven remaining columns.
    keep = [k for k in range(8) if k != 2]
    np.testing.assert_allclose(u[keep], np.linalg.pinv(c_a[:, keep]) @ gamma, rtol=1e-7)
    # A yaw command that saturates: roll, pitch and thrust are kept, yaw is cut.
    big = gamma.copy()
    big[3] = 1.0
    n_sat = alloc.allocate_reduced(big, pinv, u_lo, u_hi, tail, w)
    assert n_sat >= 1
    u = w**2
    u[2] = 0.0
    got = c_a @ u
    np.testing.assert_allclose(got[:3], big[:3], rtol=1e-6, atol=1e-6)
    assert 0.0 < got[3] < 1.0


def test_no_false_detection_in_the_default_flight(paper_flight):
    assert paper_flight.detections == ()
    assert np.all(paper_flight.log["health1"] == 1.0)
    assert np.all(paper_flight.log["detected_rotor"] == 0.0)


@pytest.fixture(scope="module")
def single_losses(airframe):
    return {(k, re): _fly(airframe, [f"{k}@{T_FAIL:g}"], re)
            for k in range(1, 9) for re in (True, False)}


@pytest.mark.parametrize("rotor", range(1, 9))
def test_one_rotor_lost_is_named_within_0_2_s_and_tracked_within_5_cm(single_losses, rotor):
    res = single_losses[(rotor, True)]
    assert res.crash_time is None and res.flip_time is None
    assert res.log["t"][-1] == pytest.approx(30.0 - 1e-3)
    assert len(res.detections) == 1
    named, t_named = res.detections[0]
    assert named == rotor and 0.0 < t_named - T_FAIL <= 0.2
    for axis, e in rmse(res.log).items():
        assert e <= 0.05, axis
    h = res.log[f"health{rotor}"]
    assert h[res.log["t"] < T_FAIL].min() == 1.0 and h[-1] == 0.0
    assert res.log["detected_rotor"][-1] == rotor
    # The baseline keeps the rotor in the allocation: it survives here too, but tracks worse.
    base = single_losses[(rotor, False)]
    assert base.detections[0][0] == rotor and base.crash_time is None
    assert len(base.detections) == 1  # what rotor k explains is not blamed on a neighbour
    assert rmse(base.log)["z"] > rmse(res.log)["z"]


@pytest.mark.parametrize("pair", [(1, 2), (2, 3), (1, 5), (3, 7)],
                         ids=["adjacent-same-spin", "adjacent", "opposite", "opposite-cw"])
def test_two_rotors_lost_land_upright_and_slowly(airframe, pair):
    specs = [f"{k}@{T_FAIL:g}" for k in pair]
    res = _fly(airframe, specs)
    assert res.crash_time is None and res.flip_time is None
    td = touchdown(res.log, T_FAIL)
    assert td is not None, "never landed"
    assert td.speed < 1.0 and td.tilt_deg < 10.0


def test_adjacent_same_spin_pair_crashes_without_reallocation(airframe):
    """The baseline: yaw cannot be balanced with rotors 1 and 2 (both CCW) gone; without
    reconfiguration the vehicle hits the ground."""
    res = _fly(airframe, ["1@12", "2@12"], reallocation=False, duration=14.0)
    assert res.crash_time is not None


def test_cli_records_faults_and_detections(tmp_path):
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "octo_sitl.cli", "fly", "--rotor-failure",
                        "4@6", "--duration", "8", "--no-figures", "--out", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    run = json.loads((out / "metrics.json").read_text())["run"]
    assert run["rotor_faults"] == [{"rotor": 4, "time_s": 6.0, "mode": "loss",
                                    "thrust_factor": 0.0}]
    det = run["detections"][0]
    assert det["rotor"] == 4 and 0 < det["latency_s"] <= 0.2 and run["reallocation"] is True
    header = (out / "log.csv").read_text().split("\n", 1)[0].split(",")
    assert header[-9:] == [f"health{k}" for k in range(1, 9)] + ["detected_rotor"]


@pytest.mark.parametrize("spec", ["9@12", "3@x", "3@1:2"])
def test_cli_bad_rotor_failure_is_one_line_exit_2(spec):
    r = subprocess.run([sys.executable, "-m", "octo_sitl.cli", "fly", "--rotor-failure", spec],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "rotor" in r.stderr


def test_external_roll_torque_is_not_a_rotor_failure(airframe):
    """The paper's disturbance placed in the body (1.5 N m, survivable) is a torque with no
    thrust change: the detector names no rotor."""
    from dataclasses import replace

    scenario = load_scenario()
    scenario = scenario.with_options(
        duration=12.0, disturbance=replace(scenario.disturbance, placement="body", amplitude=1.5))
    res = fly(airframe, scenario, FlightConfig())
    assert res.crash_time is None and res.detections == ()
