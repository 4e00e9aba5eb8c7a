"""The generated PX4 airframe files: fresh, and consistent with the plant (SPEC §10)."""

from __future__ import annotations

import copy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from px4_helpers import airframe

from octo_sitl.actuators import ActuatorMap
from octo_sitl.errors import ConfigError
from octo_sitl.physics.sensors import SensorConfig
from octo_sitl.px4 import airframe_files as gen
from octo_sitl.vehicle.geometry import effectiveness

REPO = Path(__file__).resolve().parents[1]
COMMITTED = REPO / "airframe" / "px4"


def sitl_params() -> dict[str, float]:
    af = airframe()
    return gen.parse_params(gen.airframe_files(af)[gen.Px4Ids.from_airframe(af).sitl_file])


def test_committed_files_are_up_to_date():
    files = gen.airframe_files(airframe())
    stale = gen.stale_files(files, COMMITTED)
    assert not stale, f"stale PX4 airframe files {stale}: run `octo-sitl airframe px4`"
    assert set(files) == {"init.d-posix/airframes/22800_none_octo_mini",
                          "init.d-posix/airframes/22800_none_octo_mini.post",
                          "init.d/airframes/8800_octo_mini"}


def test_stale_detection_follows_the_yaml():
    af = airframe()
    doc = copy.deepcopy(af.document)
    doc["vehicle"]["mass_kg"] = 2.0  # a heavier vehicle hovers higher: MPC_THR_HOVER changes
    from octo_sitl.control.airframe_tables import parse_airframe

    heavier = parse_airframe(doc, af.source)
    stale = gen.stale_files(gen.airframe_files(heavier), COMMITTED)
    assert "init.d-posix/airframes/22800_none_octo_mini" in stale
    assert "init.d/airframes/8800_octo_mini" in stale


def test_required_parameters():
    p = sitl_params()
    assert p["MAV_TYPE"] == 14 and p["CA_AIRFRAME"] == 0 and p["CA_ROTOR_COUNT"] == 8
    for n in range(8):
        assert p[f"PWM_MAIN_FUNC{n + 1}"] == 101 + n
    af = airframe()
    for n in range(8):
        assert p[f"CA_ROTOR{n}_CT"] == pytest.approx(
            af.thrust_coefficient * af.rotor_speed_max ** 2, rel=1e-5)  # N at full command
        assert np.sign(p[f"CA_ROTOR{n}_KM"]) == af.rotor_spin[n]  # + = CCW from above
        assert abs(p[f"CA_ROTOR{n}_KM"]) == pytest.approx(
            af.torque_coefficient / af.thrust_coefficient, rel=1e-5)
    text = (COMMITTED / "init.d-posix/airframes/22800_none_octo_mini").read_text()
    assert text.startswith("#!/bin/sh") and "@class Copter" in text
    assert ". ${R}etc/init.d/rc.mc_defaults" in text
    hw = gen.parse_params((COMMITTED / "init.d/airframes/8800_octo_mini").read_text())
    assert {k: v for k, v in hw.items()} == p


def test_px4_effectiveness_matches_c_a_row_by_row():
    """PX4's matrix from the file's CA_ parameters equals C_A up to a positive scale per row
    (SPEC §10): f_T <-> -F_z, tau_phi <-> M_x, tau_theta <-> M_y, tau_psi <-> M_z."""
    c_a = effectiveness(airframe())
    e = gen.px4_effectiveness(sitl_params())
    assert np.allclose(e[3:5], 0.0)  # no horizontal forces
    for ours, theirs in ((c_a[0], -e[5]), (c_a[1], e[0]), (c_a[2], e[1]), (c_a[3], e[2])):
        scale = np.dot(ours, theirs) / np.dot(theirs, theirs)
        assert scale > 0
        assert np.allclose(ours, scale * theirs, rtol=1e-4, atol=1e-6 * np.abs(ours).max())
        assert scale == pytest.approx(1.0 / airframe().rotor_speed_max ** 2, rel=1e-4)
    # and a sign error would be caught: flipping one KM breaks the yaw row
    bad = dict(sitl_params())
    bad["CA_ROTOR0_KM"] *= -1
    theirs = gen.px4_effectiveness(bad)[2]
    scale = np.dot(c_a[3], theirs) / np.dot(theirs, theirs)
    assert not np.allclose(c_a[3], scale * theirs, rtol=1e-3)


def test_thrust_curve_and_hover_match_the_actuator_map():
    af = airframe()
    amap = ActuatorMap.from_airframe(af)
    p = sitl_params()
    f, err = gen.thrust_model_factor(amap)
    assert p["THR_MDL_FAC"] == pytest.approx(f, abs=1e-4)
    assert err < 0.005  # PX4's quadratic model reproduces (omega_min + u delta)^2 closely
    # PX4 inverts its thrust model at the hover thrust: that must be the plant's hover command
    thr = p["MPC_THR_HOVER"]
    u = (-(1 - f) + np.sqrt((1 - f) ** 2 + 4 * f * thr)) / (2 * f)
    w = amap.speed(u)
    thrust = 8 * af.thrust_coefficient * w * w
    assert thrust == pytest.approx(af.hover_thrust, rel=1e-3)
    assert 0.1 <= thr <= 0.8
    # linear_thrust map: PX4's model is linear (THR_MDL_FAC ~ 0)
    lin = ActuatorMap("linear_thrust", amap.speed_min, amap.speed_max, amap.channels, 0.0)
    assert gen.thrust_model_factor(lin)[0] == pytest.approx(0.0, abs=1e-3)


def test_post_file_matches_ekf2_to_the_sensor_models():
    """GPS delay, barometer height reference, barometer noise in m, no ground-effect zone."""
    af = airframe()
    post = gen.airframe_files(af)["init.d-posix/airframes/22800_none_octo_mini.post"]
    cfg = SensorConfig.from_airframe(af)
    p = gen.parse_params(post)
    assert p["EKF2_GPS_DELAY"] == pytest.approx(cfg.gps_delay * 1000.0)
    assert p["EKF2_HGT_REF"] == 0 and p["EKF2_GND_EFF_DZ"] == 0
    assert p["EKF2_BARO_NOISE"] == pytest.approx(cfg.baro_noise / (1.16 * 9.81), rel=0.05)


def test_airframe_carries_gains_derived_from_the_vehicle():
    """MC_* and MPC_* come from octo_sitl/px4/tuning.py: the rate loops meet the design's
    sensitivity bound and stay stable with two extra steps of delay, on the geometry."""
    from octo_sitl.px4 import tuning
    af = airframe()
    p = gen.parse_params(gen.sitl_airframe(af))
    assert p == gen.parse_params(gen.hardware_airframe(af))
    loops = tuning.derive_axis_loops(af, gen.geometry_params(af))
    s, j = tuning.vehicle_axes(af, gen.geometry_params(af))
    for ax, name in enumerate(("ROLL", "PITCH", "YAW")):
        kp, ki, kd = (p[f"MC_{name}RATE_{k}"] for k in "PID")
        assert kp == pytest.approx(loops[ax].p, rel=5e-3)  # 3 significant digits
        for extra in (2, 0):
            ol, closed = tuning.rate_loop(kp, ki, kd, s[ax], j[ax], 0.02, 40.0, 30.0,
                                          extra_delay=extra)
            assert ol.closed_loop_stable(), (name, extra)
        assert tuning.margins(ol, 0.004)[3] < 1.65  # peak sensitivity (design: 1.6)
        att = tuning.attitude_open_loop(p[f"MC_{name}_P"], closed)
        assert att.closed_loop_stable()
    # PX4's defaults are the reason: on this small vehicle their roll loop is barely damped
    ol, _ = tuning.rate_loop(0.15, 0.2, 0.003, s[0], j[0], 0.02, 40.0, 30.0)
    assert tuning.margins(ol, 0.004)[3] > 3.0
    for k, (lo, hi) in tuning.MPC_BOUNDS.items():
        assert lo <= p[k] <= hi, k


def test_px4_section_validation():
    af = airframe()
    for section, msg in [
        ({"sitl_autostart": 4001}, "px4.sitl_autostart must be an integer in [22000, 22999]"),
        ({"hardware_autostart": 22800}, "px4.hardware_autostart"),
        ({"sitl_model": "none.octo"}, "px4.sitl_model"),
        ({"title": ""}, "px4.title"),
    ]:
        doc = dict(af.document)
        doc["px4"] = {**af.document["px4"], **section}
        bad = copy.copy(af)
        object.__setattr__(bad, "document", doc)
        with pytest.raises(ConfigError) as e:
            gen.airframe_files(bad)
        assert af.source in str(e.value) and msg in str(e.value)


def test_cli_writes_and_checks(tmp_path):
    run = [sys.executable, "-m", "octo_sitl.cli", "airframe", "px4", "--out", str(tmp_path)]
    r = subprocess.run(run, cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    written = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*")
                     if p.is_file())
    assert written == sorted(gen.airframe_files(airframe()))
    for rel in written:
        assert (tmp_path / rel).read_text() == (COMMITTED / rel).read_text()
        assert (tmp_path / rel).stat().st_mode & 0o111
    r = subprocess.run(run + ["--check"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "up to date" in r.stdout
    target = tmp_path / "init.d/airframes/8800_octo_mini"
    target.write_text(target.read_text().replace("MPC_THR_HOVER 0.", "MPC_THR_HOVER 0.9"))
    r = subprocess.run(run + ["--check"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "stale" in r.stdout and "8800_octo_mini" in r.stdout
