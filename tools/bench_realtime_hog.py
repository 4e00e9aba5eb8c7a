"""The real-time actuator-level stack under a CPU hog (issue 20): `octo-sitl stack --realtime`
run after run while busy loops spin on every CPU.

For each run: start `--hogs` Python processes that spin (a bounded busy loop, killed at the
end whatever happens), fly `stack --realtime --no-figures` (`--no-noise` unless `--noise`;
the paper's scenario, 30 s at wall-clock speed) and print: how it ended (within the figures,
handled: landed or held with a "host too slow" message, or a crash), exit code, rotors
saturated (% of the airborne time), truth RMSE per axis (cm), disarmed at the end, the
flight's wall time, and what the processes report about real time: the plant's pacing
summary (sim speed against the wall clock, late steps, dropped lag), the autopilot's waits
for the companion's setpoints, and any "host too slow" line.

    .venv/bin/python tools/bench_realtime_hog.py [--runs 5] [--hogs 2] [--noise]
                                                [--level actuators|attitude] [-- stack options]

Within the figures: exit 0, saturated < 1 %, disarmed, RMSE <= 2 cm at the actuator level
(5 cm at the attitude level); with `--noise`, RMSE <= that of the same flight in lockstep
without a hog (flown first) + 1 cm per axis (the truth RMSE is then the GPS estimate's).
`tools/setpoint_lag.py RUN` tells how late the motor commands were applied.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "octo_sitl.cli"]
HOG = "import sys, time\nend = time.monotonic() + float(sys.argv[1])\n" \
      "while time.monotonic() < end:\n    pass\n"


def start_hogs(n: int, seconds: float) -> list[subprocess.Popen]:
    """`n` busy loops, each ending by itself after `seconds` (bounded even if we die)."""
    return [subprocess.Popen([sys.executable, "-c", HOG, str(seconds)]) for _ in range(n)]


def stop_hogs(hogs: list[subprocess.Popen]) -> None:
    for p in hogs:
        p.kill()
    for p in hogs:
        p.wait()


def _line(text: str, prefix: str) -> str:
    return next((ln for ln in text.splitlines() if prefix in ln), "")


def fly(level: str, extra: list[str], hogs: int, noise: bool, realtime: bool = True) -> dict:
    """One `stack --realtime` flight (lockstep: `realtime` False) with `hogs` busy loops; its
    figures as a dict."""
    out = Path(tempfile.mkdtemp(prefix="bench-hog-")) / "stack"
    # the GCS link streams to a socket of ours that is never read (not UDP 14550: another
    # program may listen there; not a closed port: ICMP errors would wake the autopilot)
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    argv = [*CLI, "stack", *(["--realtime"] if realtime else []),
            *([] if noise else ["--no-noise"]), "--no-figures",
            "--out", str(out),
            "--output", level, "--gcs-port", str(sink.getsockname()[1]), *extra]
    procs = start_hogs(hogs, 300.0)
    wall0 = time.perf_counter()
    try:
        res = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=300)
    finally:
        stop_hogs(procs)
        sink.close()
    wall = time.perf_counter() - wall0
    row = {"exit": res.returncode, "wall_s": wall, "out": str(out)}
    try:
        m = json.loads((out / "metrics.json").read_text())
        row["saturated_pct"] = 100.0 * (m.get("rotor_saturated_fraction") or 0.0)
        row["rmse_cm"] = [100.0 * m["rmse_m"][a] for a in "xyz"]
    except (OSError, KeyError, ValueError, TypeError):
        row["saturated_pct"], row["rmse_cm"] = float("nan"), [float("nan")] * 3
    comp = (out / "companion.out").read_text() if (out / "companion.out").exists() else ""
    events = (out / "plant" / "events.log").read_text() if (out / "plant" /
                                                            "events.log").exists() else ""
    row["disarmed"] = "companion: disarmed" in comp
    row["crashed"] = " crash:" in events or "crash" in res.stderr
    said = res.stdout + res.stderr
    row["too_slow"] = _line(said + events, "host too slow")
    row["plant_rt"] = _line(said, "stack: plant: sim ").split("plant: ", 1)[-1]
    row["autopilot_rt"] = _line(said, "waited for the companion").split("autopilot: ", 1)[-1]
    m = re.search(r"scenario done at t = [0-9.]+ s \(([0-9.]+) s wall\)", comp)
    row["flight_wall_s"] = float(m.group(1)) if m else float("nan")
    row["stderr_tail"] = res.stderr.strip().splitlines()[-1:] if res.stderr.strip() else []
    return row


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--hogs", type=int, default=os.cpu_count() or 2,
                    help="busy-loop processes (default: one per CPU)")
    ap.add_argument("--level", default="actuators", choices=("actuators", "attitude"))
    ap.add_argument("--noise", action="store_true", help="default sensor noise (else none)")
    ap.add_argument("extra", nargs="*", help="more stack options (after --)")
    args = ap.parse_args()
    print(f"load average at start: {os.getloadavg()[0]:.2f}; {args.hogs} hogs; {args.level} "
          f"level; noise {'on' if args.noise else 'off'}; {os.cpu_count()} CPUs", flush=True)
    limits = [2.0 if args.level == "actuators" else 5.0] * 3
    if args.noise:
        # With sensor noise the truth RMSE is the estimator's (GPS) error, not the control's:
        # the reference is the same flight in lockstep (no hog), plus 1 cm per axis.
        ref = fly(args.level, args.extra, 0, True, realtime=False)
        limits = [r + 1.0 for r in ref["rmse_cm"]]
        print("lockstep reference (no hog): exit {} sat {:.2f} % rmse {:.2f}/{:.2f}/{:.2f} cm; "
              "limits {:.2f}/{:.2f}/{:.2f} cm".format(ref["exit"], ref["saturated_pct"],
                                                     *ref["rmse_cm"], *limits), flush=True)
    good = 0
    for run in range(1, args.runs + 1):
        r = fly(args.level, args.extra, args.hogs, args.noise)
        x, y, z = r["rmse_cm"]
        within = (r["exit"] == 0 and r["saturated_pct"] < 1.0 and r["disarmed"]
                  and all(e <= lim for e, lim in zip(r["rmse_cm"], limits, strict=True)))
        # landed or held by the autopilot with a message, not crashed
        handled = (bool(r["too_slow"]) and not r["crashed"] and r["exit"] in (0, 4)
                   and r["disarmed"])
        verdict = "within" if within else "handled" if handled else \
            "CRASH" if r["crashed"] else "FAIL"
        good += verdict in ("within", "handled")
        print(f"run {run}: {verdict:7} exit {r['exit']} sat {r['saturated_pct']:.2f} % "
              f"rmse {x:.2f}/{y:.2f}/{z:.2f} cm disarmed {r['disarmed']} "
              f"flight {r['flight_wall_s']:.1f} s wall, command {r['wall_s']:.1f} s", flush=True)
        for key in ("plant_rt", "autopilot_rt", "too_slow"):
            if r[key]:
                print(f"    {key}: {r[key]}")
        if verdict in ("CRASH", "FAIL") and r["stderr_tail"]:
            print(f"    stderr: {r['stderr_tail'][0]}  ({r['out']})")
    print(f"{good} of {args.runs} runs within the figures or handled (land/hold with a "
          f"message); load average at end: {os.getloadavg()[0]:.2f}")
    return 0 if good == args.runs else 1


if __name__ == "__main__":
    sys.exit(main())
