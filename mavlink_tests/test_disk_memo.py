"""The on-disk memo of slow start-up computations (octo_sitl/_disk_memo.py), as the PX4 gain
design uses it (octo_sitl/px4/tuning.py: derive_gains)."""

from __future__ import annotations

import json

from octo_sitl import _disk_memo
from octo_sitl.control.airframe_tables import load_airframe
from octo_sitl.control.px4_multicopter import PX4_DEFAULTS
from octo_sitl.px4 import tuning
from octo_sitl.px4.airframe_files import geometry_params


def _params(airframe):
    return {**PX4_DEFAULTS, **geometry_params(airframe)}


def test_gains_come_back_from_disk_equal_to_the_design(tmp_path, monkeypatch):
    af = load_airframe(None)
    params = _params(af)
    designed = tuning.derive_gains(af, params, memo=None)  # computed, nothing stored
    monkeypatch.setattr(tuning, "_GAINS", {})
    assert tuning.derive_gains(af, params, memo=tmp_path) == designed  # computed, stored
    table = json.loads((tmp_path / "px4_gains.json").read_text())
    assert list(table.values()) == [designed]
    # A later process (empty in-process memo) reads it back, exactly; the design is not run.
    monkeypatch.setattr(tuning, "_GAINS", {})
    monkeypatch.setattr(tuning, "_derive_gains", lambda *a: (_ for _ in ()).throw(
        AssertionError("designed again")))
    assert tuning.derive_gains(af, params, memo=tmp_path) == designed


def test_a_broken_or_unwritable_memo_is_no_memo(tmp_path, monkeypatch):
    af = load_airframe(None)
    params = _params(af)
    designed = tuning.derive_gains(af, params, memo=None)
    (tmp_path / "px4_gains.json").write_text("{not json")
    monkeypatch.setattr(tuning, "_GAINS", {})
    assert tuning.derive_gains(af, params, memo=tmp_path) == designed  # recomputed
    assert json.loads((tmp_path / "px4_gains.json").read_text())  # and rewritten whole
    blocked = tmp_path / "file"
    blocked.write_text("")
    monkeypatch.setattr(tuning, "_GAINS", {})
    assert tuning.derive_gains(af, params, memo=blocked / "sub") == designed  # cannot write
    assert _disk_memo.load(blocked / "sub", "px4_gains", "k") is None


def test_the_memo_directory_follows_the_source_version():
    d = _disk_memo.default_dir()
    assert d is not None and d.name.startswith("memo-") and d.parent.name == "octo-sitl"
