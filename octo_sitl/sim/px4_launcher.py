"""`octo-sitl px4 --px4-build PATH`: the plant and a stock PX4 SITL build, started together.

PX4's posix startup (etc/init.d-posix/rcS) finds airframes only in its own
`etc/init.d-posix/airframes` (SPEC §10), so each run gets a fresh directory:

    <run>/etc/          overlay of the build's etc: symlinks to every entry, except
                        init.d-posix/ (a real directory of symlinks) whose airframes/ also holds
                        our generated airframe (+ .post); the build itself is never modified
    <run>/rootfs/       PX4's working directory (parameters, ulogs): fresh, so no stale params
    <run>/px4.log       PX4's console
    <run>/log.csv, events.log   the plant's logs (or in `plant_log_dir`)

PX4 is started as `bin/px4 -d -i N -w <run>/rootfs <run>/etc` with PX4_SYS_AUTOSTART=<ID>,
in its own process group; stopping sends SIGINT (PX4 shuts down cleanly), then SIGTERM, then
SIGKILL to that group only.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any, TextIO

from octo_sitl.errors import ConfigError
from octo_sitl.px4.airframe_files import Px4Ids, airframe_files, positioning_for_world
from octo_sitl.run_dir import absolute
from octo_sitl.sim.plant_runner import EventLog, PlantConfig, PlantRunner
from octo_sitl.sim.px4_leftovers import kill_leftovers

# Environment variables that would make PX4 start another simulator or look elsewhere.
_CLEARED_ENV_PREFIXES = ("PX4_SIM_MODEL", "PX4_SIMULATOR", "PX4_GZ_", "PX4_SIM_HOSTNAME",
                         "PX4_SIM_HOST_ADDR", "PX4_SIM_SPEED_FACTOR")


@dataclass(frozen=True)
class Px4Build:
    """A PX4 posix SITL build directory (e.g. PX4-Autopilot/build/px4_sitl_default)."""

    root: Path
    binary: Path  # bin/px4
    etc: Path  # etc/ with init.d-posix/rcS and init.d-posix/airframes

    @classmethod
    def find(cls, path: str | Path) -> Px4Build:
        """The build at `path`, or at `path/build/px4_sitl_default` for a PX4 source tree."""
        p = Path(path).expanduser()
        candidates = [p, p / "build" / "px4_sitl_default"]
        for root in candidates:
            binary, etc = root / "bin" / "px4", root / "etc"
            if binary.is_file() and (etc / "init.d-posix" / "rcS").is_file():
                if not os.access(binary, os.X_OK):
                    raise ConfigError(f"--px4-build: {binary} is not executable")
                if not (etc / "init.d-posix" / "airframes").is_dir():
                    raise ConfigError(f"--px4-build: {etc / 'init.d-posix' / 'airframes'} is "
                                      f"missing (not a posix SITL build?)")
                return cls(root.resolve(), binary.resolve(), etc.resolve())
        raise ConfigError(f"--px4-build: {p} is not a PX4 SITL build (expected bin/px4 and "
                          f"etc/init.d-posix/rcS there or in build/px4_sitl_default; build one "
                          f"with `make px4_sitl_default`)")


def make_overlay(build_etc: Path, files: dict[str, str], dest: Path) -> list[str]:
    """Create `dest` (an etc/ overlay of `build_etc` plus our init.d-posix files).

    Returns the names of build airframes hidden because they use one of our IDs."""
    if dest.exists():
        raise ConfigError(f"overlay directory {dest} already exists")
    ours = {rel.split("/", 1)[1]: text for rel, text in files.items()
            if rel.startswith("init.d-posix/")}
    our_airframes = {rel.rsplit("/", 1)[1] for rel in ours if rel.startswith("airframes/")}
    our_ids = {name.split("_", 1)[0] for name in our_airframes}
    dest.mkdir(parents=True)
    for entry in sorted(build_etc.iterdir()):
        if entry.name != "init.d-posix":
            (dest / entry.name).symlink_to(entry)
    posix_src, posix = build_etc / "init.d-posix", dest / "init.d-posix"
    posix.mkdir()
    for entry in sorted(posix_src.iterdir()):
        if entry.name != "airframes":
            (posix / entry.name).symlink_to(entry)
    airframes = posix / "airframes"
    airframes.mkdir()
    hidden = []
    for entry in sorted((posix_src / "airframes").iterdir()):
        if entry.name.split("_", 1)[0] in our_ids:
            hidden.append(entry.name)
            continue
        (airframes / entry.name).symlink_to(entry)
    for rel, text in ours.items():
        path = posix / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        path.chmod(0o755)
    return hidden


def px4_argv(build: Px4Build, instance: int, workdir: Path, etc: Path) -> list[str]:
    """PX4's command line: daemon mode (no pxh shell), instance, working dir, etc dir."""
    return [str(build.binary), "-d", "-i", str(instance), "-w", str(workdir), str(etc)]


def px4_environment(base: dict[str, str], autostart: int, speed: float) -> dict[str, str]:
    """PX4's environment: PX4_SYS_AUTOSTART set; other simulator selections removed;
    PX4_SIM_SPEED_FACTOR = speed when paced faster or slower than real time (PX4 then scales
    its link-loss timeouts, which run in sim time)."""
    env = {k: v for k, v in base.items() if not k.startswith(_CLEARED_ENV_PREFIXES)}
    env["PX4_SYS_AUTOSTART"] = str(autostart)
    env.setdefault("HEADLESS", "1")
    if speed > 0 and speed != 1.0:
        env["PX4_SIM_SPEED_FACTOR"] = f"{speed:g}"
    return env


def instance_ports(instance: int) -> list[tuple[int, int]]:
    """(socket type, port) that PX4 SITL instance N binds or is reached on: the simulator's
    TCP 4560+N (ours), and PX4's UDP 18570+N (GCS link), 14580+N (API link), 14280+N
    (payload), 13030+N (gimbal) (etc/init.d-posix/px4-rc.mavlink), and the API link's remote
    14540+N (the companion's)."""
    import socket

    return [(socket.SOCK_STREAM, 4560 + instance)] + [
        (socket.SOCK_DGRAM, base + instance) for base in (18570, 14580, 14280, 13030, 14540)]


def instance_free(instance: int) -> bool:
    """Every port of PX4 instance N can be bound on 127.0.0.1 now."""
    import socket

    for kind, port in instance_ports(instance):
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                return False
    return True


def free_instance(first: int = 0, last: int = 99) -> int:
    """The first PX4 instance number in [first, last] whose ports are all free."""
    for n in range(first, last + 1):
        if instance_free(n):
            return n
    raise ConfigError(f"no free PX4 instance in {first}..{last} (ports 4560+N, 14540+N, "
                      f"14580+N, 18570+N in use)")


def default_run_dir(root: Path = Path("runs")) -> Path:
    """runs/px4-YYYYmmdd-HHMMSS[-n] (fresh), absolute (`root` relative to the current
    directory)."""
    base = absolute(root) / datetime.now().strftime("px4-%Y%m%d-%H%M%S")
    path, n = base, 1
    while path.exists():
        n += 1
        path = Path(f"{base}-{n}")
    return path


class Px4Launcher:
    """Runs the plant (thread) and PX4 (child process) until either ends or `stop()`."""

    def __init__(self, build: Px4Build, airframe: Any, plant_config: PlantConfig, *,
                 instance: int = 0, run_dir: Path | None = None, console: TextIO | None = None,
                 events: EventLog | None = None, echo_events: bool = True,
                 stop_timeout: float = 10.0, exit_grace: float = 5.0,
                 plant_log_dir: Path | None = None, swarm: Any = None) -> None:
        self.swarm = swarm  # a sim.swarm_plant.SwarmConfig: N vehicles, N PX4 instances
        self.vehicles = 1 if swarm is None else swarm.vehicles
        if not 0 <= instance <= 255 or instance + self.vehicles - 1 > 255:
            raise ConfigError(f"--instance must be in [0, {256 - self.vehicles}], got "
                              f"{instance}")
        self.build = build
        self.airframe = airframe
        self.instance = instance
        # Absolute: PX4 runs in <run>/rootfs and is handed paths inside the run directory.
        self.run_dir = absolute(run_dir) if run_dir is not None else default_run_dir()
        if self.run_dir.exists() and any(self.run_dir.iterdir()):
            raise ConfigError(f"--run-dir {self.run_dir} is not empty (each run needs a "
                              f"fresh directory)")
        self.ids = Px4Ids.from_airframe(airframe)
        plant_config.port = 4560 + instance
        self.plant_log_dir = plant_config.log_dir = (absolute(plant_log_dir) if plant_log_dir
                                                     else self.run_dir)
        plant_config.once = True
        self.plant_config = plant_config
        self.console = console
        self._events = events
        self.echo_events = echo_events
        self.stop_timeout = stop_timeout
        self.exit_grace = exit_grace  # s PX4 may take to exit after it closed the link
        self._stop = threading.Event()
        self.proc: subprocess.Popen | None = None  # the first PX4
        self.procs: list[subprocess.Popen] = []  # every PX4 (instance + i)
        self.runner: Any = None  # PlantRunner, or SwarmPlant for several vehicles
        self.returncode: int | None = None

    def stop(self) -> None:
        """Ask `run` to stop both (thread-safe)."""
        self._stop.set()

    def prepare(self) -> tuple[Path, Path]:
        """Create the run directory and overlay; returns (etc overlay, rootfs)."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        etc = self.run_dir / "etc"
        c = self.plant_config
        self.positioning = positioning_for_world(c.world)
        files = airframe_files(self.airframe, self.positioning, c.mocap)
        hidden = make_overlay(self.build.etc, files, etc)
        rootfs = self.run_dir / "rootfs"
        rootfs.mkdir()
        for i in range(1, self.vehicles):
            (self.run_dir / f"rootfs-{i}").mkdir()
        if hidden and self._events is not None:
            self._events.emit("warning", f"build airframes {hidden} use our airframe ID; "
                                         f"hidden in this run's overlay")
        return etc, rootfs

    def run(self) -> int:
        """Start plant and PX4, wait, stop both; returns PX4's exit code (0 when we stopped
        it on request)."""
        etc, rootfs = self.prepare()
        own_events = self._events is None
        self.plant_log_dir.mkdir(parents=True, exist_ok=True)
        events = self._events or EventLog(self.plant_log_dir / "events.log",
                                          echo=sys.stderr if self.echo_events else None)
        self._events = events
        try:
            if self.swarm is None:
                self.runner = runner = PlantRunner(self.airframe, self.plant_config, events)
            else:
                from octo_sitl.sim.swarm_plant import SwarmPlant

                self.runner = runner = SwarmPlant(
                    self.airframe, self.plant_config, self.swarm, events,
                    echo=sys.stderr if self.echo_events else None)
            runner.open()
        except BaseException:
            if own_events:
                events.close()
                self._events = None
            raise
        plant_exit: list[int] = []
        plant_thread = threading.Thread(target=lambda: plant_exit.append(runner.serve()),
                                        name="octo-sitl-plant", daemon=True)
        plant_thread.start()
        env = px4_environment(dict(os.environ), self.ids.sitl_autostart,
                              self.plant_config.speed)
        log_path = self.run_dir / "px4.log"
        if self.positioning != "gps":
            events.emit("px4", f"EKF2 positioning {self.positioning} (from the world; "
                               f"the airframe's .post file in {etc})")
        forwards = []
        sched = px4_sched(self.vehicles)
        if sched != "px4":
            events.emit("px4", f"PX4 scheduled {sched} (SCHED_{sched.upper()}, no real-time "
                               f"priorities; {PX4_SCHED_ENV}=px4 for PX4's own)")
        stale = kill_leftovers(range(self.instance, self.instance + self.vehicles))
        if stale:
            events.emit("warning", f"killed what an earlier PX4 of these instances left "
                                   f"running (process groups {stale}: sim/px4_leftovers.py)")
        for i in range(self.vehicles):
            fs = rootfs if i == 0 else self.run_dir / f"rootfs-{i}"
            console = log_path if i == 0 else self.run_dir / f"px4-{i}.log"
            argv = px4_argv(self.build, self.instance + i, fs, etc)
            events.emit("px4", f"starting PX4: PX4_SYS_AUTOSTART={self.ids.sitl_autostart} "
                               f"{' '.join(argv)} (console -> {console})")
            try:
                p = subprocess.Popen(
                    argv, cwd=fs, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                    stderr=subprocess.STDOUT, start_new_session=True,
                    preexec_fn=_px4_preexec(sched))
            except OSError as e:
                for q in self.procs:
                    self._stop_px4(q)
                runner.stop()
                plant_thread.join(10.0)
                if own_events:
                    events.close()
                    self._events = None
                raise ConfigError(f"--px4-build: cannot start {self.build.binary}: "
                                  f"{e.strerror or e}") from None
            self.procs.append(p)
            forwards.append(threading.Thread(target=self._forward, args=(p, console),
                                             daemon=True))
            forwards[-1].start()
        self.proc = self.procs[0]
        requested = False
        try:
            while True:
                if self._stop.wait(0.1):
                    requested = True
                    break
                if any(p.poll() is not None for p in self.procs):
                    break
                if not plant_thread.is_alive():  # PX4 closed the link: let it exit itself
                    try:
                        for p in self.procs:
                            p.wait(self.exit_grace)
                    except subprocess.TimeoutExpired:
                        requested = True  # a PX4 without its simulator is of no use
                    break
        except KeyboardInterrupt:
            requested = True
        finally:
            codes = self._stop_all(self.procs)
            code = next((c for c in codes if c != 0), 0)
            runner.stop()
            plant_thread.join(10.0)
            for f in forwards:
                f.join(5.0)
            tail = ""
            if code != 0 and not requested and log_path.is_file():
                lines = log_path.read_text(errors="replace").strip().splitlines()[-5:]
                tail = "; last console lines: " + " | ".join(lines) if lines else ""
            events.emit("px4", f"PX4 exited with code {code}; logs in {self.run_dir}{tail}"
                        if len(codes) == 1 else
                        f"PX4 instances exited with codes {codes}; logs in {self.run_dir}{tail}")
            if own_events:
                events.close()
                self._events = None
        self.returncode = code
        if plant_exit and plant_exit[0] != 0:
            return plant_exit[0]
        return 0 if requested else code

    def _stop_all(self, procs: list[subprocess.Popen]) -> list[int]:
        """`_stop_px4` for every PX4 at once (each stage's signal to all, then the waits)."""
        if len(procs) == 1:
            return [self._stop_px4(procs[0])]
        for sig, wait in ((signal.SIGINT, self.stop_timeout), (signal.SIGTERM, 5.0),
                          (signal.SIGKILL, 5.0)):
            running = [p for p in procs if p.poll() is None]
            for p in running:
                try:
                    os.killpg(p.pid, sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + wait
            for p in running:
                try:
                    p.wait(max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
        codes = [p.wait() for p in procs]
        for p in procs:
            _kill_leftovers(p)
        return codes

    def _stop_px4(self, proc: subprocess.Popen) -> int:
        """SIGINT, then SIGTERM, then SIGKILL to PX4's own process group; what is left of the
        group after PX4 exits is killed too."""
        try:
            return self._signal_px4(proc)
        finally:
            _kill_leftovers(proc)

    def _signal_px4(self, proc: subprocess.Popen) -> int:
        if proc.poll() is not None:
            return proc.returncode
        for sig, wait in ((signal.SIGINT, self.stop_timeout), (signal.SIGTERM, 5.0),
                          (signal.SIGKILL, 5.0)):
            try:
                os.killpg(proc.pid, sig)
            except ProcessLookupError:
                break
            try:
                return proc.wait(wait)
            except subprocess.TimeoutExpired:
                continue
        return proc.wait()

    def _forward(self, proc: subprocess.Popen, log_path: Path) -> None:
        """Copy PX4's console to px4.log (and to `console` when given)."""
        assert proc.stdout is not None
        with open(log_path, "wb") as f:
            for line in iter(proc.stdout.readline, b""):
                f.write(line)
                f.flush()
                if self.console is not None:
                    self.console.write(line.decode(errors="replace"))
                    self.console.flush()
        proc.stdout.close()


def _kill_leftovers(proc: subprocess.Popen) -> None:
    """SIGKILL what is left of an exited PX4's process group (its session: a `px4-param`
    client of its start-up script outlived a PX4 that exited by itself, blocked for good)."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass


PX4_SCHED_ENV = "OCTO_SITL_PX4_SCHED"  # PX4's Linux scheduling: "batch", "normal" or "px4"
_PR_CAPBSET_DROP, _CAP_SYS_NICE = 24, 23  # linux/prctl.h, linux/capability.h


def px4_sched(vehicles: int) -> str:
    """How PX4 is scheduled: "px4" (as PX4 chooses: run as root, its threads take SCHED_FIFO
    real-time priorities), "normal" or "batch" (PX4 without CAP_SYS_NICE, as for an
    unprivileged user: its threads fall back to the inherited policy, SCHED_OTHER or
    SCHED_BATCH). Default "px4" (on a loaded host PX4's real-time threads win the CPU
    from other jobs; with them demoted 4 PX4 flew slower: docs/swarm.md); the environment
    variable OCTO_SITL_PX4_SCHED chooses another (`vehicles`: for a future default)."""
    del vehicles
    choice = os.environ.get(PX4_SCHED_ENV, "").strip().lower()
    return choice if choice in ("batch", "normal", "px4") else "px4"


def _px4_preexec(sched: str):
    """PX4's preexec_fn: `_die_with_parent`'s; unless `sched` is "px4", CAP_SYS_NICE
    dropped from the capability bounding set (so PX4's SCHED_FIFO threads are refused and
    PX4 creates them with the inherited policy: platforms/posix/src/px4/common/tasks.cpp,
    px4_task_spawn_cmd retries pthread_create without attributes on EPERM) and the policy
    set: SCHED_BATCH (a woken batch task does not preempt the running one) or SCHED_OTHER.
    Linux only; the libc function is looked up before the fork."""
    die = _die_with_parent()
    if sched == "px4" or not sys.platform.startswith("linux"):
        return die
    import ctypes

    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return die
    policy = os.SCHED_BATCH if sched == "batch" else os.SCHED_OTHER
    param = os.sched_param(0)

    def preexec() -> None:
        if die is not None:
            die()
        prctl(_PR_CAPBSET_DROP, _CAP_SYS_NICE, 0, 0, 0)  # fails harmlessly unprivileged
        os.sched_setscheduler(0, policy, param)

    return preexec


def _die_with_parent():
    """A preexec_fn asking Linux to send PX4 SIGKILL when the thread that starts it ends (a
    launcher killed with SIGKILL cannot stop PX4, which runs in its own process group and
    would keep its ports: seen after a SIGKILL of `octo-sitl px4`). SIGKILL, not SIGTERM:
    the plant runs in the launcher, and PX4 without its simulator cannot shut down (in
    lockstep its clock stops; during start-up it waits for the first HIL_SENSOR and never
    reads the SIGTERM it caught: measured, it lived on). Only from the main thread
    (the death signal follows the parent thread) and only on Linux; None elsewhere. The libc
    function is looked up before the fork, so the child only makes one system call."""
    if not sys.platform.startswith("linux") or \
            threading.current_thread() is not threading.main_thread():
        return None
    import ctypes

    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    pr_set_pdeathsig, sigkill = 1, int(signal.SIGKILL)

    def preexec() -> None:
        prctl(pr_set_pdeathsig, sigkill, 0, 0, 0)

    return preexec


def ignore_stop_requests() -> None:
    """SIGINT and SIGTERM ignored from now on (main thread only): the command is writing its
    logs and exiting by itself."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)


def install_sigterm_as_interrupt() -> None:
    """SIGTERM -> KeyboardInterrupt in the main thread (so `run` stops both cleanly)."""
    if threading.current_thread() is threading.main_thread():
        def _raise(signum, frame):  # noqa: ARG001
            raise KeyboardInterrupt
        signal.signal(signal.SIGTERM, _raise)
