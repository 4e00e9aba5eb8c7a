"""The child processes of `octo-sitl stack`: start each as an `octo-sitl` command in its own
session with its output in a file, watch them, stop them.

On Linux a child is forked from the stack process after it imported, once, the modules all
children run (numpy, numba, pymavlink, the plant, the autopilot, the companion) and loaded
numba's CPU target: three interpreters each doing that cost about 1.2 s of CPU apiece at
every start, on the two CPUs they share (measured: cProfile of `octo-sitl plant`). Where
fork is not safe (another Python thread in this process, not Linux) or a profile is asked for
(OCTO_SITL_PROFILE_DIR), each child is a new interpreter (`python -m octo_sitl.cli ...`).
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

PROFILE_ENV = "OCTO_SITL_PROFILE_DIR"  # tools/bench_stack.py --profile: cProfile each child


class Child:
    """One child process: its name, its output file and the process (forked or spawned)."""

    def __init__(self, name: str, log: Path, popen: subprocess.Popen | None = None,
                 process: multiprocessing.process.BaseProcess | None = None) -> None:
        self.name, self.log, self._popen, self._process = name, log, popen, process

    @property
    def pid(self) -> int:
        return self._popen.pid if self._popen is not None else self._process.pid

    def poll(self) -> int | None:
        """The exit code (negative: killed by that signal), None while it runs."""
        if self._popen is not None:
            return self._popen.poll()
        return self._process.exitcode

    def wait(self, timeout: float) -> int | None:
        """Wait up to `timeout` s for it to exit; its exit code, None if it still runs."""
        if self._popen is not None:
            try:
                return self._popen.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                return None
        self._process.join(timeout)
        return self._process.exitcode


def can_fork() -> bool:
    """Whether children are forked (see the module docstring)."""
    return (sys.platform.startswith("linux") and threading.active_count() == 1
            and not os.environ.get(PROFILE_ENV))


def preload(roles: set[str]) -> None:
    """Import, in this process, the modules of the children to be forked ("plant",
    "autopilot", "companion"), and numba's CPU target, so that each child starts with them
    loaded."""
    from octo_sitl._numba_prime import prime

    prime()
    if "plant" in roles:
        import octo_sitl.sim.plant_runner  # noqa: F401
    if "autopilot" in roles:
        import octo_sitl.sim.autopilot_runner  # noqa: F401
    if "companion" in roles:
        import octo_sitl.mavlink.offboard_client  # noqa: F401
        import octo_sitl.sim.companion  # noqa: F401


def start(name: str, argv: list[str], out: Path, env: dict[str, str], fork: bool) -> Child:
    """Run `octo-sitl <argv>` as child `name` with environment `env`, in a new session (its
    own process group), stdin from /dev/null, stdout and stderr to `out`/<name>.out."""
    log = out / f"{name}.out"
    if fork:
        process = multiprocessing.get_context("fork").Process(
            target=_forked_main, args=(argv, log, env), name=f"octo-sitl {name}")
        process.start()
        return Child(name, log, process=process)
    with open(log, "w") as f:
        profile = os.environ.get(PROFILE_ENV)
        prefix = ["-m", "cProfile", "-o", str(Path(profile) / f"{name}.prof")] if profile else []
        popen = subprocess.Popen([sys.executable, *prefix, "-m", "octo_sitl.cli", *argv],
                                 stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                 start_new_session=True, env=env)
    return Child(name, log, popen=popen)


def _forked_main(argv: list[str], log: Path, env: dict[str, str]) -> None:
    """The forked child: what `python -m octo_sitl.cli <argv>` would do, set up as
    subprocess.Popen(start_new_session=True, stdout=log, stderr=STDOUT, env=env) would, and
    named as that command is in `ps` and /proc/<pid>/cmdline."""
    from setproctitle import setproctitle

    os.setsid()
    setproctitle(" ".join([sys.executable, "-m", "octo_sitl.cli", *argv]))
    fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    os.environ.clear()
    os.environ.update(env)
    from octo_sitl.cli import main

    try:
        code = main(argv)
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
    sys.exit(code)


def stop(children: list[Child], grace: float = 5.0) -> None:
    """SIGINT, then SIGTERM, then SIGKILL, each child's process group, `grace` s apart; wait
    for all."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        alive = [c for c in children if c.poll() is None]
        if not alive:
            return
        for c in alive:
            try:
                os.killpg(c.pid, sig)
            except ProcessLookupError:  # a forked child not yet in its own session
                try:
                    os.kill(c.pid, sig)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + grace
        for c in alive:
            c.wait(max(0.0, deadline - time.monotonic()))
