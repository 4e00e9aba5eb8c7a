"""`octo-sitl campaign` under faults, on the real engines: a worker SIGKILLed mid-flight (local
pool, a local Ray cluster, a local Dask cluster) costs only its flight, which flies again
elsewhere; a flight whose worker always dies becomes an error row and a rerun flies it; the
driver killed takes its workers along; a second campaign into a busy folder is refused; a
cluster that cannot be reached, or whose head (Ray GCS, Dask scheduler) is SIGKILLed mid-run,
ends the run with one line, exit 3, within 15 s, the folder resumable.

Every flight is short (1 s of flight at 4 kHz). The workers append `start|end FLIGHT PID` to
a trace file (OCTO_SITL_CAMPAIGN_TRACE), which is how a test kills a worker mid-flight and
checks that no finished flight flew again. The SPEC names its scenario by a path relative to
the SPEC file, run from another folder: every engine must find it."""

from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from octo_sitl.campaign.runner import TRACE_ENV

LIMIT_S = 15.0  # a lost or unreachable cluster ends the run within this


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def warm_kernels() -> None:
    """One flight in this process first: the numba kernels compiled (after an edit of the
    package) and cached on disk before any worker needs them, so that no test waits on a
    worker's compilation (or kills one compiling, which would leave the cache cold)."""
    from octo_sitl.campaign.runner import fly_one
    from octo_sitl.campaign.spec import CampaignSpec

    row = fly_one(CampaignSpec.from_doc({"duration_s": 0.2, "inputs": {
        "control_rate_hz": 4000}}).payload(), 0)
    assert row["outcome"] != "error", row["error"]


@pytest.fixture
def spec(tmp_path, warm_kernels) -> Path:
    """A SPEC of short flights whose scenario is `scenarios/short.yaml` next to it."""
    (tmp_path / "scenarios").mkdir()
    (tmp_path / "scenarios" / "short.yaml").write_text(yaml.safe_dump({
        "name": "short", "duration_s": 1.0, "changes": [{"t_s": 0.0, "z": -0.5}]}))
    p = tmp_path / "spec.yaml"
    p.write_text(yaml.safe_dump({
        "seed": 5, "scenario": "scenarios/short.yaml",
        "inputs": {"control_rate_hz": 4000, "mass_scale": {"uniform": [0.9, 1.1]},
                   "failure_rotor": {"choice": [0, 1, 2]}}}))
    return p


class Run:
    """`octo-sitl campaign` in a child process (cwd: a folder without the scenario)."""

    def __init__(self, tmp_path: Path, *args: str, env: dict | None = None) -> None:
        self.trace = tmp_path / f"trace-{time.monotonic_ns()}"
        self.trace.touch()
        cwd = tmp_path / "elsewhere"
        cwd.mkdir(exist_ok=True)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "octo_sitl.cli", "campaign", *args],
            cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            env={**os.environ, TRACE_ENV: str(self.trace), "PYTHONFAULTHANDLER": "1",
                 **(env or {})})

    def events(self) -> list[tuple[str, int, int]]:
        return [(e, int(f), int(p)) for e, f, p in
                (ln.split() for ln in self.trace.read_text().splitlines() if ln.strip())]

    def running(self) -> list[tuple[int, int]]:
        """(flight, pid) of the flights started and not ended."""
        ended = {(f, p) for e, f, p in self.events() if e == "end"}
        return [(f, p) for e, f, p in self.events() if e == "start" and (f, p) not in ended]

    def wait_for(self, cond, timeout: float = 120.0, what: str = "") -> None:
        end = time.monotonic() + timeout
        while not cond():
            assert self.proc.poll() is None, f"campaign ended early: {self.finish()}"
            assert time.monotonic() < end, f"timed out waiting for {what}"
            time.sleep(0.005)

    def ended_count(self) -> int:
        return sum(e == "end" for e, _, _ in self.events())

    def finish(self, timeout: float = 180.0) -> tuple[int, str, str]:
        try:
            out, err = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.send_signal(signal.SIGABRT)  # faulthandler: where it hung
            out, err = self.proc.communicate(timeout=30)
            pytest.fail(f"campaign still running after {timeout:g} s:\n{err[-6000:]}")
        return self.proc.returncode, out, err


def _kill_one_mid_flight(run: Run) -> int:
    """SIGKILL the worker of a flight in progress; its flight."""
    run.wait_for(lambda: run.running(), what="a flight in progress")
    flight, pid = run.running()[0]
    os.kill(pid, signal.SIGKILL)
    return flight


def _rows(out: Path) -> list[dict[str, str]]:
    with open(out / "results.csv", newline="") as f:
        return list(csv.DictReader(f))


def _assert_each_flight_once(out: Path, run: Run, flights: int, killed: set[int]) -> None:
    rows = _rows(out)
    assert sorted(int(r["flight"]) for r in rows) == list(range(flights))
    assert all(r["outcome"] != "error" for r in rows), [r["error"] for r in rows]
    starts: dict[int, int] = {}
    ended: set[int] = set()
    for e, f, _ in run.events():
        if e == "start":
            assert f not in ended, f"flight {f} flew again after it had finished"
            starts[f] = starts.get(f, 0) + 1
        else:
            ended.add(f)
    for f in range(flights):  # the killed flight flew twice, every other one once
        assert starts[f] == (2 if f in killed else 1), (f, starts[f])


def _one_line(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if "error:" in ln]
    assert len(lines) == 1, err
    return lines[0]


# -- the local pool ----------------------------------------------------------------------------


def test_local_worker_killed_mid_flight_costs_only_that_flight(tmp_path, spec):
    out = tmp_path / "out"
    run = Run(tmp_path, str(spec), "--flights", "8", "--workers", "2", "--out", str(out))
    killed = _kill_one_mid_flight(run)
    code, stdout, err = run.finish()
    assert code == 0, err
    assert "8 of 8 flights completed" in stdout
    _assert_each_flight_once(out, run, 8, {killed})
    # Progress lines (stderr is not a terminal) with the outcome counts.
    assert "flights to fly" in err.splitlines()[0]
    assert any(ln.startswith("campaign: 8/8 flights, ok ") for ln in err.splitlines()), err


def test_flight_whose_worker_always_dies_is_an_error_row_and_a_rerun_flies_it(tmp_path, spec):
    # 6 s flights (about 1 s of wall each, not 0.2 s): the 5 ms poll below must see flight 1
    # running three times, and a loaded machine can delay it past a 0.2 s flight (CI: the
    # campaign flew all 3 before the test saw one)
    (tmp_path / "scenarios" / "short.yaml").write_text(yaml.safe_dump({
        "name": "short", "duration_s": 6.0, "changes": [{"t_s": 0.0, "z": -0.5}]}))
    out = tmp_path / "out"
    args = (str(spec), "--flights", "3", "--workers", "1", "--out", str(out), "--no-plots")
    run = Run(tmp_path, *args)
    victims: set[int] = set()

    def kill_flight_1() -> bool:
        for f, pid in run.running():
            if f == 1 and pid not in victims:
                victims.add(pid)
                os.kill(pid, signal.SIGKILL)
        return len(victims) == 3

    run.wait_for(kill_flight_1, what="flight 1 to start three times")
    code, _, err = run.finish()
    assert code == 1, err
    rows = {int(r["flight"]): r for r in _rows(out)}
    assert sorted(rows) == [0, 1, 2]
    assert rows[1]["outcome"] == "error" and "lost 3 times" in rows[1]["error"]
    assert "SIGKILL" in rows[1]["error"] and rows[1]["mass_scale"] != ""
    assert rows[0]["outcome"] != "error" and rows[2]["outcome"] != "error"
    rerun = Run(tmp_path, *args)
    code, stdout, err = rerun.finish()
    assert code == 0, err
    assert [(e, f) for e, f, _ in rerun.events()] == [("start", 1), ("end", 1)]
    rows = _rows(out)
    assert sorted(int(r["flight"]) for r in rows) == [0, 1, 2]
    assert all(r["outcome"] != "error" for r in rows)


def test_driver_killed_takes_its_workers_along_and_the_folder_resumes(tmp_path, spec):
    out = tmp_path / "out"
    args = (str(spec), "--flights", "16", "--workers", "2", "--out", str(out), "--no-plots")
    run = Run(tmp_path, *args)
    run.wait_for(lambda: run.ended_count() >= 2, what="two flights")
    workers = {p for _, p in run.running()} | {p for _, _, p in run.events()}
    os.kill(run.proc.pid, signal.SIGKILL)
    run.finish()
    end = time.monotonic() + 10.0
    while any(Path(f"/proc/{p}").exists() and "zombie" not in _state(p) for p in workers):
        assert time.monotonic() < end, f"workers {workers} outlived the driver"
        time.sleep(0.05)
    rerun = Run(tmp_path, *args)
    code, _, err = rerun.finish()
    assert code == 0, err
    rows = _rows(out)
    assert sorted(int(r["flight"]) for r in rows) == list(range(16))


def _state(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/status").read_text().split("State:")[1].split("\n")[0]
    except (OSError, IndexError):
        return "zombie"


def test_second_campaign_into_a_busy_folder_is_refused(tmp_path, spec):
    out = tmp_path / "out"
    args = (str(spec), "--flights", "60", "--workers", "1", "--out", str(out), "--no-plots")
    first = Run(tmp_path, *args)
    first.wait_for(lambda: first.events(), what="the first flight")
    # The first driver stopped (SIGSTOP) while the second tries: still mid-campaign, however
    # fast its flights are (its pool loads the kernels before its first flight starts).
    os.kill(first.proc.pid, signal.SIGSTOP)
    try:
        second = Run(tmp_path, *args)
        code, _, err = second.finish()
        assert first.proc.poll() is None, "the first campaign ended before the second tried"
    finally:
        os.kill(first.proc.pid, signal.SIGCONT)
    assert code == 2 and "another campaign" in _one_line(err), err
    assert second.events() == []
    code, stdout, err = first.finish()
    assert code == 0 and "60 of 60 flights completed" in stdout, err
    assert sorted(int(r["flight"]) for r in _rows(out)) == list(range(60))


# -- unreachable clusters ----------------------------------------------------------------------


@pytest.mark.parametrize("engine,address,env", [
    ("ray", "127.0.0.1:{port}", {}),
    ("ray", "auto", {"RAY_ADDRESS": "127.0.0.1:{port}"}),  # `auto` after the cluster died
    ("dask", "tcp://127.0.0.1:{port}", {}),
])
def test_unreachable_cluster_is_one_line_exit_3_and_leaves_nothing(tmp_path, spec, engine,
                                                                  address, env):
    pytest.importorskip({"ray": "ray", "dask": "distributed"}[engine])
    port = _free_port()
    out = tmp_path / "out"
    start = time.monotonic()
    run = Run(tmp_path, str(spec), "--flights", "3", "--engine", engine, "--address",
              address.format(port=port), "--out", str(out),
              env={k: v.format(port=port) for k, v in env.items()})
    code, _, err = run.finish(timeout=60)
    took = time.monotonic() - start
    assert code == 3 and f":{port}" in _one_line(err), err
    assert took < LIMIT_S, took
    assert not out.exists()
    # The corrected command (here: another SPEC, the local pool) is not refused.
    fixed = Run(tmp_path, "--flights", "1", "--out", str(out), "--no-plots",
                env={TRACE_ENV: ""})
    code, _, err = fixed.finish()
    assert code == 0, err


def test_ray_client_address_is_refused_with_what_to_give():
    from octo_sitl.campaign.engines import open_engine
    from octo_sitl.errors import ConfigError

    pytest.importorskip("ray")
    with pytest.raises(ConfigError, match="host:6379"):
        open_engine("ray", 1, "ray://127.0.0.1:10001")


# -- Ray ----------------------------------------------------------------------------------------


def _children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        out += [int(c) for c in (task / "children").read_text().split()]
    return out


def test_ray_worker_killed_costs_only_its_flight(tmp_path, spec):
    """A local Ray cluster of this run (no --address), with RAY_ADDRESS naming another
    cluster: `--engine ray` alone starts its own (ray.init(address="local"))."""
    pytest.importorskip("ray")
    out = tmp_path / "out"
    run = Run(tmp_path, str(spec), "--flights", "8", "--workers", "2", "--engine", "ray",
              "--out", str(out), "--no-plots", env={"RAY_ADDRESS": f"127.0.0.1:{_free_port()}"})
    killed = _kill_one_mid_flight(run)
    code, stdout, err = run.finish()
    assert code == 0, err
    _assert_each_flight_once(out, run, 8, {killed})
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"][0]["engine"] == "ray" and summary["runs"][0]["workers"] == 2


def test_ray_cluster_lost_mid_campaign_ends_within_15_s(tmp_path, spec):
    pytest.importorskip("ray")
    out = tmp_path / "out"
    args = (str(spec), "--flights", "400", "--workers", "2", "--out", str(out), "--no-plots")
    run = Run(tmp_path, *args, "--engine", "ray")
    run.wait_for(lambda: run.ended_count() >= 3, what="three flights")
    gcs = [p for p in _children(run.proc.pid)
           if Path(f"/proc/{p}/comm").read_text().strip().startswith("gcs_server")]
    assert gcs, "no gcs_server among the driver's children"
    start = time.monotonic()
    os.kill(gcs[0], signal.SIGKILL)
    code, _, err = run.finish(timeout=60)
    took = time.monotonic() - start
    assert code == 3 and "lost the Ray cluster" in _one_line(err), err
    assert took < LIMIT_S, took
    rows = _rows(out)
    done = sorted(int(r["flight"]) for r in rows)
    assert len(done) == len(set(done)) < 400
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"][-1]["ended"].startswith("cluster lost")
    # Resumable: the same SPEC into the folder flies the next flights only.
    more = Run(tmp_path, *args[:2], str(len(done) + 2), *args[3:], env={TRACE_ENV: ""})
    code, stdout, err = more.finish()
    assert code == 0, err
    assert f"{len(done) + 2} of {len(done) + 2} flights completed" in stdout


# -- Dask ---------------------------------------------------------------------------------------


def test_dask_worker_killed_finished_flights_not_flown_again(tmp_path, spec):
    """A worker's flight whose result it still held (ended, not yet fetched) may fly again
    when it dies; a flight whose row is written never does (its future is released)."""
    pytest.importorskip("distributed")
    out = tmp_path / "out"
    results = out / "results.csv"
    run = Run(tmp_path, str(spec), "--flights", "10", "--workers", "2", "--engine", "dask",
              "--out", str(out), "--no-plots")
    run.wait_for(lambda: results.exists() and len(results.read_text().splitlines()) >= 4
                 and run.running(), what="three rows and a flight in progress")
    written = {int(r["flight"]) for r in _rows(out)}
    by_pid = {f: p for e, f, p in run.events() if e == "end"}
    # Kill a worker whose flights have rows: the scheduler must not fly them again.
    victims = [(f, p) for f, p in run.running() if p in {by_pid[w] for w in written}]
    flight, pid = (victims or run.running())[0]
    n_before = len(run.events())
    os.kill(pid, signal.SIGKILL)
    code, _, err = run.finish()
    assert code == 0, err
    rows = _rows(out)
    assert sorted(int(r["flight"]) for r in rows) == list(range(10))
    assert all(r["outcome"] != "error" for r in rows)
    again = [f for e, f, _ in run.events()[n_before:] if e == "start" and f in written]
    assert again == [], f"flights {again} flew again after their rows were written"
    assert [f for e, f, _ in run.events()[n_before:] if e == "start"].count(flight) == 1


def test_dask_scheduler_stopped_mid_campaign_ends_within_15_s(tmp_path, spec):
    pytest.importorskip("distributed")
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    sched = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler",
                              "--host", "127.0.0.1", "--port", str(port),
                              "--dashboard-address", ":0"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    worker = None
    try:
        end = time.monotonic() + 60
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                assert time.monotonic() < end and sched.poll() is None
                time.sleep(0.1)
        trace = tmp_path / "worker-trace"
        worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", addr,
                                   "--nthreads", "1", "--nworkers", "2", "--no-dashboard"],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                  env={**os.environ, TRACE_ENV: str(trace)},
                                  start_new_session=True)
        out = tmp_path / "out"
        run = Run(tmp_path, str(spec), "--flights", "200", "--engine", "dask", "--address",
                  addr, "--out", str(out), "--no-plots")
        run.trace = trace  # the workers are the scheduler's, started with their own env
        trace.touch()
        results = out / "results.csv"
        run.wait_for(lambda: results.exists() and len(results.read_text().splitlines()) >= 4,
                     what="three rows")
        start = time.monotonic()
        sched.kill()
        code, _, err = run.finish(timeout=60)
        took = time.monotonic() - start
        assert code == 3 and "Dask scheduler" in _one_line(err), err
        assert took < LIMIT_S, took
        done = [int(r["flight"]) for r in _rows(out)]
        assert 3 <= len(done) == len(set(done)) < 200
        assert json.loads((out / "summary.json").read_text())["runs"][-1]["ended"] \
            .startswith("cluster lost")
    finally:
        if sched.poll() is None:
            sched.kill()
        sched.wait(timeout=30)
        if worker is not None:  # the worker CLI, its nannies and workers: one session
            try:
                os.killpg(worker.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            worker.wait(timeout=30)


def _ends_in_memory(key: str, dask_scheduler=None) -> tuple[int, int]:
    """(times `key` reached memory, times it left memory) in the scheduler's transition log."""
    story = dask_scheduler.story(key)
    return (sum(1 for t in story if t[2] == "memory"),
            sum(1 for t in story if t[1] == "memory"))


def test_dask_worker_lost_between_a_flight_end_and_its_fetch_flies_it_again(spec):
    """The window the scheduler cannot close: a flight has ended, its result sits on its
    worker, and that worker dies before the driver fetches it. The future goes back to
    pending and the flight flies again; its row is that second flight, never an error row.
    Made deterministic from inside `on_result`: while the driver holds the first row, wait
    for another flight to end and SIGKILL the worker holding its result, then hold the row
    until the scheduler's transition log shows that result lost. (Polling the future's
    status for "lost" raced: on an idle surviving worker the 1 s flight flies again within
    tens of ms, and the status is back at "finished" before a poll sees it.)"""
    pytest.importorskip("distributed")
    from octo_sitl.campaign.dask_engine import DaskEngine
    from octo_sitl.campaign.spec import load_spec

    payload = load_spec(spec).payload()
    eng = DaskEngine.connect(2, None)
    rows: list[dict] = []
    victim: dict = {}

    def on_result(row: dict) -> None:
        rows.append(row)
        if victim:
            return
        end = time.monotonic() + 120
        while not victim:
            assert time.monotonic() < end, "no second flight ended within 120 s"
            held = {f.key: f for f in eng.futures.values() if f.status == "finished"}
            where = eng.client.who_has(list(held.values())) if held else {}
            for key, addrs in where.items():
                if addrs:
                    pid = eng.client.run(os.getpid, workers=list(addrs))[addrs[0]]
                    victim.update(key=key, pid=pid)
                    os.kill(pid, signal.SIGKILL)
                    break
            else:
                time.sleep(0.05)
        lost_by = time.monotonic() + 60
        while eng.client.run_on_scheduler(_ends_in_memory, victim["key"])[1] < 1:
            assert time.monotonic() < lost_by, "the scheduler never noticed the lost worker"
            time.sleep(0.01)

    try:
        eng.run(payload, range(8), on_result)
        reached, left = eng.client.run_on_scheduler(_ends_in_memory, victim["key"])
    finally:
        eng.close()
    assert victim, "no worker was killed"
    assert reached >= 2 and left >= 1, (reached, left)  # its result lost, and it flew again
    assert sorted(r["flight"] for r in rows) == list(range(8))
    assert all(r["outcome"] != "error" for r in rows), [r.get("error") for r in rows]


def test_dask_local_cluster_takes_no_fixed_port(recwarn):
    """The local Dask cluster's scheduler serves HTTP even without a dashboard; on Dask's
    8787 it warned "Port 8787 is already in use" into the campaign's output whenever another
    cluster or a user's dashboard had it (seen in the suite). With 8787 taken here, the
    cluster starts, flies nothing, stops, and warns nothing."""
    pytest.importorskip("distributed")
    from octo_sitl.campaign.dask_engine import DaskEngine

    held = socket.socket()
    try:
        held.bind(("127.0.0.1", 8787))
        held.listen()
    except OSError:  # taken already: the same condition
        pass
    try:
        eng = DaskEngine.connect(1, None)
        try:
            assert eng.info()["workers"] == 1
        finally:
            eng.close()
    finally:
        held.close()
    assert not [w for w in recwarn if "already in use" in str(w.message)], \
        [str(w.message) for w in recwarn]
