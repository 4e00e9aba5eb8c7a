"""The rotor-failure detector against a plant its model does not match
(octo_sitl/control/failure_detector.py, sim/loop.py vehicle_step).

Mass (BIAS_TAU_S): a campaign's mass spread (+-10 %) or cargo. A heavier vehicle hovers with a
thrust residual of (m_actual - m) g d, 0.8 of one rotor's effect at +10 %; before the
detector learnt that bias, any torque transient along a rotor's direction on such a vehicle
named that rotor (a good one: the cascade then reallocated around it and landed), and on a
lighter one a real loss was named late or not at all.

Transport delay (FlightConfig.extra_delay_steps): the detector compared the measured motion
with the command just issued, which reaches the rotors n steps later, so any fast change of
command looked, for n steps, like the rotors that were to change not doing it. It now reads
the command applied over the last step, as its model has the motor lag.

Flights through the campaign runner (`fly_one`, the in-process loop), real kernels."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from octo_sitl.campaign.runner import fly_one
from octo_sitl.campaign.spec import CampaignSpec
from octo_sitl.control import failure_detector as fd
from octo_sitl.control.airframe_tables import load_airframe
from octo_sitl.tune.config import parse_tune, with_inputs
from octo_sitl.tune.study import false_detection, resolve_base, trial_spec
from octo_sitl.vehicle.geometry import effectiveness


def factors(xy: tuple, z: tuple, roll: tuple, pitch: tuple, yaw: tuple) -> dict[str, float]:
    """A tuned set's (kp, kv, ki) multipliers of the paper's sets per axis, x and y alike."""
    axes = {"x": xy, "y": xy, "z": z, "roll": roll, "pitch": pitch, "yaw": yaw}
    return {f"{a}.{g}": v for a, kvi in axes.items() for g, v in zip(("kp", "kv", "ki"), kvi,
                                                                        strict=True)}


# A 250 Hz set the tuner found (tools/tune_250hz.py --integral ratio-uniform --cap-bandwidth
# --verify-grid 5 --inertia-corners, seed 0, trial 1316): within 0.75 cm on its study, verify
# and grid flights, but at inertia 0.8 and mass 1.04-1.10 the detector named rotor 4 or 8 on
# all 9 flights of a probe, and 3 of them ended 22.6-22.8 cm off, reallocated and landed.
TRIAL_1316 = factors(xy=(1.1395, 0.65102, 45.245), z=(1.3772, 1.2677, 1830.8),
                     roll=(0.07388, 0.053534, 59.264), pitch=(0.078497, 0.056879, 62.968),
                     yaw=(0.087548, 0.021574, 70.369))
TUNE_250HZ = {"base_gain_set": "paper", "name": "tuned_250hz", "control_rate_hz": 250,
              "motor_lag_s": 0.02, "extra_delay_steps": 2,
              "attitude_rate_input": "filtered_setpoint_rate",
              "tune": {"scales": {"x": {"kp": [0.1, 10]}}}, "flights": {"per_trial": 1}}


# A 250 Hz set of a seed-1 study (the same tool and flags, --no-false-detections, trial 1102),
# refused there: on its 20 verify flights the old detector named a good rotor on 7 and 2
# crashed; with the mass bias learnt it still named one on 10.
TRIAL_1102 = factors(xy=(0.92254, 0.64298, 84.388), z=(0.44721, 0.99774, 2168.1),
                     roll=(0.010154, 0.0097209, 3.6168), pitch=(0.010789, 0.010328, 3.8428),
                     yaw=(0.012033, 0.0039175, 4.2945))


def tuned_flight(mult: dict, mass: float, inertia: float) -> dict:
    """The paper's scenario at 250 Hz with 20 ms motor lag and 2 steps of transport delay
    (tools/tune_250hz.py's design point) on gain set `mult`, plant mass and inertia scaled."""
    cfg = parse_tune(TUNE_250HZ, "test", Path("."))
    cfg = replace(cfg, spec=with_inputs(cfg.spec, mass_scale=mass, inertia_scale=inertia))
    return fly_one(trial_spec(cfg, resolve_base(cfg), mult).payload(), 0)


def rmse_cm(row: dict) -> float:
    return 100.0 * max(row["rmse_x"], row["rmse_y"], row["rmse_z"])


def assert_healthy_and_tracking(row: dict, cm: float) -> None:
    """A healthy flight: it completes, no rotor named, worst RMSE under `cm`."""
    assert row["outcome"] == "ok", row
    assert row["detected_rotor"] == 0 and not false_detection(row), row
    assert rmse_cm(row) < cm, rmse_cm(row)


@pytest.mark.parametrize("mass", [1.055, 1.0775])
def test_a_healthy_heavier_vehicle_with_a_tuned_250_hz_set_names_no_rotor(mass):
    """Mass 1.055 and 1.0775, inertia 0.8: before the bias, rotor 4 named, 22.75 and
    22.58 cm worst RMSE; now no rotor named and the set's own 0.74 cm."""
    assert_healthy_and_tracking(tuned_flight(TRIAL_1316, mass, 0.8), 1.0)


@pytest.mark.parametrize("mass,inertia", [(1.0797, 0.8416), (1.0366, 0.8968),
                                          (0.9757, 0.8936)])
def test_a_transport_delay_is_not_read_as_a_rotor_loss(mass, inertia):
    """Three points of trial 1102's verify flights, low inertia: reading the command 2 steps
    before it acted, the detector named rotor 3, 4 and 4 (crash at 15.6 cm, degraded at
    9.96 cm, crash at 5.65 cm); reading the command that acted, it names none and the set
    flies within 1.04 cm."""
    assert_healthy_and_tracking(tuned_flight(TRIAL_1102, mass, inertia), 1.5)


def paper_flight(**inputs) -> dict:
    """The paper's scenario (10 kHz fuzzy PIV, the 4 N m disturbance at 9 s) to 14 s."""
    doc = {"seed": 0, "scenario": "paper", "duration_s": 14.0, "inputs": inputs}
    return fly_one(CampaignSpec.from_doc(doc).payload(), 0)


@pytest.mark.parametrize("mass", [0.9, 1.0, 1.1])
def test_a_rotor_lost_is_named_as_fast_on_a_lighter_or_heavier_vehicle(mass):
    """Rotor 3 lost at 12 s: named within 27 ms at the nominal mass; before the bias 46 ms at
    mass 0.9 (the excess thrust hid the loss) and 24 ms at 1.1 (the hair trigger). Now
    within 30 ms at all three."""
    row = paper_flight(mass_scale=mass, failure_rotor=3, failure_time_s=12.0)
    assert row["outcome"] == "ok", row
    assert row["detected_rotor"] == 3, row
    assert 0.0 < row["detection_latency_s"] < 0.030, row["detection_latency_s"]


def test_a_partial_loss_on_a_lighter_vehicle_is_named():
    """Rotor 6 at 45 % of its effect from 13.1 s on a vehicle 6 % light (a default-campaign
    flight): before the bias not named at all; now named within 50 ms."""
    row = paper_flight(mass_scale=0.937, inertia_scale=1.155, failure_rotor=6,
                       failure_time_s=13.1, failure_mode="efficiency", failure_efficiency=0.45)
    assert row["outcome"] == "ok", row
    assert row["detected_rotor"] == 6, row
    assert 0.0 < row["detection_latency_s"] < 0.050, row["detection_latency_s"]


def test_cargo_picked_up_in_flight_names_no_rotor():
    """0.5 kg (28 % of the vehicle) picked up at 10 s, right after the disturbance: a thrust
    step with no torque part, learnt as a mass error, never a rotor."""
    row = paper_flight(payload_kg=0.5, payload_t_s=10.0)
    assert row["outcome"] == "ok", row
    assert row["detected_rotor"] == 0, row


def test_the_bias_is_learnt_kept_over_a_ground_touch_and_names_nothing():
    """The detector kernel alone, 1 kHz: a vehicle 10 % heavier than the model hovers level
    and still (its commands give 1.1 m g). The thrust residual's bias converges to
    -(0.1 m g) d within 3 % in 2 s, no rotor is named; 5 ms on the ground (the observer reset,
    no isolation) and the 60 ms of the fresh observer's rise leave the bias as it was, and it
    stays within 3 % after."""
    airframe = load_airframe()
    c_a = np.ascontiguousarray(effectiveness(airframe))
    dm = fd.DetectorModel.build(airframe, 0.0, 1000.0)
    ds, dt = dm.state(), 1e-3
    thrust = 1.1 * airframe.mass * airframe.gravity
    w = np.full(8, np.sqrt(thrust / c_a[0].sum()))
    meas = np.zeros(12)
    meas[2] = -1.0  # 1 m up, NED
    inertia = np.ascontiguousarray(airframe.inertia)
    for k in range(2000):
        assert fd.detect(k * dt, meas, w, dt, True, c_a, inertia, dm.params, ds) == 0
    expected = -(thrust - airframe.mass * airframe.gravity) * dm.params[fd.D_ARM]
    assert ds[fd.S_TBIAS] == pytest.approx(expected, rel=0.03), (ds[fd.S_TBIAS], expected)
    learnt = ds[fd.S_TBIAS]
    meas[2] = 0.0
    for k in range(2000, 2005):
        fd.detect(k * dt, meas, w, dt, False, c_a, inertia, dm.params, ds)
    meas[2] = -1.0
    for k in range(2005, 2060):  # the observer's rise after the reset: 3 / K = 60 ms
        assert fd.detect(k * dt, meas, w, dt, True, c_a, inertia, dm.params, ds) == 0
    assert ds[fd.S_TBIAS] == learnt
    for k in range(2060, 2500):
        assert fd.detect(k * dt, meas, w, dt, True, c_a, inertia, dm.params, ds) == 0
    assert ds[fd.S_TBIAS] == pytest.approx(expected, rel=0.03)
    assert fd.named_rotors(ds) == []
