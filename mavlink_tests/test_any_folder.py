"""Every `octo-sitl` command works from any folder (issue 18): run as the user would, from a
fresh empty directory (`cwd=tmp_path`) with no airframe or scenario path, each finds the
package's data, resolves relative paths against that directory, writes its outputs under it,
and exits 0.

The first failure this covers: `octo-sitl px4` handed PX4 the relative default run folder
(runs/px4-<time>/rootfs) while starting it *in* that rootfs, so PX4 exited 255 with "Error
creating directory: runs/px4-<time>/rootfs (No such file or directory)" (PX4 v1.15
platforms/posix/src/px4/common/main.cpp: `-w` is the working directory it creates and enters).
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from real_px4 import px4_instance

from octo_sitl.cli import COMMANDS
from octo_sitl.log import LOG_COLUMNS

EXE = str(Path(sys.executable).parent / "octo-sitl")
REPO = Path(__file__).resolve().parents[1]


def run_in(cwd: Path, *args: str, timeout: float = 300.0) -> subprocess.CompletedProcess:
    """`octo-sitl ARGS` with `cwd` as the current directory."""
    return subprocess.run([EXE, *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, stdin=subprocess.DEVNULL)


def only_child(folder: Path, pattern: str) -> Path:
    found = sorted(folder.glob(pattern))
    assert len(found) == 1, (folder, pattern, found)
    return found[0]


def csv_rows(path: Path, first: str = "t") -> int:
    """Data rows of a CSV file whose first column is `first`."""
    with open(path) as f:
        header = f.readline().strip().split(",")
        assert header[0] == first, header[:5]
        return sum(1 for _ in f)


def free_ports(*kinds: int) -> list[int]:
    socks = [socket.socket(socket.AF_INET, k) for k in kinds]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


@contextlib.contextmanager
def started(cwd: Path, name: str, *args: str):
    """`octo-sitl ARGS` in the background (own process group, output in cwd/../name.out);
    SIGINT then SIGKILL to its group on exit."""
    out = open(cwd.parent / f"{cwd.name}-{name}.out", "wb")  # noqa: SIM115
    proc = subprocess.Popen([EXE, *args], cwd=cwd, stdin=subprocess.DEVNULL, stdout=out,
                            stderr=subprocess.STDOUT, start_new_session=True)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(20.0)
            except subprocess.TimeoutExpired:
                pass
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10.0)
        out.close()


@pytest.fixture
def empty(tmp_path: Path) -> Path:
    d = tmp_path / "user"
    d.mkdir()
    return d


def test_every_command_is_covered():
    """The tests below cover every command the CLI has."""
    assert {c.__name__.rsplit(".", 1)[1] for c in COMMANDS} == {
        "fly", "plant", "airframe", "px4", "autopilot", "companion", "stack", "campaign",
        "tune"}


def test_tune_from_an_empty_folder(empty):
    """A TUNE.yaml and --out relative to the user's folder; the study's SQLite file, best.json
    and the airframe copy land there."""
    import yaml

    doc = {"study": "here", "base_gain_set": "px4_250hz", "name": "tuned_here",
           "tune": {"scales": {"x": {"kp": [0.8, 1.25]}}},
           "flights": {"spec": {"seed": 1, "duration_s": 3.0,
                                "inputs": {"disturbance_placement": "off"}}, "per_trial": 1},
           "objective": {"metrics": ["rmse"], "aggregate": "worst"}}
    (empty / "tune.yaml").write_text(yaml.safe_dump(doc))
    res = run_in(empty, "tune", "tune.yaml", "--trials", "2", "--workers", "1",
                 "--out", "study")
    assert res.returncode == 0, res.stderr
    for name in ("study.db", "best.json", "airframe.yaml"):
        assert (empty / "study" / name).is_file(), name


def test_fly_from_an_empty_folder(empty):
    res = run_in(empty, "fly", "--duration", "1", "--no-figures")
    assert res.returncode == 0, res.stderr
    run = only_child(empty / "runs", "*")
    assert csv_rows(run / "log.csv") == 1000 and (run / "metrics.json").is_file()
    with open(run / "log.csv") as f:
        assert tuple(f.readline().strip().split(",")[: len(LOG_COLUMNS)]) == tuple(LOG_COLUMNS)
    assert str(run) in res.stdout


def test_fly_with_relative_paths(empty):
    """--airframe, --scenario and --out relative to the user's folder."""
    (empty / "my.yaml").write_text((REPO / "airframe" / "octo_mini.yaml").read_text())
    (empty / "sc.yaml").write_text("name: hop\nduration_s: 1.5\nchanges:\n"
                                   "  - {t_s: 0, z: -0.5}\n")
    res = run_in(empty, "fly", "--airframe", "my.yaml", "--scenario", "sc.yaml", "--out",
                 "out/a", "--no-figures")
    assert res.returncode == 0, res.stderr
    assert csv_rows(empty / "out" / "a" / "log.csv") == 1500
    assert "'hop'" in res.stdout and not (empty / "runs").exists()
    assert '"airframe": "my.yaml"' in (empty / "out" / "a" / "metrics.json").read_text()


def test_airframe_px4_from_an_empty_folder(empty):
    res = run_in(empty, "airframe", "px4", "--check")  # the package's airframe and files
    assert res.returncode == 0, res.stdout + res.stderr
    assert "up to date" in res.stdout
    res = run_in(empty, "airframe", "px4", "--out", "px4files")
    assert res.returncode == 0, res.stderr
    written = sorted(p.relative_to(empty / "px4files").as_posix()
                     for p in (empty / "px4files").rglob("*") if p.is_file())
    assert "init.d-posix/airframes/22800_none_octo_mini" in written, written
    printed = [empty / line for line in res.stdout.split()]  # as given: relative to the cwd
    assert len(printed) == len(written) and all(p.is_file() for p in printed)


def test_campaign_from_an_empty_folder(empty):
    (empty / "spec.yaml").write_text("seed: 1\nduration_s: 1\ninputs:\n"
                                     "  mass_scale: {uniform: [0.95, 1.05]}\n")
    res = run_in(empty, "campaign", "spec.yaml", "--flights", "2", "--workers", "1",
                 "--out", "camp", "--no-plots")
    assert res.returncode == 0, res.stderr
    assert csv_rows(empty / "camp" / "results.csv", "flight") == 2
    assert (empty / "camp" / "summary.json").is_file()


def test_stack_from_an_empty_folder(empty):
    res = run_in(empty, "stack", "--duration", "2", "--no-figures", "--no-noise")
    assert res.returncode == 0, res.stdout + res.stderr
    run = only_child(empty / "runs", "stack-*")
    assert csv_rows(run / "companion" / "log.csv") > 0
    assert csv_rows(run / "plant" / "log.csv") > 0
    assert (run / "autopilot" / "events.log").stat().st_size > 0


def test_plant_autopilot_companion_from_an_empty_folder(empty):
    """The three processes of a stack started by hand, default folders, relative paths."""
    plant_port, = free_ports(socket.SOCK_STREAM)
    api, gcs, api_local, gcs_local = free_ports(*[socket.SOCK_DGRAM] * 4)
    with started(empty, "plant", "plant", "--port", str(plant_port), "--speed", "0", "--once",
                 "--quiet") as plant, \
         started(empty, "autopilot", "autopilot", "--plant-port", str(plant_port),
                 "--api-port", str(api), "--gcs-port", str(gcs), "--api-local-port",
                 str(api_local), "--gcs-local-port", str(gcs_local), "--deterministic",
                 "--params", "params.json", "--log-dir", "ap", "--quiet") as autopilot:
        res = run_in(empty, "companion", "--connect", f"udpin:127.0.0.1:{api}",
                     "--duration", "2", "--no-figures")
        assert res.returncode == 0, res.stdout + res.stderr
        assert autopilot.poll() is None and plant.poll() is None
    assert autopilot.returncode == 0 and plant.returncode == 0
    comp = only_child(empty / "runs", "companion-*")
    assert csv_rows(comp / "log.csv") > 0
    plant_dir = only_child(empty / "runs", "plant-*")
    assert csv_rows(plant_dir / "log.csv") > 0 and (plant_dir / "events.log").is_file()
    assert (empty / "ap" / "events.log").stat().st_size > 0


def test_px4_from_an_empty_folder(px4_build, empty):
    """`octo-sitl px4 --px4-build B` with the default run folder: the real PX4 v1.15.4 boots
    our airframe in ./runs/px4-<time>/rootfs and reaches "Ready for takeoff"
    (src/modules/commander/Commander.cpp), the plant logs beside it, and SIGINT stops both
    with exit 0."""
    with px4_instance() as n:
        with started(empty, "px4", "px4", "--px4-build", str(px4_build), "--instance", str(n),
                     "--quiet") as proc:
            deadline = time.monotonic() + 180.0
            console = ""
            while time.monotonic() < deadline:
                logs = list(empty.glob("runs/px4-*/px4.log"))
                console = logs[0].read_text(errors="replace") if logs else ""
                if "Ready for takeoff" in console:
                    break
                assert proc.poll() is None, f"exited {proc.returncode}: {console[-800:]}"
                time.sleep(0.2)
            assert "Ready for takeoff" in console, console[-800:]
            assert "Error creating directory" not in console
            os.killpg(proc.pid, signal.SIGINT)
            assert proc.wait(60.0) == 0
    run = only_child(empty / "runs", "px4-*")
    assert (run / "rootfs").is_dir() and (run / "etc" / "init.d-posix" / "rcS").exists()
    assert any((run / "rootfs").iterdir())  # PX4 wrote its parameters, logs there
    assert csv_rows(run / "log.csv") > 0 and (run / "events.log").is_file()
