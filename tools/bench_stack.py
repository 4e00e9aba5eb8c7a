"""Benchmark `octo-sitl stack`: how fast the three-process deterministic stack flies.

Runs `octo-sitl stack --no-noise --no-figures --out <tmp>` (plant, fake autopilot and companion
as separate processes in lockstep over loopback) and prints, per run, the flight phase (from
arming to the end of the scenario, as the companion measures it: the "scenario done at t = ...
(... s wall)" line of <out>/companion.out, so process start-up, imports and log writing are
excluded): sim seconds, wall seconds, real-time factor and lockstep steps per second (4 ms
steps), and the wall time of the whole command (start-up, the landing after the scenario and
the logs included) with its real-time factor (scenario sim time / whole wall time), and
where the whole command's wall time went (start-up, to arming, flight, landing, logs and
stopping, from the processes' events.log stamps). With several runs it also prints the best
and the median.

    .venv/bin/python tools/bench_stack.py [--runs 3] [--noise] [--duration S] [--keep DIR]
        [--profile DIR] [-- extra stack options]

--noise adds a run set with sensor noise on (the stack's default); --profile DIR runs the three
processes under cProfile (DIR/plant.prof, autopilot.prof, companion.prof; much slower).
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

STEP_S = 0.004  # lockstep period (250 Hz)
_DONE = re.compile(r"scenario done at t = ([0-9.]+) s \(([0-9.]+) s wall\)")


def run_once(out: Path, noise: bool, extra: list[str], profile: Path | None) -> dict:
    """One `octo-sitl stack` run into `out`; the flight figures parsed from its logs."""
    cmd = [sys.executable, "-m", "octo_sitl.cli", "stack", "--no-figures", "--out", str(out),
           *extra]
    if not noise:
        cmd.insert(4, "--no-noise")
    env = dict(os.environ)
    if profile is not None:
        profile.mkdir(parents=True, exist_ok=True)
        env["OCTO_SITL_PROFILE_DIR"] = str(profile)
    epoch0 = time.time()
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, env=env)
    total = time.perf_counter() - t0
    if res.returncode != 0:
        raise SystemExit(f"bench_stack: the stack failed (exit {res.returncode}):\n"
                         f"{res.stdout}{res.stderr}")
    text = (out / "companion.out").read_text()
    m = _DONE.search(text)
    if m is None:
        raise SystemExit(f"bench_stack: no 'scenario done' line in {out / 'companion.out'}")
    sim, wall = float(m.group(1)), float(m.group(2))
    cpu = re.search(r"lockstep on CPU (\d+)", res.stdout)
    return {"sim": sim, "wall": wall, "rtf": sim / wall, "steps_s": sim / STEP_S / wall,
            "total": total, "whole": sim / total,
            "cpu": f"CPU {cpu.group(1)}" if cpu else "no CPU pinning",
            **phases(out, epoch0, wall, total)}


def _stamp(events_log: Path, pattern: str, epoch0: float) -> float | None:
    """Wall seconds after `epoch0` of the first events.log line matching `pattern`."""
    try:
        for line in events_log.read_text().splitlines():
            if re.search(pattern, line):
                return datetime.fromisoformat(line.split(" ", 1)[0]).timestamp() - epoch0
    except (OSError, ValueError):
        pass
    return None


def phases(out: Path, epoch0: float, flight: float, total: float) -> dict:
    """Where the whole command's time went, from the plant's and autopilot's events.log
    (wall stamps, ms): start-up (to the autopilot connected to the plant), to arming, the
    flight (the companion's own timing), the landing (to the autopilot's disarm) and the
    wrap-up (logs, stopping, the truth merge). Empty when a stamp is missing."""
    ap = out / "autopilot" / "events.log"
    up = _stamp(ap, r"connected to the simulator", epoch0)
    armed = _stamp(ap, r"\] Armed", epoch0)
    disarmed = _stamp(ap, r"\] Disarmed", epoch0)
    if None in (up, armed, disarmed):
        return {}
    done = armed + flight
    return {"p_start": up, "p_arm": armed - up, "p_flight": flight,
            "p_land": max(0.0, disarmed - done), "p_wrap": total - max(disarmed, done)}


_PHASES = (("p_start", "start-up"), ("p_arm", "to arming"), ("p_flight", "flight"),
           ("p_land", "landing"), ("p_wrap", "logs, stop and merge"))


def _line(label: str, r: dict) -> str:
    text = (f"{label:>8}: flight {r['sim']:.2f} s sim in {r['wall']:.2f} s wall = "
            f"{r['rtf']:5.2f}x real time, {r['steps_s']:6.0f} steps/s; whole command "
            f"{r['total']:.2f} s wall = {r['whole']:5.2f}x real time (start-up, landing and "
            f"logs included)" + (f" ({r['cpu']})" if "cpu" in r else ""))
    if all(k in r for k, _ in _PHASES):
        text += "\n" + " " * 10 + "wall: " + ", ".join(f"{name} {r[k]:.2f} s"
                                                      for k, name in _PHASES)
    return text


def bench(noise: bool, runs: int, root: Path, extra: list[str], profile: Path | None) -> None:
    name = "noise" if noise else "no-noise"
    print(f"octo-sitl stack {'(sensor noise on)' if noise else '--no-noise'}"
          f"{' ' + ' '.join(extra) if extra else ''}:")
    results = []
    for k in range(runs):
        r = run_once(root / f"{name}-{k + 1}", noise, extra, profile)
        results.append(r)
        print(_line(f"run {k + 1}", r), flush=True)
    if runs > 1:
        best = min(results, key=lambda r: r["wall"])
        print(_line("best", best))
        keys = [k for k in best if k != "cpu" and all(k in r for r in results)]
        med = {key: statistics.median(r[key] for r in results) for key in keys}
        med["rtf"] = med["sim"] / med["wall"]
        med["whole"] = med["sim"] / med["total"]
        med["steps_s"] = med["sim"] / STEP_S / med["wall"]
        print(_line("median", med))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=3, help="runs per configuration (default 3)")
    p.add_argument("--noise", action="store_true", help="also run with sensor noise on")
    p.add_argument("--duration", type=float, help="scenario duration, s (default the paper's)")
    p.add_argument("--keep", metavar="DIR", help="keep the run folders here")
    p.add_argument("--profile", metavar="DIR", help="cProfile the three processes into DIR")
    p.add_argument("extra", nargs="*", help="more `octo-sitl stack` options (after --)")
    a = p.parse_args(argv)
    extra = list(a.extra)
    if a.duration is not None:
        extra += ["--duration", str(a.duration)]
    try:
        load = os.getloadavg()[0]
        if load > 0.5:
            print(f"bench_stack: note: load average {load:.2f} before the runs (other work on "
                  f"the machine slows the lockstep chain)", file=sys.stderr)
    except OSError:
        pass
    if os.environ.get("PYTHONDONTWRITEBYTECODE"):
        print("bench_stack: note: PYTHONDONTWRITEBYTECODE is set: the stack compiles its ~65 "
              "modules from source at every start (about 0.08 s more start-up than with "
              "Python's bytecode cache)", file=sys.stderr)
    profile = Path(a.profile).resolve() if a.profile else None
    with tempfile.TemporaryDirectory(prefix="bench_stack-") as tmp:
        root = Path(a.keep) if a.keep else Path(tmp)
        root.mkdir(parents=True, exist_ok=True)
        bench(False, a.runs, root, extra, profile)
        if a.noise:
            bench(True, a.runs, root, extra, profile)
    return 0


if __name__ == "__main__":
    sys.exit(main())
