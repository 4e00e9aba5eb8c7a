"""Test helpers for the real PX4 v1.15.4 SITL build (`../shared/px4/`).

Where the build comes from, first match:
1. `OCTO_SITL_PX4_BUILD` (a build directory with bin/px4 and etc/);
2. `<repo>/.px4/px4-sitl-v1.15.4` (git-ignored), unpacked here from
   `<repo>/../shared/px4/px4-sitl-*.tar.gz` on first use (under a file lock, so parallel test
   processes unpack it once).

Without a build the tests that need it skip with a one-line reason, unless
`OCTO_SITL_REQUIRE_PX4=1` (set by `.ci/run`): then a missing PX4 fails them.

`Px4Sitl` runs the user's command, `octo-sitl px4 --px4-build DIR --instance N --run-dir D`,
as a child process in its own process group, on a PX4 instance number nobody else on this
machine holds (a lock file per instance, and its TCP/UDP ports checked free), so several test
runs (worktrees, CI) can fly at once. `stop()` sends SIGINT (the command stops PX4 and the
plant), then SIGKILL to the group after a grace period: no process or port is left behind.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import signal
import subprocess
import sys
import tarfile
import time
from pathlib import Path

import pytest

from octo_sitl.sim.px4_launcher import instance_free
from octo_sitl.sim.px4_leftovers import kill_leftovers

REPO = Path(__file__).resolve().parents[1]
ARCHIVE_GLOB = "px4-sitl-*.tar.gz"
UNPACKED = REPO / ".px4"
LOCK_DIR = Path(os.environ.get("TMPDIR", "/tmp"))


def _shared_archive() -> Path | None:
    shared = REPO.parent / "shared" / "px4"
    found = sorted(shared.glob(ARCHIVE_GLOB)) if shared.is_dir() else []
    return found[-1] if found else None


def _is_build(path: Path) -> bool:
    return (path / "bin" / "px4").is_file() and (path / "etc" / "init.d-posix" / "rcS").is_file()


def find_px4_build() -> tuple[Path | None, str]:
    """(build directory, '') or (None, why there is none)."""
    env = os.environ.get("OCTO_SITL_PX4_BUILD")
    if env:
        p = Path(env).expanduser()
        return (p, "") if _is_build(p) else (None, f"OCTO_SITL_PX4_BUILD={env} is not a PX4 "
                                                   f"SITL build (no bin/px4, etc/)")
    for p in sorted(UNPACKED.glob("px4-sitl-*")):
        if _is_build(p):
            return p, ""
    archive = _shared_archive()
    if archive is None:
        return None, (f"no PX4 SITL build: set OCTO_SITL_PX4_BUILD or put {ARCHIVE_GLOB} in "
                      f"{REPO.parent / 'shared' / 'px4'}")
    UNPACKED.mkdir(exist_ok=True)
    with open(UNPACKED / ".unpack.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        for p in sorted(UNPACKED.glob("px4-sitl-*")):
            if _is_build(p):
                return p, ""
        tmp = UNPACKED / f".unpacking-{os.getpid()}"
        with tarfile.open(archive) as tar:
            tar.extractall(tmp, filter="tar")
        for entry in tmp.iterdir():
            entry.rename(UNPACKED / entry.name)
        tmp.rmdir()
    for p in sorted(UNPACKED.glob("px4-sitl-*")):
        if _is_build(p):
            return p, ""
    return None, f"{archive} did not unpack to a PX4 build under {UNPACKED}"


def require(found: Path | None, why: str) -> Path:
    """`found`, or skip (fail when OCTO_SITL_REQUIRE_PX4=1) with the one-line reason `why`:
    for the third-party parts the PX4 tests run (the PX4 build, MAVSDK's examples)."""
    if found is None:
        if os.environ.get("OCTO_SITL_REQUIRE_PX4") == "1":
            pytest.fail(f"OCTO_SITL_REQUIRE_PX4=1 but {why}", pytrace=False)
        pytest.skip(why)
    return found


def require_px4_build() -> Path:
    """The build, or skip (fail when OCTO_SITL_REQUIRE_PX4=1) with a one-line reason."""
    return require(*find_px4_build())


@contextlib.contextmanager
def px4_instance(first: int = 1, last: int = 40):
    """Hold a PX4 instance number (1..40) whose ports are free; released on exit."""
    for n in range(first, last + 1):
        f = open(LOCK_DIR / f"octo-sitl-px4-instance-{n}.lock", "w")  # noqa: SIM115
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        if instance_free(n):
            try:
                yield n
            finally:
                f.close()
            return
        f.close()
    raise RuntimeError(f"no free PX4 instance in {first}..{last}")


class Px4Sitl:
    """`octo-sitl px4` (plant + real PX4) as a child process; use as a context manager."""

    def __init__(self, build: Path, run_dir: Path, instance: int, *, args: list[str] = (),
                 timeout: float = 120.0) -> None:
        self.build, self.run_dir, self.instance = build, run_dir, instance
        self.timeout = timeout
        self.argv = [str(Path(sys.executable).parent / "octo-sitl"), "px4", "--px4-build",
                     str(build),
                     "--instance", str(instance), "--run-dir", str(run_dir), "--quiet",
                     *args]
        self.proc: subprocess.Popen | None = None
        self.api_port = 14540 + instance

    def __enter__(self) -> Px4Sitl:
        self.stderr_path = self.run_dir.parent / f"{self.run_dir.name}.stderr"
        self._stderr = open(self.stderr_path, "wb")  # noqa: SIM115
        self.proc = subprocess.Popen(self.argv, cwd=REPO, stdin=subprocess.DEVNULL,
                                     stdout=self._stderr, stderr=subprocess.STDOUT,
                                     start_new_session=True)
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def console(self) -> str:
        p = self.run_dir / "px4.log"
        return p.read_text(errors="replace") if p.is_file() else ""

    def wait_console(self, text: str, timeout: float | None = None) -> None:
        """Wait (wall clock, bounded) until PX4's console shows `text`."""
        deadline = time.monotonic() + (timeout or self.timeout)
        while time.monotonic() < deadline:
            if text in self.console():
                return
            if self.proc is not None and self.proc.poll() is not None:
                raise AssertionError(f"`octo-sitl px4` exited with {self.proc.returncode} "
                                     f"before PX4 printed {text!r}: {self.tail()}")
            time.sleep(0.2)
        raise AssertionError(f"PX4 did not print {text!r} within {timeout or self.timeout} s: "
                             f"{self.tail()}")

    def tail(self, n: int = 15) -> str:
        lines = self.console().strip().splitlines()[-n:]
        err = self.stderr_path.read_text(errors="replace").strip().splitlines()[-5:] \
            if self.stderr_path.is_file() else []
        return " | ".join(lines + err)

    def stop(self, grace: float = 30.0) -> int | None:
        """SIGINT to the command (it stops PX4 and the plant), SIGKILL to the group after
        `grace` s. Returns the command's exit code."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGINT)
            try:
                self.proc.wait(grace)
            except subprocess.TimeoutExpired:
                pass
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.proc.pid, signal.SIGKILL)  # anything left in the group
        code = self.proc.wait(10.0)
        kill_leftovers([self.instance])  # PX4's start-up clients, if the command was killed
        self._stderr.close()
        return code


class OurSitl:
    """`octo-sitl plant` + `octo-sitl autopilot` as two child processes on the ports of PX4
    instance n (plant TCP 4560+n, API link to UDP 14540+n, local 14580+n / 18570+n), so the
    same client code flies our autopilot and real PX4. Context manager; cleans up like
    `Px4Sitl`."""

    def __init__(self, run_dir: Path, instance: int, *, plant_args: list[str] = (),
                 autopilot_args: list[str] = ()) -> None:
        exe = str(Path(sys.executable).parent / "octo-sitl")
        n = instance
        self.run_dir, self.instance, self.api_port = run_dir, n, 14540 + n
        self.argvs = [
            [exe, "plant", "--port", str(4560 + n), "--log-dir", str(run_dir / "plant"),
             "--once", "--quiet", *plant_args],
            [exe, "autopilot", "--plant-port", str(4560 + n), "--api-port", str(14540 + n),
             "--api-local-port", str(14580 + n), "--gcs-local-port", str(18570 + n),
             "--params", str(run_dir / "params.json"), "--log-dir",
             str(run_dir / "autopilot"), "--quiet", *autopilot_args]]
        self.procs: list[subprocess.Popen] = []

    def __enter__(self) -> OurSitl:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self._out = open(self.run_dir / "stderr.txt", "wb")  # noqa: SIM115
        for argv in self.argvs:
            self.procs.append(subprocess.Popen(argv, cwd=REPO, stdin=subprocess.DEVNULL,
                                               stdout=self._out, stderr=subprocess.STDOUT,
                                               start_new_session=True))
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def tail(self, n: int = 15) -> str:
        p = self.run_dir / "stderr.txt"
        return " | ".join(p.read_text(errors="replace").strip().splitlines()[-n:]) \
            if p.is_file() else ""

    def stop(self, grace: float = 15.0) -> list[int]:
        """SIGINT to the autopilot then the plant, SIGKILL to their groups after `grace`."""
        codes = []
        for proc in reversed(self.procs):
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGINT)
                try:
                    proc.wait(grace)
                except subprocess.TimeoutExpired:
                    pass
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            codes.append(proc.wait(10.0))
        self.procs.clear()
        if hasattr(self, "_out"):
            self._out.close()
        return codes
