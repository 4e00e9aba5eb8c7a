"""The local engine's batch path (campaign/runner.py `fly_batch`, sim/batch.py): flights
flown together in the swarm kernel with the vehicle contacts off give rows identical to the
same flights flown one by one (`fly_one`, i.e. `loop.fly`), with every SPEC feature that
varies per flight (mass, inertia, motor lag, rotor faults, reallocation, payload, wind and
gusts with their own seeds, disturbance); flights that cannot share a batch (constant wind
and Dryden gusts) fly in separate groups. Flown at 250 Hz with 20 ms motor lag (the
px4_250hz gain set) for 3 s: cheap, and the same kernel as at 10 kHz."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from octo_sitl.campaign.campaign import run_campaign
from octo_sitl.campaign.results import read_results
from octo_sitl.campaign.runner import fly_batch, fly_one
from octo_sitl.campaign.spec import CampaignSpec
from octo_sitl.errors import ConfigError

SPEC = {
    "seed": 5,
    "duration_s": 3.0,
    "inputs": {
        "control_rate_hz": 250,
        "motor_lag_s": {"uniform": [0.015, 0.025]},
        "mass_scale": {"uniform": [0.9, 1.1]},
        "inertia_scale": {"uniform": [0.9, 1.1]},
        "disturbance_amplitude_N_m": {"normal": [1.0, 0.5]},
        "disturbance_time_s": 1.5,
        "failure_rotor": {"choice": [0, 3]},
        "failure_time_s": {"uniform": [1.0, 2.0]},
        "reallocation": {"choice": [True, False]},
        "payload_kg": {"choice": [0.0, 0.3]},
        "payload_t_s": 1.0,
        "gust_intensity": {"choice": ["none", "moderate"]},
        "wind_speed_m_s": {"choice": [0.0, 2.0]},
    },
}
FLIGHTS = 6


def _same(a: dict, b: dict) -> bool:
    """Equal rows (NaN equal to NaN) but for the wall time."""
    if a.keys() != b.keys():
        return False
    for k in a:
        if k == "wall_s":
            continue
        x, y = a[k], b[k]
        if isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
            continue
        if x != y:
            return False
    return True


def test_batch_rows_are_the_one_by_one_rows():
    """Six flights drawn across every per-flight feature, in one call: each row equals its
    fly_one row exactly (the same floats), in the order asked; the batch covers both wind
    kinds (two groups) and flights with and without a rotor failure and a payload."""
    payload = CampaignSpec.from_doc(SPEC).with_files(Path.cwd()).payload()
    flights = list(range(FLIGHTS))
    alone = [fly_one(payload, f) for f in flights]
    together = fly_batch(payload, flights)
    assert [r["flight"] for r in together] == flights
    assert {r["gust_intensity"] for r in alone} == {"none", "moderate"}
    assert {r["failure_rotor"] for r in alone} == {0, 3}
    assert {r["payload_kg"] for r in alone} == {0.0, 0.3}
    assert all(r["outcome"] != "error" for r in alone), [r["error"] for r in alone]
    for a, b in zip(alone, together, strict=True):
        assert _same(a, b), (a, b)
        assert b["wall_s"] > 0.0


def test_local_engine_batches_write_the_same_results(tmp_path):
    """`run_campaign(..., batch=3)` on two workers writes the results.csv rows of batch 1
    (wall_s aside); --batch with a cluster engine is a ConfigError before anything is
    written."""
    spec = CampaignSpec.from_doc(SPEC)
    one = tmp_path / "one"
    three = tmp_path / "three"
    run_campaign(spec, FLIGHTS, one, workers=2, plots=False, progress=False)
    run_campaign(spec, FLIGHTS, three, workers=2, batch=3, plots=False, progress=False)
    rows1 = {r["flight"]: r for r in read_results(one)}
    rows3 = {r["flight"]: r for r in read_results(three)}
    assert rows1.keys() == rows3.keys() and len(rows1) == FLIGHTS
    for f, r in rows1.items():
        assert {k: v for k, v in r.items() if k != "wall_s"} == \
            {k: v for k, v in rows3[f].items() if k != "wall_s"}
    with pytest.raises(ConfigError, match="--batch is for --engine local"):
        run_campaign(spec, 2, tmp_path / "dask", engine="dask", batch=2, plots=False,
                     progress=False)
    assert not (tmp_path / "dask").exists()


def test_kept_columns_are_the_full_logs_columns():
    """sim/batch.py `fly_batch(columns=...)`, the campaign's path (the kernel logs each 0.5 s
    chunk into one reused block, the kept columns copied out): every flight's kept log is
    bitwise the full log's columns over the same rows, with its events; one flight loses
    four rotors and crashes within a chunk (its log stops there, the others fly on)."""
    from dataclasses import replace

    import numpy as np

    from octo_sitl.campaign.runner import METRIC_COLUMNS, flight_setup
    from octo_sitl.physics.faults import RotorFault
    from octo_sitl.sim.batch import batch_key
    from octo_sitl.sim.batch import fly_batch as fly_together

    spec = CampaignSpec.from_doc(SPEC).with_files(Path.cwd())
    setups = [flight_setup(spec, {**spec.sample(f), "_flight": f}) for f in range(FLIGHTS)]
    group = [s for s in setups if batch_key(s) == batch_key(setups[0])]
    a, p, sc, cfg = group[0]
    lost = tuple(RotorFault(r, 1.1, "loss", 0.0) for r in (1, 2, 3, 4))
    group = [(a, p, sc, replace(cfg, rotor_faults=lost)), *group]
    assert len(group) >= 3
    full = fly_together(group)
    kept = fly_together(group, columns=METRIC_COLUMNS)
    assert full[0].crash_time is not None and len(full[0].log) < len(full[1].log)
    for f, k in zip(full, kept, strict=True):
        assert k.log.columns == METRIC_COLUMNS and len(k.log) == len(f.log)
        for c in METRIC_COLUMNS:
            assert np.array_equal(k.log[c], f.log[c], equal_nan=True), c
        assert (k.crash_time, k.flip_time, k.saturated_fraction, k.detections) == \
            (f.crash_time, f.flip_time, f.saturated_fraction, f.detections)
