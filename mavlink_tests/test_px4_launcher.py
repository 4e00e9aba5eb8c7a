"""`octo-sitl px4`: overlay, command line, and a full run against a fake PX4 build.

CI has no PX4, so `bin/px4` here is a small Python stand-in that does what the real binary
does at the interface: it changes to its -w directory, links the given etc there, looks for
`etc/init.d-posix/airframes/<PX4_SYS_AUTOSTART>_*`, connects to TCP 4560+instance with
retries and answers every HIL_SENSOR in lockstep; SIGINT makes it exit.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import pytest
from px4_helpers import TIMEOUT, airframe

from octo_sitl.errors import ConfigError
from octo_sitl.log import FlightLog
from octo_sitl.px4.airframe_files import airframe_files
from octo_sitl.sim import px4_launcher as L
from octo_sitl.sim.plant_runner import EventLog, PlantConfig

REPO = Path(__file__).resolve().parents[1]

FAKE_PX4 = textwrap.dedent('''\
    #!{python}
    """Stand-in for PX4's bin/px4 (SITL, simulator_mavlink)."""
    import glob, os, signal, socket, sys, time
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import common as m

    args = sys.argv[1:]
    print("fake px4 args:", " ".join(args), flush=True)
    assert args[0] == "-d", args
    instance = int(args[args.index("-i") + 1])
    workdir, etc = args[args.index("-w") + 1], args[-1]
    os.chdir(workdir)
    os.symlink(etc, "etc")
    autostart = os.environ["PX4_SYS_AUTOSTART"]
    found = [f for f in sorted(glob.glob("etc/init.d-posix/airframes/%s_*" % autostart))
             if "." not in os.path.basename(f)]
    print("INFO  [init] airframe:", found, flush=True)
    print("INFO  [init] PX4_SIM_MODEL set:", "PX4_SIM_MODEL" in os.environ, flush=True)
    if len(found) != 1 or not os.path.exists("etc/init.d-posix/rcS"):
        sys.exit(5)

    def bye(*_):
        print("PX4 Exiting...", flush=True)
        sys.exit(0)

    signal.signal(signal.SIGINT, bye)
    deadline = time.monotonic() + 30
    while True:
        try:
            s = socket.create_connection(("127.0.0.1", 4560 + instance))
            break
        except ConnectionRefusedError:
            if time.monotonic() > deadline:
                sys.exit(3)
            time.sleep(0.05)
    print("INFO  [simulator_mavlink] Simulator connected on TCP port", 4560 + instance,
          flush=True)
    enc = m.MAVLink(None, srcSystem=1, srcComponent=1)
    dec = m.MAVLink(None)
    dec.robust_parsing = True
    s.sendall(m.MAVLink_heartbeat_message(0, 12, 0, 0, 0, 3).pack(enc))
    steps, limit = 0, int(os.environ.get("FAKE_PX4_STEPS", "100"))
    while limit == 0 or steps < limit:
        data = s.recv(65536)
        if not data:
            break
        for msg in dec.parse_buffer(data) or []:
            if msg.get_type() == "HIL_SENSOR" and (limit == 0 or steps < limit):
                out = m.MAVLink_hil_actuator_controls_message(msg.time_usec, [0.0] * 16, 1, 1)
                s.sendall(out.pack(enc))
                enc.seq = (enc.seq + 1) & 255
                steps += 1
    print("fake px4: %d lockstep steps" % steps, flush=True)
    s.close()
''')


def fake_build(root: Path) -> Path:
    """A PX4 SITL build tree with the fake bin/px4."""
    build = root / "build" / "px4_sitl_default"
    (build / "bin").mkdir(parents=True)
    px4 = build / "bin" / "px4"
    px4.write_text(FAKE_PX4.format(python=sys.executable))
    px4.chmod(0o755)
    posix = build / "etc" / "init.d-posix"
    (posix / "airframes").mkdir(parents=True)
    (posix / "rcS").write_text("#!/bin/sh\n# rcS\n")
    (posix / "px4-rc.simulator").write_text("#!/bin/sh\n")
    (posix / "airframes" / "10016_none_iris").write_text("#!/bin/sh\n")
    (posix / "airframes" / "22800_someone_else").write_text("#!/bin/sh\n")
    (build / "etc" / "init.d").mkdir()
    (build / "etc" / "init.d" / "rc.mc_defaults").write_text("#!/bin/sh\n")
    (build / "etc" / "extras").mkdir()
    return build


def free_instance() -> int:
    for i in range(40, 256):
        s = socket.socket()
        try:
            s.bind(("127.0.0.1", 4560 + i))
            return i
        except OSError:
            continue
        finally:
            s.close()
    pytest.skip("no free port in 4600..4815")


def test_find_build(tmp_path):
    build = fake_build(tmp_path)
    assert L.Px4Build.find(build).binary == (build / "bin" / "px4").resolve()
    assert L.Px4Build.find(tmp_path).root == build.resolve()  # a PX4-Autopilot checkout
    with pytest.raises(ConfigError, match="not a PX4 SITL build"):
        L.Px4Build.find(tmp_path / "nowhere")
    (build / "bin" / "px4").chmod(0o644)
    with pytest.raises(ConfigError, match="not executable"):
        L.Px4Build.find(build)


def test_overlay_adds_our_airframe_and_leaves_the_build_alone(tmp_path):
    build = L.Px4Build.find(fake_build(tmp_path))
    before = sorted(p.relative_to(build.root) for p in build.root.rglob("*"))
    files = airframe_files(airframe())
    etc = tmp_path / "run" / "etc"
    hidden = L.make_overlay(build.etc, files, etc)
    assert hidden == ["22800_someone_else"]
    assert (etc / "init.d").is_symlink() and (etc / "extras").is_symlink()
    posix = etc / "init.d-posix"
    assert posix.is_dir() and not posix.is_symlink()
    assert (posix / "rcS").resolve() == (build.etc / "init.d-posix" / "rcS").resolve()
    frames = posix / "airframes"
    assert (frames / "10016_none_iris").is_symlink()
    ours = frames / "22800_none_octo_mini"
    assert ours.is_file() and not ours.is_symlink() and os.access(ours, os.X_OK)
    assert ours.read_text() == files["init.d-posix/airframes/22800_none_octo_mini"]
    assert (frames / "22800_none_octo_mini.post").is_file()
    assert not (frames / "22800_someone_else").exists()
    assert sorted(p.relative_to(build.root) for p in build.root.rglob("*")) == before
    with pytest.raises(ConfigError, match="already exists"):
        L.make_overlay(build.etc, files, etc)


def test_command_line_and_environment(tmp_path):
    build = L.Px4Build.find(fake_build(tmp_path))
    argv = L.px4_argv(build, 3, tmp_path / "rootfs", tmp_path / "etc")
    assert argv == [str(build.binary), "-d", "-i", "3", "-w", str(tmp_path / "rootfs"),
                    str(tmp_path / "etc")]
    base = {"PATH": "/bin", "PX4_SIM_MODEL": "gz_x500", "PX4_GZ_WORLD": "default",
            "PX4_SIMULATOR": "gz", "HOME": "/root"}
    env = L.px4_environment(base, 22800, 1.0)
    assert env["PX4_SYS_AUTOSTART"] == "22800"
    assert "PX4_SIM_MODEL" not in env and "PX4_GZ_WORLD" not in env
    assert "PX4_SIMULATOR" not in env and "PX4_SIM_SPEED_FACTOR" not in env
    assert env["PATH"] == "/bin" and env["HOME"] == "/root"
    assert L.px4_environment(base, 22800, 5.0)["PX4_SIM_SPEED_FACTOR"] == "5"
    assert base["PX4_SIM_MODEL"] == "gz_x500"  # the caller's environment is not touched


def test_launcher_runs_plant_and_px4(tmp_path, monkeypatch):
    monkeypatch.setenv("FAKE_PX4_STEPS", "100")
    monkeypatch.setenv("PX4_SIM_MODEL", "gz_x500")
    build = L.Px4Build.find(fake_build(tmp_path))
    run_dir = tmp_path / "run"
    events = EventLog(None, echo=None)
    launcher = L.Px4Launcher(build, airframe(), PlantConfig(noise=False, boot_wait=TIMEOUT),
                             instance=free_instance(), run_dir=run_dir, events=events)
    assert launcher.run() == 0
    assert launcher.returncode == 0
    console = (run_dir / "px4.log").read_text()
    assert "airframe: ['etc/init.d-posix/airframes/22800_none_octo_mini']" in console
    assert "PX4_SIM_MODEL set: False" in console
    assert "fake px4: 100 lockstep steps" in console
    res = launcher.runner.sessions[0]
    assert res.answered == 100 and res.reason == "dropped"
    assert len(FlightLog.read_csv(run_dir / "log.csv")) == res.steps
    assert (run_dir / "rootfs" / "etc").is_symlink()
    assert events.count("px4") == 2 and events.count("lockstep") == 1


def test_launcher_stops_both_on_request(tmp_path, monkeypatch):
    monkeypatch.setenv("FAKE_PX4_STEPS", "0")  # runs until stopped
    build = L.Px4Build.find(fake_build(tmp_path))
    events = EventLog(None, echo=None)
    launcher = L.Px4Launcher(build, airframe(), PlantConfig(noise=False, boot_wait=TIMEOUT),
                             instance=free_instance(), run_dir=tmp_path / "run", events=events)
    result: list[int] = []
    t = threading.Thread(target=lambda: result.append(launcher.run()), daemon=True)
    t.start()
    try:
        assert events.wait_for("lockstep", 60.0)
    finally:
        launcher.stop()
        t.join(60.0)
    assert not t.is_alive() and result == [0]
    assert launcher.proc is not None and launcher.proc.poll() is not None
    assert "PX4 Exiting..." in (tmp_path / "run" / "px4.log").read_text()
    assert launcher.runner.sessions and launcher.runner.sessions[0].answered > 0


def test_cli_px4(tmp_path):
    r = subprocess.run([sys.executable, "-m", "octo_sitl.cli", "px4", "--px4-build",
                        str(tmp_path / "missing")], cwd=REPO, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "not a PX4 SITL build" in r.stderr
    build = fake_build(tmp_path)
    run_dir = tmp_path / "run"
    env = dict(os.environ, FAKE_PX4_STEPS="50")
    r = subprocess.run([sys.executable, "-m", "octo_sitl.cli", "px4", "--px4-build",
                        str(build), "--instance", str(free_instance()), "--run-dir",
                        str(run_dir), "--speed", "0", "--no-noise", "--quiet"], cwd=REPO,
                       env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "fake px4: 50 lockstep steps" in (run_dir / "px4.log").read_text()
    assert "PX4 exited with code 0" in (run_dir / "events.log").read_text()
    (run_dir / "leftover").write_text("x")
    r = subprocess.run([sys.executable, "-m", "octo_sitl.cli", "px4", "--px4-build",
                        str(build), "--run-dir", str(run_dir)], cwd=REPO, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "not empty" in r.stderr


def test_docs_mavsdk_example_uses_the_installed_api():
    """The README section's MAVSDK script compiles and names what mavsdk 4.x provides."""
    import ast
    import importlib

    text = (REPO / "docs" / "px4.md").read_text()
    blocks = [b.split("```", 1)[0] for b in text.split("```python\n")[1:]]
    assert blocks, "no python example in docs/px4.md"
    tree = ast.parse(blocks[0])
    compile(tree, "docs/px4.md", "exec")
    names = [(n.module, a.name) for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
             for a in n.names]
    assert ("mavsdk.asyncio", "Mavsdk") in names
    for module, name in names:
        assert hasattr(importlib.import_module(module), name), (module, name)


def test_launcher_reports_a_failing_px4(tmp_path):
    build = fake_build(tmp_path)
    px4 = build / "bin" / "px4"
    px4.write_text(f"#!{sys.executable}\nprint('ERROR [init] Unknown model')\n"
                   "raise SystemExit(1)\n")
    events = EventLog(None, echo=None)
    launcher = L.Px4Launcher(L.Px4Build.find(build), airframe(), PlantConfig(),
                             instance=free_instance(), run_dir=tmp_path / "run", events=events)
    assert launcher.run() == 1
    last = [t for k, t, _ in events.records if k == "px4"][-1]
    assert "exited with code 1" in last and "ERROR [init] Unknown model" in last
    assert not launcher.runner.sessions  # nobody connected; the plant stopped anyway
