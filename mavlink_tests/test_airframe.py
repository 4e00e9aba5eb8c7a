"""Airframe YAML validation: every error names the file and the key."""

from __future__ import annotations

import copy

import pytest
import yaml

from octo_sitl.control.airframe_tables import load_airframe
from octo_sitl.errors import ConfigError
from octo_sitl.vehicle.airframe import DEFAULT_AIRFRAME

BASE = yaml.safe_load(DEFAULT_AIRFRAME.read_text())


def _write(tmp_path, doc) -> str:
    path = tmp_path / "bad.yaml"
    path.write_text(doc if isinstance(doc, str) else yaml.safe_dump(doc))
    return str(path)


def _edit(fn):
    doc = copy.deepcopy(BASE)
    fn(doc)
    return doc


def test_shipped_airframe_loads():
    af = load_airframe()
    assert af.mass == 1.772 and af.inertia[0, 2] == 8.8301e-7
    assert af.rotor_spin.tolist() == [1, 1, -1, -1, 1, 1, -1, -1]


@pytest.mark.parametrize("edit, key", [
    (lambda d: d["vehicle"].pop("mass_kg"), "vehicle.mass_kg"),
    (lambda d: d["vehicle"].update(mass_kg=0.0), "vehicle.mass_kg"),
    (lambda d: d["vehicle"].update(mass_kg=-1.0), "vehicle.mass_kg"),
    (lambda d: d["vehicle"].update(mass_kg="heavy"), "vehicle.mass_kg"),
    (lambda d: d["vehicle"].update(thrust_coefficient_N_s2=float("nan")),
     "vehicle.thrust_coefficient_N_s2"),
    (lambda d: d["vehicle"]["inertia_kg_m2"].update(Jxy=0.01), "vehicle.inertia_kg_m2"),
    (lambda d: d["vehicle"]["inertia_kg_m2"].update(Jzz=-0.0079), "vehicle.inertia_kg_m2"),
    (lambda d: d["vehicle"]["inertia_kg_m2"].pop("Jxz"), "vehicle.inertia_kg_m2.Jxz"),
    (lambda d: d["motors"].update(speed_min_rpm=40000), "motors.speed_min_rpm"),
    (lambda d: d["motors"].update(speed_min_rpm=34500), "motors.speed_min_rpm"),
    (lambda d: d["rotors"].pop(), "rotors"),
    (lambda d: d["rotors"][3].update(spin="sideways"), "rotors[3].spin"),
    (lambda d: d["rotors"][5].pop("angle_deg"), "rotors[5].angle_deg"),
    (lambda d: d["limits"].update(torque_N_m=[13, -13]), "limits.torque_N_m"),
    (lambda d: d["limits"].update(force_z_N=[1]), "limits.force_z_N"),
    (lambda d: d["limits"].update(tilt_max_deg=95), "limits.tilt_max_deg"),
    (lambda d: d["fixed_gains"]["yaw"].pop("kv"), "fixed_gains.yaw.kv"),
    (lambda d: d["fuzzy"]["systems"]["roll"]["kp"].update(SP=[162, 97.2, 162, 226.8]),
     "fuzzy.systems.roll.kp.SP"),
    (lambda d: d["fuzzy"]["systems"]["z"]["error"].update(BP=[3, 3.75, 5]),
     "fuzzy.systems.z.error.BP"),
    (lambda d: d["fuzzy"]["systems"].pop("yaw"), "yaw"),
])
def test_invalid_airframe_names_key_and_file(tmp_path, edit, key):
    path = _write(tmp_path, _edit(edit))
    with pytest.raises(ConfigError) as err:
        load_airframe(path)
    msg = str(err.value)
    assert path in msg and key in msg, msg
    assert "\n" not in msg


@pytest.mark.parametrize("text, what", [
    ("vehicle: [unclosed", "not valid YAML"),
    ("- just\n- a list\n", "mapping"),
    ("", "mapping"),
])
def test_broken_yaml(tmp_path, text, what):
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError, match=what) as err:
        load_airframe(path)
    assert path in str(err.value)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read airframe"):
        load_airframe(tmp_path / "nope.yaml")
