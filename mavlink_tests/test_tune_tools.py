"""The issue-16 benchmarks' robustness options, on tiny runs: tools/tune_paper10k.py's
`--screen M --hardest K` (every trial also flies the screening flights hardest for the
paper's sets, judged against the paper's worst on the screen) and tools/tune_250hz.py's
`--verify N` (a set meeting the target on its tuning flights must meet it on N more).

What is asserted: the screen is the paper's sets on M flights of seed 14, kept in
DIR/screen.json; the hardest flight is the screen's largest RMSE, and trial 0 (the paper's
sets) re-flies it to the same RMSE, so its hard-flight term is 0 and its value is exactly 1;
`--hardest` without `--screen` is one error line, exit 2. `verify` fails the paper's sets at
250 Hz with 20 ms lag and 2 steps of delay (they saturate) and names the figures.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

TOOLS = Path(__file__).resolve().parents[1] / "tools"


def _run(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(TOOLS / "tune_paper10k.py"), *args], cwd=cwd,
                          capture_output=True, text=True, timeout=600)


def test_hardest_screen_flight_is_reflown_by_trial_0_and_scores_the_paper_1(tmp_path):
    sys.path.insert(0, str(TOOLS))
    from tune_paper10k import hardest

    from octo_sitl.tune.study import flight_value

    out = tmp_path / "p10k"
    p = _run("--trials", "1", "--per-trial", "1", "--screen", "2", "--hardest", "1",
             "--flights", "1", "--workers", "1", "--out", str(out), cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    screen = json.loads((out / "screen.json").read_text())
    assert [r["flight"] for r in screen] == [0, 1]
    worst = max(flight_value(r, "rmse") for r in screen)
    top = hardest(screen, 1)
    assert flight_value(next(r for r in screen if r["flight"] == top[0]), "rmse") == worst
    assert f"worst RMSE {worst * 100:.3f} cm; hardest {top}" in p.stdout
    m = re.search(r"^trial 0: ([0-9.]+) .*hard ([0-9.]+)\)", p.stdout, re.M)
    assert m, p.stdout
    assert m.group(1) == "1.000"  # the paper's sets: no excess over themselves
    assert m.group(2) == f"{worst * 100:.2f}"  # the same flight, the same set, the same RMSE
    assert (out / "judge.json").exists()


def test_hardest_without_screen_is_an_error_exit_2_nothing_written(tmp_path, monkeypatch,
                                                                    capsys):
    sys.path.insert(0, str(TOOLS))
    import tune_paper10k

    monkeypatch.setattr(sys, "argv", ["tune_paper10k.py", "--hardest", "2", "--out",
                                      str(tmp_path / "x")])
    with pytest.raises(SystemExit) as e:
        tune_paper10k.main()
    assert e.value.code == 2
    assert "--hardest K needs --screen M" in capsys.readouterr().err.strip().splitlines()[-1]
    assert not (tmp_path / "x").exists()


def test_verify_fails_the_paper_sets_at_250hz_and_names_the_figures():
    sys.path.insert(0, str(TOOLS))
    import tune_250hz as t

    from octo_sitl.campaign.pool import LocalPool
    from octo_sitl.tune.config import parse_tune
    from octo_sitl.tune.study import multipliers, resolve_base, start_params

    cfg = parse_tune(t.tune_doc(2, 0, integral="ratio", max_bandwidth=t.delay_bandwidth()),
                     "test", Path("."))
    base = resolve_base(cfg)
    pool = LocalPool(1)
    try:
        ok, text = t.verify(pool, cfg, base, multipliers(cfg, base, start_params(cfg, base)), 1)
    finally:
        pool.close()
    assert not ok
    num = r"([0-9.]+(?:e[+-][0-9]+)?)"  # %.3g: 0.854, 4.96e+03
    m = re.fullmatch(rf"verify on 1 flights \(seed 3\): worst RMSE {num} cm, saturated "
                     rf"{num} %, ([01]) crashed, ([01]) false detections", text)
    assert m, text
    # the paper's sets at this design point: far off the 1 cm / 1 % target, or crashed
    assert float(m.group(1)) > 1.0 or float(m.group(2)) > 1.0 or m.group(3) == "1"


def test_verify_grid_spans_the_spread_and_strict_refuses_a_false_detection():
    """--verify-grid K: K x K (mass, inertia) points over the spread, corners included; the
    paper's sets fail it at 250 Hz; --no-false-detections' flight_ok refuses a flight that
    tracks within the target but named a rotor that did not fail."""
    sys.path.insert(0, str(TOOLS))
    import tune_250hz as t

    from octo_sitl.campaign.pool import LocalPool
    from octo_sitl.tune.config import parse_tune
    from octo_sitl.tune.study import multipliers, resolve_base, start_params

    points = t.grid(3)
    assert len(points) == 9 and (0.9, 0.8) in points and (1.1, 1.2) in points
    assert (1.0, 1.0) in [(round(m, 9), round(j, 9)) for m, j in points]
    cfg = parse_tune(t.tune_doc(2, 0, integral="ratio-uniform",
                                max_bandwidth=t.delay_bandwidth()), "test", Path("."))
    base = resolve_base(cfg)
    pool = LocalPool(1)
    try:
        ok, text = t.verify_grid(pool, cfg, base, multipliers(cfg, base, start_params(cfg, base)),
                                 2, strict=True)
    finally:
        pool.close()
    assert not ok and text.startswith("verify on the 2 x 2 mass x inertia grid: worst RMSE")
    row = {"outcome": "ok", "rmse_x": 0.005, "rmse_y": 0.004, "rmse_z": 0.002,
           "saturated_fraction": 0.0, "failure_rotor": 0, "detected_rotor": 0}
    assert t.flight_ok(row, strict=True)
    named = {**row, "detected_rotor": 4}
    assert t.flight_ok(named, strict=False) and not t.flight_ok(named, strict=True)


def test_each_flight_set_draws_with_its_own_seed_in_the_workers():
    """The workers rebuild a SPEC from its payload (its document): the screen (14), the
    judge (0), the tuning (11), corner (13) and rotor-loss (12) flights of tune_paper10k and
    tune_250hz's judge (0) and --verify (3) flights must carry their seed there, not the
    tuning flights' (a seed set on the dataclass alone flew the tuning flights' draws)."""
    sys.path.insert(0, str(TOOLS))
    from dataclasses import replace

    import tune_250hz
    import tune_paper10k as t

    from octo_sitl.campaign.spec import CampaignSpec
    from octo_sitl.tune.config import parse_tune
    from octo_sitl.tune.study import resolve_base, trial_spec

    def seed(spec) -> int:
        return CampaignSpec.from_payload(spec.payload()).seed

    cfg = parse_tune(t.tune_doc(2), "test", Path("."))
    base = resolve_base(cfg)
    for s in (0, 11, t.SCREEN_SEED):
        assert seed(t.spec_for(cfg, base, {}, s)) == s
    trial = t.spec_for(cfg, base, {}, 11)
    assert seed(t.corner_spec(trial)) == 13 and seed(t.rotor_loss_spec(trial)) == 12
    assert t.corner_spec(trial).overrides == trial.overrides  # still the trial's gain set
    c250 = parse_tune(tune_250hz.tune_doc(2, 0), "test", Path("."))
    b250 = resolve_base(c250)
    for s in (0, tune_250hz.VERIFY_SEED):
        c = replace(c250, spec=replace(c250.spec, seed=s))
        assert seed(trial_spec(c, b250, {})) == s


def test_late_flights_and_inertia_corners_reach_the_workers():
    """tune_paper10k's --late flights (seed 15: 5-6 N m at 15-19 s, lag 3-4 ms, flight 69's
    character) and tune_250hz's --inertia-corners (the study's flights at inertia 1.2 and
    0.8) as a worker draws them; the 250 Hz verify and judge flights keep the whole spread
    (seed 0's flights 3 and 11 at 0.813 and 0.815, the two a set tuned without the corner
    failed)."""
    sys.path.insert(0, str(TOOLS))
    import tune_250hz
    import tune_paper10k as t

    from octo_sitl.campaign.spec import CampaignSpec
    from octo_sitl.tune.config import parse_tune
    from octo_sitl.tune.study import resolve_base, trial_spec

    def worker(spec) -> CampaignSpec:
        return CampaignSpec.from_payload(spec.payload())

    cfg = parse_tune(t.tune_doc(2), "test", Path("."))
    base = resolve_base(cfg)
    trial = t.spec_for(cfg, base, {"x.kp": 1.5}, 11)
    late = worker(t.late_spec(trial))
    assert late.seed == t.LATE_SEED == 15
    assert t.late_spec(trial).overrides == trial.overrides  # still the trial's gain set
    for f in range(5):
        d = late.sample(f)
        assert 5.0 <= d["disturbance_amplitude_N_m"] <= 6.0
        assert 15.0 <= d["disturbance_time_s"] <= 19.0
        assert 0.003 <= d["motor_lag_s"] <= 0.004
    c = parse_tune(tune_250hz.tune_doc(2, 0, integral="ratio", inertia_corners=True), "test",
                   Path("."))
    b = resolve_base(c)
    study = worker(trial_spec(c, b, {}))
    assert [study.sample(f)["inertia_scale"] for f in range(2)] == [1.2, 0.8]
    judge = worker(tune_250hz.spread(c.spec, 0))
    assert judge.seed == 0
    assert [round(judge.sample(f)["inertia_scale"], 3) for f in (3, 11)] == [0.813, 0.815]


def test_box_bounds_and_box_without_warm_is_an_error_exit_2(tmp_path, monkeypatch, capsys):
    sys.path.insert(0, str(TOOLS))
    import tune_paper10k

    from octo_sitl.tune.config import Bound

    b = Bound("y", "kp", 0.4, 2.5)
    assert tune_paper10k.bounds(b, {"y.kp": 2.4}, 1.2) == pytest.approx((2.0, 2.88))
    assert tune_paper10k.bounds(b, {"y.kp": 2.4}, None) == (0.4, 2.5)
    monkeypatch.setattr(sys, "argv", ["tune_paper10k.py", "--box", "1.3", "--out",
                                      str(tmp_path / "x")])
    with pytest.raises(SystemExit) as e:
        tune_paper10k.main()
    assert e.value.code == 2
    assert "--box F needs --warm JSON" in capsys.readouterr().err.strip().splitlines()[-1]
    assert not (tmp_path / "x").exists()


def test_shipped_paper10k_tuned_flies_flight_69_within_the_paper_sets():
    """airframe/octo_mini.yaml's paper10k_tuned (tools/tune_paper10k.py --box 1.3 --late 4,
    docs/tuning.md) on seed-0 flight 69 of the default SPEC (5.77 N m at 17 s, lag 3.45 ms),
    where the 60-trial set it was searched from flew 1.18 cm against the paper's 0.80: the
    named set, read from the airframe as `fly --gain-set` reads it, flies it within the
    paper's sets' RMSE there (judged 0.561 against 0.796 cm) and neither crashes."""
    import json as _json

    from octo_sitl.campaign.pool import LocalPool
    from octo_sitl.campaign.spec import DEFAULT_SPEC, CampaignSpec
    from octo_sitl.tune.study import flight_value

    rows: dict[str, dict] = {}
    pool = LocalPool(1)
    try:
        for name in ("paper10k_tuned", "paper"):
            doc = _json.loads(_json.dumps(DEFAULT_SPEC))
            doc["inputs"]["gain_set"] = {"choice": [name]}
            spec = CampaignSpec.from_doc(doc)
            pool.run(spec.payload(), [69], lambda r, n=name: rows.__setitem__(n, r))
    finally:
        pool.close()
    tuned, paper = rows["paper10k_tuned"], rows["paper"]
    assert tuned["outcome"] == "ok" and paper["outcome"] == "ok"
    assert flight_value(tuned, "rmse") < 0.8 * flight_value(paper, "rmse")
    assert flight_value(tuned, "rmse") == pytest.approx(0.00561, abs=5e-5)
