"""Benchmark `octo-sitl stack --vehicles N`: N vehicles, each its own autopilot and companion.

Runs `octo-sitl stack --vehicles N [--autopilot octo|px4] --out <dir> [extra]` once per run
and prints, per run: the exit code, the whole command's wall time, the flight's sim time (the
scenario from the common arming to its end, as the longest vehicle's log shows it; the
landing after it is not counted), the real-time factor (that sim time / the whole wall
time: start-up, the 5 s to the common start, the landing and the logs included), each
vehicle's truth RMSE to its slot (3-D), the minimum separation against the formation's limit,
collisions and whether every vehicle landed and disarmed; with two runs and our autopilot,
whether the two runs logged identical per-vehicle truth (same seed). With --cpu, the CPU
budget of one run: each process's CPU seconds (utime + stime from /proc/<pid>/stat, sampled
every 0.25 s until it exits) per second of the plant's sim time (boot to end) and per wall s,
for the whole command and for the flight alone (companion 0's "armed" to "scenario done").

    .venv/bin/python tools/bench_swarm_stack.py [--vehicles 8] [--runs 2] [--autopilot octo]
        [--keep DIR] [--cpu] [-- extra stack options, e.g. --world room --seed 3]

With --autopilot px4 pass --px4-build PATH (real time: the real-time factor is then how well
the host kept up, and `--world room` the issue's motion-capture target).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

TICK = os.sysconf("SC_CLK_TCK")


def _stat(pid: int) -> tuple[int, float] | None:
    """(parent pid, CPU s of the process itself: utime + stime) from /proc/<pid>/stat."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2:].split()
    return int(fields[1]), (int(fields[11]) + int(fields[12])) / TICK


def _label(pid: int) -> str:
    """A process's role from its command line: px4-<instance>, companion-<slot>, the px4
    command (the plant and the PX4 launcher), the stack, or its program name."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return "?"
    words = [a.decode(errors="replace") for a in argv if a]
    line = " ".join(words)
    if words and words[0].endswith("/px4") and "-i" in words:
        return f"px4-{words[words.index('-i') + 1]}"
    if " companion " in f" {line} ":
        m = re.search(r"--slot (\d+)", line)
        return f"companion-{m.group(1) if m else '?'}"
    for role in ("px4", "plant", "stack"):
        if re.search(rf"octo_sitl\.cli {role}\b|octo-sitl {role}\b", line):
            return {"px4": "plant+launcher (px4 cmd)"}.get(role, role)
    return Path(words[0]).name if words else "?"


class CpuSampler(threading.Thread):
    """CPU seconds of every descendant of `root` (cumulative, last value seen per pid), and
    a snapshot of them when companion 0 says "armed" and when it says "scenario done"
    (the flight: `out`/companion-0.out)."""

    def __init__(self, root: int, out: Path, period: float = 0.25) -> None:
        super().__init__(daemon=True)
        self.root, self.period, self.comp0 = root, period, out / "companion-0.out"
        self.cpu: dict[int, float] = {}
        self.labels: dict[int, str] = {}
        self.marks: dict[str, tuple[float, dict[int, float]]] = {}
        self.done = threading.Event()

    def _mark(self) -> None:
        if len(self.marks) == 2:
            return
        try:
            text = self.comp0.read_text(errors="replace")
        except OSError:
            return
        for key, line in (("armed", "companion: armed"), ("done", "scenario done at")):
            if key not in self.marks and line in text:
                self.marks[key] = (time.perf_counter(), dict(self.cpu))

    def run(self) -> None:
        while not self.done.is_set():
            parents = {}
            for d in os.listdir("/proc"):
                if d.isdigit():
                    st = _stat(int(d))
                    if st is not None:
                        parents[int(d)] = st
            tree, grew = {self.root}, True
            while grew:
                new = {p for p, (pp, _) in parents.items() if pp in tree} - tree
                tree |= new
                grew = bool(new)
            for p in tree:
                if p in parents:
                    self.cpu[p] = parents[p][1]
                    # a forked child has the stack's command line until it names itself
                    if self.labels.get(p, "?") in ("?", "stack") and p != self.root:
                        self.labels[p] = _label(p)
                    self.labels.setdefault(p, _label(p))
            self._mark()
            self.done.wait(self.period)

    def by_role(self, cpu: dict[int, float] | None = None,
                since: dict[int, float] | None = None) -> dict[str, float]:
        """CPU s per role (of `cpu`, less `since`; default: the whole run)."""
        out: dict[str, float] = {}
        for p, c in (self.cpu if cpu is None else cpu).items():
            role = self.labels.get(p, "?")
            out[role] = out.get(role, 0.0) + c - (since or {}).get(p, 0.0)
        return out

    def flight(self) -> tuple[float, dict[str, float]] | None:
        """(wall s, CPU s per role) from companion 0's arming to its scenario's end."""
        if len(self.marks) < 2:
            return None
        (w0, c0), (w1, c1) = self.marks["armed"], self.marks["done"]
        return w1 - w0, self.by_role(c1, c0)


def run_once(out: Path, vehicles: int, autopilot: str, extra: list[str],
             cpu: bool = False) -> dict:
    """One stack run into `out`; its figures from swarm.json and the companions' metrics
    (with `cpu`, "cpu_s": CPU seconds per role)."""
    cmd = [sys.executable, "-m", "octo_sitl.cli", "stack", "--vehicles", str(vehicles),
           "--autopilot", autopilot, "--no-figures", "--out", str(out), *extra]
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sampler = CpuSampler(proc.pid, out) if cpu else None
    if sampler is not None:
        sampler.start()
    stdout, stderr = proc.communicate()
    wall = time.perf_counter() - t0
    fig = {"code": proc.returncode, "wall_s": wall, "tail": stdout[-2000:] + stderr[-2000:],
           "load": (load0, os.getloadavg()[0])}
    if sampler is not None:
        sampler.done.set()
        sampler.join()
        fig["cpu_s"] = sampler.by_role()
        fig["flight_cpu"] = sampler.flight()
    fig["timing"] = [line.split(" timing: ", 1)[1].strip()
                     for ev in sorted(out.glob("**/events.log"))
                     for line in ev.read_text(errors="replace").splitlines()
                     if " timing: " in line]
    try:
        sw = json.loads((out / "swarm.json").read_text())
    except (OSError, ValueError):
        return fig
    landed = []
    for i in range(vehicles):
        comp = json.loads((out / f"vehicle-{i}" / "companion" / "metrics.json").read_text())
        landed.append(bool(comp["run"]["landed"]) and not comp["run"]["failure"])
    sim = max(v["simulated_s"] for v in sw["per_vehicle"])
    walls = []  # each companion's own figure: "scenario done at t = S s (W s wall)"
    for i in range(vehicles):
        m = re.search(r"scenario done at t = ([0-9.]+) s \(([0-9.]+) s wall\)",
                      (out / f"companion-{i}.out").read_text(errors="replace")
                      if (out / f"companion-{i}.out").is_file() else "")
        if m:
            walls.append(float(m.group(1)) / float(m.group(2)))
    fig["flight_rt"] = min(walls) if walls else None
    truth = out / "vehicle-0" / "plant" / "log.csv"
    if truth.is_file():  # the plant's whole sim time (boot to end), for the CPU budget
        last = truth.read_text().rstrip().rsplit("\n", 1)[-1]
        fig["plant_sim_s"] = float(last.split(",")[0])
    fig.update(rmse_cm=[round(v["slot_rmse_m"]["3d"] * 100, 2) for v in sw["per_vehicle"]],
               min_sep_m=sw["min_separation"]["distance_m"],
               limit_m=sw["min_separation_limit_m"], collisions=len(sw["collisions"]),
               contacts=sw["contacts"], landed=all(landed), flight_sim_s=sim,
               realtime_factor=sim / wall)
    return fig


def print_budget(f: dict) -> None:
    """The CPU budget tables of one run: the whole command, then the flight alone."""
    tables = [("the whole command", f.get("plant_sim_s") or f["flight_sim_s"], f["wall_s"],
               f["cpu_s"])]
    if f.get("flight_cpu"):
        tables.append(("the flight (companion 0: armed to scenario done)", f["flight_sim_s"],
                       *f["flight_cpu"]))
    for what, sim, wall, cpu in tables:
        print(f"CPU budget of {what}: {sim:.1f} s of sim time, {wall:.1f} s wall")
        print(f"  {'process':28s} {'CPU s':>8s} {'CPU s/sim s':>12s} {'CPU s/wall s':>13s}")
        rows = sorted(((n, c) for n, c in cpu.items() if c >= 0.05), key=lambda kv: -kv[1])
        for name, c in rows:
            print(f"  {name:28s} {c:8.1f} {c / sim:12.3f} {c / wall:13.3f}")
        px4 = sum(c for n, c in rows if n.startswith("px4-"))
        total = sum(c for _, c in cpu.items())
        for name, c in (("all PX4 instances", px4), ("total", total)):
            print(f"  {name:28s} {c:8.1f} {c / sim:12.3f} {c / wall:13.3f}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--vehicles", type=int, default=8)
    p.add_argument("--runs", type=int, default=2)
    p.add_argument("--autopilot", choices=("octo", "px4"), default="octo")
    p.add_argument("--keep", metavar="DIR", help="keep the run folders here")
    p.add_argument("--cpu", action="store_true", help="print each process's CPU budget")
    p.add_argument("extra", nargs="*", help="extra stack options (after --)")
    a = p.parse_args(argv)
    root = Path(a.keep) if a.keep else Path(tempfile.mkdtemp(prefix="bench_swarm_stack-"))
    outs = []
    for k in range(a.runs):
        out = root / f"run{k}"
        f = run_once(out, a.vehicles, a.autopilot, a.extra, a.cpu)
        outs.append(out)
        if "rmse_cm" not in f:
            print(f"run {k}: exit {f['code']} after {f['wall_s']:.1f} s wall, no swarm.json:\n"
                  f"{f['tail']}")
            continue
        print(f"run {k}: exit {f['code']}, {a.vehicles} vehicles ({a.autopilot}), whole command "
              f"{f['wall_s']:.1f} s wall for {f['flight_sim_s']:.1f} s of flight (sim) = "
              f"real-time factor {f['realtime_factor']:.2f}; slot RMSE 3-D (cm) {f['rmse_cm']} "
              f"(max {max(f['rmse_cm']):.2f}); minimum separation {f['min_sep_m']:.3f} m "
              f"(limit {f['limit_m']:.3f}); collisions {f['collisions']}, contacts "
              f"{f['contacts']}; all landed and disarmed: {f['landed']}; the flight alone "
              f"(the slowest companion's 'scenario done' sim s per wall s) "
              f"{f['flight_rt'] if f['flight_rt'] is None else round(f['flight_rt'], 2)}"
              f"x real time; load average "
              f"{f['load'][0]:.2f} before, {f['load'][1]:.2f} after", flush=True)
        for line in f.get("timing", []):
            print(f"  plant: {line}")
        if "cpu_s" in f:
            print_budget(f)
    if a.autopilot == "octo" and len(outs) >= 2:
        same = all((outs[0] / f"vehicle-{i}" / "log.csv").is_file() and
                   (outs[0] / f"vehicle-{i}" / "log.csv").read_bytes() ==
                   (o / f"vehicle-{i}" / "log.csv").read_bytes()
                   for o in outs[1:] for i in range(a.vehicles))
        print(f"identical per-vehicle truth logs across the {len(outs)} runs: {same}")
    print(f"run folders in {root}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
