"""`octo-sitl campaign`: SPEC validation before anything flies, results written per flight,
a rerun flies only what is missing, and the local, Ray and Dask engines give the same
per-flight results for the same SPEC and seed (Ray and Dask on a local two-worker cluster)."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from octo_sitl.campaign.campaign import run_campaign
from octo_sitl.campaign.results import RESULTS
from octo_sitl.campaign.runner import COLUMNS
from octo_sitl.campaign.spec import DEFAULT_SPEC, CampaignSpec, load_spec

SPEC = {
    "seed": 11,
    "duration_s": 3.0,
    "inputs": {
        "mass_scale": {"uniform": [0.9, 1.1]},
        "disturbance_amplitude_N_m": {"normal": [1.0, 0.5]},
        "disturbance_time_s": 1.5,
        "failure_rotor": {"choice": [0, 2, 7], "weights": [1, 1, 1]},
        "failure_time_s": {"uniform": [1.5, 2.5]},
        "gust_intensity": {"choice": ["none", "moderate"]},
        "wind_speed_m_s": {"uniform": [0.0, 4.0]},
    },
}


def _cli(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "octo_sitl.cli", "campaign", *args],
                          capture_output=True, text=True, timeout=timeout)


def _rows(out: Path) -> dict[int, dict[str, str]]:
    with open(out / RESULTS, newline="") as f:
        return {int(r["flight"]): {k: v for k, v in r.items() if k != "wall_s"}
                for r in csv.DictReader(f)}


def test_sampling_is_per_flight_and_seeded():
    spec = CampaignSpec.from_doc(SPEC)
    a = [spec.sample(i) for i in range(6)]
    assert spec.sample(4) == a[4]  # independent of what was drawn before
    assert len({x["mass_scale"] for x in a}) == 6
    assert all(0.9 <= x["mass_scale"] <= 1.1 and x["failure_rotor"] in (0, 2, 7) for x in a)
    other = CampaignSpec.from_doc({**SPEC, "seed": 12})
    assert other.sample(0)["mass_scale"] != a[0]["mass_scale"]
    # Changing one input's distribution leaves the others' draws alone.
    changed = CampaignSpec.from_doc({**SPEC, "inputs": {**SPEC["inputs"],
                                                        "wind_speed_m_s": 2.0}})
    assert changed.sample(3)["mass_scale"] == a[3]["mass_scale"]
    assert load_spec(None).document == DEFAULT_SPEC


@pytest.mark.parametrize("inputs,key", [
    ({"mass_scal": 1.0}, "inputs.mass_scal"),
    ({"failure_rotor": 9}, "inputs.failure_rotor"),
    ({"failure_rotor": {"choice": [1, 2, 12]}}, "inputs.failure_rotor"),
    ({"mass_scale": {"uniform": [1.2, 1.1]}}, "inputs.mass_scale"),
    ({"mass_scale": {"normal": [1.0, -0.1]}}, "inputs.mass_scale"),
    ({"mass_scale": {"normal": [0.2, 0.5]}}, "inputs.mass_scale"),  # draws a mass <= 0
    ({"controller": {"uniform": [0, 1]}}, "inputs.controller"),
    ({"motor_lag_s": {"beta": [1, 2]}}, "inputs.motor_lag_s"),
    ({"failure_rotor": {"choice": [1, 2], "weights": [1]}}, "inputs.failure_rotor"),
])
def test_bad_spec_is_one_line_naming_the_key_before_anything_flies(tmp_path, inputs, key):
    spec = tmp_path / "spec.yaml"
    spec.write_text(yaml.safe_dump({"seed": 1, "inputs": inputs}))
    out = tmp_path / "out"
    r = _cli(str(spec), "--flights", "50", "--out", str(out), timeout=120)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and key in lines[0], lines
    assert not out.exists()


def test_bad_top_level_key_and_broken_yaml(tmp_path):
    spec = tmp_path / "spec.yaml"
    spec.write_text("seed: 1\nflights: 3\n")
    r = _cli(str(spec), "--flights", "2", "--out", str(tmp_path / "o"), timeout=120)
    assert r.returncode == 2 and "'flights'" in r.stderr
    spec.write_text("seed: [1\n")
    r = _cli(str(spec), "--flights", "2", "--out", str(tmp_path / "o"), timeout=120)
    assert r.returncode == 2 and "not valid YAML" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


@pytest.fixture(scope="module")
def local_campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("campaign") / "local"
    run = run_campaign(CampaignSpec.from_doc(SPEC), 4, out, engine="local", workers=2)
    return out, run


def test_local_campaign_writes_results_summary_and_plots(local_campaign):
    out, run = local_campaign
    rows = _rows(out)
    assert sorted(rows) == [0, 1, 2, 3]
    with open(out / RESULTS, newline="") as f:
        assert tuple(next(csv.reader(f))) == COLUMNS
    for r in rows.values():
        assert r["outcome"] in ("ok", "degraded", "flip", "crash"), r["error"]
        assert float(r["sim_time_s"]) > 2.9 or r["outcome"] == "crash"
        for axis in "xyz":
            assert 0.0 <= float(r[f"rmse_{axis}"]) < 1.0
        if r["failure_rotor"] != "0" and float(r["failure_time_s"]) < 2.8:
            assert r["detected_rotor"] == r["failure_rotor"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["flights"] == 4 and summary["completed"] == 4 and summary["failed"] == 0
    assert summary["flights_per_s"] > 0 and sum(summary["outcomes"].values()) == 4
    assert run.plots and all(p.exists() and p.stat().st_size > 1000 for p in run.plots)


def test_rerun_flies_only_what_is_missing(local_campaign, tmp_path):
    out, _ = local_campaign
    before = _rows(out)
    # An interrupted campaign: flights 1 and 3 never finished, the last write was cut.
    resumed = tmp_path / "resumed"
    resumed.mkdir()
    (resumed / "campaign.json").write_text((out / "campaign.json").read_text())
    lines = (out / RESULTS).read_text().splitlines(keepends=True)
    keep = [lines[0]] + [ln for ln in lines[1:] if ln.split(",")[0] in ("0", "2")]
    (resumed / RESULTS).write_text("".join(keep) + "3,0.98,1,0,4")
    run = run_campaign(CampaignSpec.from_doc(SPEC), 5, resumed, engine="local", workers=2)
    assert run.flown == 3  # 1, 3 and the new 4
    after = _rows(resumed)
    assert sorted(after) == [0, 1, 2, 3, 4]
    for f in range(4):
        assert after[f] == before[f]


def test_other_spec_into_the_same_folder_is_refused(local_campaign):
    out, _ = local_campaign
    r = _cli("--flights", "2", "--out", str(out), timeout=120)  # the default SPEC
    assert r.returncode == 2 and "another SPEC" in r.stderr


@pytest.mark.parametrize("engine", ["ray", "dask"])
def test_ray_and_dask_give_the_local_results(local_campaign, tmp_path, engine):
    pytest.importorskip({"ray": "ray", "dask": "distributed"}[engine])
    out, _ = local_campaign
    other = tmp_path / engine
    run = run_campaign(CampaignSpec.from_doc(SPEC), 4, other, engine=engine, workers=2)
    assert run.summary["completed"] == 4
    assert _rows(other) == _rows(out)


# -- checked before anything flies, resume checks, summary, plots ------------------------------


def _main(capsys, *args: str) -> tuple[int, str]:
    from octo_sitl.cli import main

    code = main(["campaign", *args])
    return code, capsys.readouterr().err


@pytest.mark.parametrize("doc,key", [
    ({"duration_s": 1.0, "inputs": {"gain_set": "no_such_set"}}, "inputs.gain_set"),
    ({"duration_s": 1.0, "inputs": {"gain_set": {"choice": ["paper", "nope"]}}},
     "inputs.gain_set"),
    ({"scenario": "missing.yaml"}, "missing.yaml"),
    ({"duration_s": 1.0e9}, "duration_s"),
    ({"duration_s": 1.0, "inputs": {"control_rate_hz": 1500}}, "control rate"),
])
def test_what_every_flight_would_fail_on_is_refused_before_anything_flies(tmp_path, capsys,
                                                                         doc, key):
    spec = tmp_path / "spec.yaml"
    spec.write_text(yaml.safe_dump({"seed": 1, **doc}))
    out = tmp_path / "out"
    code, err = _main(capsys, str(spec), "--flights", "5", "--out", str(out))
    assert code == 2 and key in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()


@pytest.mark.parametrize("content,what", [(b"", "empty"), (b"\n# nothing\n", "empty"),
                                          (b"\x89PNG\r\n\x1a\n\x00\x00", "not a text file"),
                                          (b"seed: \xff\xfe", "not UTF-8")])
def test_empty_or_binary_spec_is_one_line(tmp_path, capsys, content, what):
    spec = tmp_path / "spec.yaml"
    spec.write_bytes(content)
    code, err = _main(capsys, str(spec), "--flights", "2", "--out", str(tmp_path / "o"))
    assert code == 2 and what in err and len(err.strip().splitlines()) == 1, err


SHORT = {"name": "short", "duration_s": 1.0, "changes": [{"t_s": 0.0, "z": -0.5}]}


def test_scenario_relative_to_the_spec_and_resume_checks_its_content(tmp_path, capsys,
                                                                    monkeypatch):
    (tmp_path / "sc").mkdir()
    scenario = tmp_path / "sc" / "short.yaml"
    scenario.write_text(yaml.safe_dump(SHORT))
    spec = tmp_path / "spec.yaml"
    spec.write_text(yaml.safe_dump({"seed": 2, "scenario": "sc/short.yaml", "inputs": {
        "control_rate_hz": 1000, "mass_scale": {"uniform": [0.9, 1.1]},
        "gust_intensity": {"choice": ["none", "light"]},
        "failure_rotor": {"choice": [0, 3, 1]}}}))
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    out = tmp_path / "out"
    args = (str(spec), "--flights", "4", "--workers", "2", "--out", str(out))
    code, err = _main(capsys, *args)
    assert code == 0, err
    rows = _rows(out)
    assert sorted(rows) == [0, 1, 2, 3]
    assert all(float(r["sim_time_s"]) <= 1.0 + 1e-9 for r in rows.values())
    summary = json.loads((out / "summary.json").read_text())
    assert summary["flown"] == 4 and len(summary["runs"]) == 1
    assert summary["runs"][0]["engine"] == "local" and summary["runs"][0]["workers"] == 2
    # The categorical inputs get their plots (bars), the rotor "none" before rotors 1, 3.
    from octo_sitl.campaign.plots import _category_order, _label

    assert (out / "crash_rate_vs_failure_rotor.png").exists()
    assert (out / "crash_rate_vs_gust_intensity.png").exists()
    assert [_label("failure_rotor", v) for v in _category_order(
        "failure_rotor", ["3", "0", "1", "3"])] == ["none", "rotor 1", "rotor 3"]
    # A rerun that flies nothing leaves summary.json as it was.
    text = (out / "summary.json").read_text()
    code, err = _main(capsys, *args)
    assert code == 0, err
    assert (out / "summary.json").read_text() == text
    # More flights: a second run; the summary covers both.
    code, err = _main(capsys, str(spec), "--flights", "5", "--workers", "2", "--out",
                      str(out), "--no-plots")
    assert code == 0, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["flown"] == 5 and len(summary["runs"]) == 2
    assert summary["wall_s"] == pytest.approx(sum(r["wall_s"] for r in summary["runs"]))
    # The scenario file edited: the folder is refused (it would mix two scenarios).
    scenario.write_text(yaml.safe_dump({**SHORT, "changes": [{"t_s": 0.0, "z": -0.7}]}))
    code, err = _main(capsys, *args)
    assert code == 2 and "another scenario file content" in err, err


WALL = {"positioning": "gps", "floor": {"height_m": 0.0},
        "walls": [{"name": "ahead", "centre_m": [1.5, 0.0, -1.5], "size_m": [0.2, 6.0, 3.0]}]}
DASH = {"name": "dash", "duration_s": 3.0,
        "changes": [{"t_s": 0.0, "z": -1.0}, {"t_s": 0.5, "x": 4.0}]}


def test_spec_world_flies_in_it_and_a_wall_hit_is_a_crash(tmp_path, capsys):
    """`world:` in the SPEC (a file relative to the SPEC, or a built-in name): every flight
    flies in it (FlightConfig.world, as `fly --world`). A dash north into a wall 1.5 m ahead
    is a crash row (the hull's collision above its crash speed, `world_contacts` >= 1); the
    same SPEC outdoors flies past the wall's place without a contact. Before anything flies:
    a world file that cannot be read, or a start pose inside the geometry, is one line naming
    the world, exit 2, and no folder."""
    (tmp_path / "w").mkdir()
    (tmp_path / "w" / "wall.yaml").write_text(yaml.safe_dump(WALL))
    (tmp_path / "dash.yaml").write_text(yaml.safe_dump(DASH))
    inside = {**WALL, "walls": [{**WALL["walls"][0], "centre_m": [0.0, 0.0, -1.5]}]}
    (tmp_path / "w" / "inside.yaml").write_text(yaml.safe_dump(inside))
    spec = tmp_path / "spec.yaml"
    doc = {"seed": 3, "scenario": "dash.yaml", "world": "w/wall.yaml",
           "inputs": {"mass_scale": {"uniform": [0.95, 1.05]}}}
    spec.write_text(yaml.safe_dump(doc))
    out = tmp_path / "out"
    code, err = _main(capsys, str(spec), "--flights", "2", "--out", str(out), "--no-plots")
    assert code == 0, err
    rows = _rows(out)
    assert [r["outcome"] for r in rows.values()] == ["crash", "crash"], rows
    assert all(int(r["world_contacts"]) >= 1 and float(r["crash_time_s"]) < 3.0
               for r in rows.values())
    assert json.loads((out / "campaign.json").read_text())["spec"]["world"] == "w/wall.yaml"
    outdoor = tmp_path / "outdoor.yaml"
    outdoor.write_text(yaml.safe_dump({k: v for k, v in doc.items() if k != "world"}))
    code, err = _main(capsys, str(outdoor), "--flights", "1", "--out", str(tmp_path / "o2"),
                      "--no-plots")
    assert code == 0, err
    row = _rows(tmp_path / "o2")[0]
    assert row["outcome"] != "crash" and int(row["world_contacts"]) == 0, row
    for bad, needle in (({**doc, "world": "w/none.yaml"}, "none.yaml"),
                        ({**doc, "world": "w/inside.yaml"}, "world:"),
                        ({**doc, "world": 7}, "world must be")):
        spec.write_text(yaml.safe_dump(bad))
        code, err = _main(capsys, str(spec), "--flights", "2", "--out", str(tmp_path / "x"))
        assert code == 2 and needle in err and len(err.strip().splitlines()) == 1, err
        assert not (tmp_path / "x").exists()
