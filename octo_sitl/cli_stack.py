"""Subcommands of the loopback stack: `autopilot` (the fake PX4), `companion` (the fuzzy-PIV
controller offboard) and `stack` (plant + autopilot + companion as separate processes).

`register(subparsers)` adds them to the main parser; handlers return the exit code and raise
ConfigError for bad input (one line, exit 2).
"""

from __future__ import annotations

import argparse
import gc
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from octo_sitl.errors import ConfigError

EXIT_LINK = 3  # the autopilot or a peer did not answer
CPU_ENV = "OCTO_SITL_CPU"  # set by `stack` for its children: the CPU of the lockstep loop


def settle_for_loop() -> None:
    """Called by plant, autopilot and companion once started, before their step loop: the
    start-up objects (imports, compiled kernels) out of the collector's way, and, under
    `stack`, onto its chosen CPU (start-up itself ran on all CPUs)."""
    gc.freeze()
    cpu = os.environ.get(CPU_ENV)
    if cpu:
        try:
            os.sched_setaffinity(0, {int(cpu)})
        except (AttributeError, OSError, ValueError):
            pass


def parse_signing_key(text: str | None) -> bytes | None:
    """The --signing-key option (64 hex digits, or a passphrase hashed with SHA-256)."""
    if text is None:
        return None
    if not text.strip():
        raise ConfigError("--signing-key must not be empty")
    from octo_sitl.mavlink.gcs_endpoint import signing_key_from_text

    return signing_key_from_text(text)


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# -- autopilot -------------------------------------------------------------------------------


def cmd_autopilot(args: argparse.Namespace) -> int:
    from octo_sitl.autopilot.runner import AutopilotConfig, run_autopilot

    config = AutopilotConfig(
        host=args.plant_host,
        port=args.plant_port if args.plant_port is not None else 4560 + args.instance,
        airframe=Path(args.airframe) if args.airframe else None,
        param_file=Path(args.params) if args.params else None,
        gcs_port=args.gcs_port,
        api_port=args.api_port,
        gcs_local_port=args.gcs_local_port,
        api_local_port=args.api_local_port,
        gcs_host=args.host,
        signing_key=parse_signing_key(args.signing_key),
        deterministic=args.deterministic,
        on_drop=args.on_drop,
        log_dir=Path(args.log_dir) if args.log_dir else None,
        quiet=args.quiet,
    )
    settle_for_loop()
    return int(run_autopilot(config) or 0)


# -- companion -------------------------------------------------------------------------------


def _load_flight(args: argparse.Namespace):
    """Airframe (with the gain set for the loop rate), scenario, gain-set name and notes."""
    from dataclasses import replace

    from octo_sitl.control.gain_sets import select_gain_set
    from octo_sitl.scenario import load_scenario
    from octo_sitl.vehicle.airframe import load_airframe

    airframe = load_airframe(args.airframe)
    scenario = load_scenario(args.scenario)
    changes = {}
    if args.duration is not None:
        changes["duration"] = args.duration
    if args.steps:
        changes["profile"] = "step"
    if args.disturbance is not None:
        changes["disturbance"] = replace(scenario.disturbance, placement=args.disturbance)
    if changes:
        scenario = scenario.with_options(**changes)
    name, airframe, notes = select_gain_set(airframe, 250.0, 0.02, args.gain_set,
                                            fuzzy=not args.fixed_gains)
    return airframe, scenario, name, notes


def cmd_companion(args: argparse.Namespace) -> int:
    from octo_sitl.mavlink.offboard_client import AutopilotTimeout, OffboardClient
    from octo_sitl.progress import Progress
    from octo_sitl.report.metrics import FlightOutcome
    from octo_sitl.report.run_folder import make_run_dir, print_summary, write_run_folder
    from octo_sitl.sim.companion import CompanionConfig, fly_companion

    airframe, scenario, gain_set, notes = _load_flight(args)
    for n in notes:
        print(f"octo-sitl companion: {n}", file=sys.stderr)
    out = make_run_dir(args.out, "companion")
    config = CompanionConfig(output=args.output, fuzzy=not args.fixed_gains,
                             heartbeat_timeout=args.timeout)
    client = OffboardClient(args.connect, signing_key=parse_signing_key(args.signing_key))
    progress = Progress("companion")
    settle_for_loop()
    wall0 = time.perf_counter()
    try:
        result = fly_companion(client, airframe, scenario, config, progress=progress,
                               say=lambda t: print(f"companion: {t}", flush=True))
    except AutopilotTimeout as e:
        progress.close()
        print(f"octo-sitl companion: error: {e}", file=sys.stderr)
        return EXIT_LINK
    finally:
        progress.close()
        client.close()
    run = {"command": "companion", "connect": args.connect, "output": args.output,
           "gain_set": gain_set, "scenario": scenario.name, "duration_s": scenario.duration,
           "events": result.events, "landed": result.landed,
           "start_time_usec": result.start_time_usec, "origin_m": list(result.origin),
           "state_source": "the autopilot's estimate (LOCAL_POSITION_NED, ATTITUDE)"}
    outcome = FlightOutcome()
    metrics, figures = write_run_folder(out, result.log, scenario, airframe, outcome, run,
                                        figures=not args.no_figures)
    print_summary(metrics, outcome, saturated_fraction=metrics.get("rotor_saturated_fraction")
                  or 0.0, simulated=scenario.duration, wall_time=time.perf_counter() - wall0,
                  n_figures=len(figures), out=out)
    return 0


# -- stack -----------------------------------------------------------------------------------


@dataclass
class _Proc:
    name: str
    popen: subprocess.Popen
    log: Path


def _spawn(name: str, argv: list[str], out: Path, env: dict[str, str] | None = None) -> _Proc:
    log = out / f"{name}.out"
    f = open(log, "w")  # noqa: SIM115 - kept open for the child's lifetime
    profile = os.environ.get("OCTO_SITL_PROFILE_DIR")  # tools/bench_stack.py --profile
    prefix = ["-m", "cProfile", "-o", str(Path(profile) / f"{name}.prof")] if profile else []
    popen = subprocess.Popen([sys.executable, *prefix, "-m", "octo_sitl.cli", *argv], stdout=f,
                             stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                             start_new_session=True, env=env)
    f.close()
    return _Proc(name, popen, log)


def _parse_cpu(text: str | None, realtime: bool) -> int | None:
    """The --cpu option: a CPU number, "auto" (deterministic mode: the quietest CPU this
    process may use; real time: none) or "none"."""
    if text is None or text == "auto":
        return None if realtime else _quiet_cpu()
    if text == "none":
        return None
    try:
        cpu = int(text)
    except ValueError:
        raise ConfigError(f"--cpu must be a CPU number, auto or none, got {text!r}") from None
    allowed = _allowed_cpus()
    if allowed is not None and cpu not in allowed:
        raise ConfigError(f"--cpu {cpu}: not one of this process's CPUs "
                          f"({', '.join(map(str, sorted(allowed)))})")
    return cpu


def _allowed_cpus() -> set[int] | None:
    try:
        return set(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return None


def _quiet_cpu(sample_s: float = 0.1) -> int | None:
    """The allowed CPU that was idle the most over `sample_s` (/proc/stat); None where
    affinity cannot be set (one CPU, not Linux). (Pinned beat unpinned when idle and was not
    worse on a loaded 2-CPU VM: tools/bench_stack.py.)"""
    allowed = _allowed_cpus()
    if not allowed or len(allowed) < 2:
        return None

    def ticks() -> dict[int, tuple[int, int]]:
        out = {}
        try:
            with open("/proc/stat") as f:
                for line in f:
                    name, *vals = line.split()
                    if name.startswith("cpu") and name != "cpu":
                        v = [int(x) for x in vals[:8]]
                        out[int(name[3:])] = (v[3] + v[4], sum(v))  # idle + iowait, all
        except (OSError, ValueError, IndexError):
            return {}
        return out

    a = ticks()
    time.sleep(sample_s)
    b = ticks()
    idle = {c: (b[c][0] - a[c][0]) / max(1, b[c][1] - a[c][1])
            for c in sorted(allowed) if c in a and c in b}
    if not idle:
        return max(allowed)
    return max(idle, key=lambda c: idle[c])


def _stop(procs: list[_Proc], grace: float = 5.0) -> None:
    """SIGINT, then SIGTERM, then SIGKILL, each process group; wait for all."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        alive = [p for p in procs if p.popen.poll() is None]
        if not alive:
            return
        for p in alive:
            try:
                os.killpg(p.popen.pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + grace
        for p in alive:
            try:
                p.popen.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass


def cmd_stack(args: argparse.Namespace) -> int:
    from octo_sitl.report.run_folder import make_run_dir

    cpu = _parse_cpu(args.cpu, args.realtime)
    out = make_run_dir(args.out, "stack")
    plant_port = _free_port(socket.SOCK_STREAM)
    api_port = args.api_port or _free_port(socket.SOCK_DGRAM)
    gcs_sink = None
    if args.gcs_port:
        gcs_port = args.gcs_port
    elif args.realtime:
        gcs_port = 14550
    else:
        # Lockstep and no ground station asked for: the GCS link streams to a socket of ours
        # that is never read (the kernel drops what overflows). To a port nobody holds, every
        # datagram would come back as ICMP port unreachable, an error on the autopilot's
        # socket that wakes its lockstep wait for nothing.
        gcs_sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        gcs_sink.bind(("127.0.0.1", 0))
        gcs_port = gcs_sink.getsockname()[1]
    common = []
    if args.airframe:
        common += ["--airframe", args.airframe]
    key = ["--signing-key", args.signing_key] if args.signing_key else []
    plant = ["plant", "--port", str(plant_port), "--log-dir", str(out / "plant"), "--once",
             "--speed", "1" if args.realtime else "0", "--quiet", *common]
    if args.seed is not None:
        plant += ["--seed", str(args.seed)]
    if args.no_noise:
        plant.append("--no-noise")
    autopilot = ["autopilot", "--plant-port", str(plant_port), "--gcs-port", str(gcs_port),
                 "--api-port", str(api_port),
                 "--gcs-local-port", str(_free_port(socket.SOCK_DGRAM)),
                 "--api-local-port", str(_free_port(socket.SOCK_DGRAM)),
                 "--params", str(out / "autopilot" / "params.json"),
                 "--log-dir", str(out / "autopilot"), "--quiet", *common, *key]
    if not args.realtime:
        autopilot.append("--deterministic")
    companion = ["companion", "--connect", f"udpin:127.0.0.1:{api_port}", "--output",
                 args.output, "--out", str(out / "companion"), *common, *key]
    for opt in ("scenario", "duration", "gain_set", "disturbance"):
        v = getattr(args, opt)
        if v is not None:
            companion += [f"--{opt.replace('_', '-')}", str(v)]
    if args.no_figures:
        companion.append("--no-figures")
    if args.steps:
        companion.append("--steps")
    if args.fixed_gains:
        companion.append("--fixed-gains")

    print(f"octo-sitl stack: plant tcp:{plant_port}, autopilot GCS udp:{gcs_port} "
          f"API udp:{api_port}, {'real time' if args.realtime else 'deterministic lockstep'}"
          f"{'' if cpu is None else f' on CPU {cpu}'}, companion output {args.output} -> {out}",
          flush=True)
    # The lockstep chain is serial (plant -> autopilot -> companion -> autopilot -> plant,
    # one process at a time), so one CPU for all three costs no parallelism and saves the
    # wake-up of an idle CPU at every hand-over (tens of us in a VM). Each child moves to it
    # once started (settle_for_loop).
    env = dict(os.environ)
    env.pop(CPU_ENV, None)
    if cpu is not None:
        env[CPU_ENV] = str(cpu)
    procs = [_spawn("plant", plant, out, env), _spawn("autopilot", autopilot, out, env),
             _spawn("companion", companion, out, env)]
    wall0 = time.perf_counter()
    code = 0
    try:
        while True:
            comp = procs[2].popen.poll()
            if comp is not None:
                code = comp
                break
            dead = [p for p in procs[:2] if p.popen.poll() is not None]
            # both gone (the plant leaves cleanly when the autopilot drops): name the one
            # that failed
            dead.sort(key=lambda p: p.popen.returncode == 0)
            if dead:
                print(f"octo-sitl stack: {dead[0].name} exited with code "
                      f"{dead[0].popen.returncode} (see {dead[0].log}); stopping the others",
                      file=sys.stderr)
                code = EXIT_LINK
                break
            try:
                procs[2].popen.wait(timeout=0.5)
            except subprocess.TimeoutExpired:
                pass
    except KeyboardInterrupt:
        print("octo-sitl stack: interrupted, stopping", file=sys.stderr)
        code = 130
    finally:
        _stop(procs)
        if gcs_sink is not None:
            gcs_sink.close()
    wall = time.perf_counter() - wall0
    summary = (out / "companion.out").read_text() if (out / "companion.out").exists() else ""
    tail = [line for line in summary.splitlines() if line.startswith(("position RMSE",
                                                                      "rotors saturated"))]
    for line in tail:
        print(line)
    if code == 0:
        code = _merge_truth(out, args)
    print(f"octo-sitl stack: done in {wall:.1f} s wall (exit {code}); logs in {out}")
    return code


def _merge_truth(out: Path, args: argparse.Namespace) -> int:
    """Top-level log.csv and metrics.json from the plant's truth, on the companion's clock
    (t = 0 at arming), with the companion's references, gains and commands."""
    import json

    import numpy as np

    from octo_sitl.log import FlightLog
    from octo_sitl.report.metrics import FlightOutcome
    from octo_sitl.report.run_folder import write_run_folder

    try:
        meta = json.loads((out / "companion" / "metrics.json").read_text())["run"]
        comp = FlightLog.read_csv(out / "companion" / "log.csv")
        truth = FlightLog.read_csv(out / "plant" / "log.csv")
    except (OSError, KeyError, ValueError) as e:
        print(f"octo-sitl stack: cannot merge the logs: {e}", file=sys.stderr)
        return EXIT_LINK
    airframe, scenario, _, _ = _load_flight(args)
    t0 = meta["start_time_usec"] * 1e-6
    origin = meta["origin_m"]
    t_truth = truth["t"] - t0
    rows = []
    idx = np.searchsorted(t_truth, comp["t"] - 1e-9)
    state = ["x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "p", "q", "r"]
    w = [f"w{k}" for k in range(1, 9)]
    for i, j in enumerate(idx):
        if j >= len(truth):
            break
        row = comp.data[i].copy()
        for c in state:
            row[comp.columns.index(c)] = truth[c][j]
        for a, name in enumerate("xyz"):
            row[comp.columns.index(name)] -= origin[a]
        for c in w:
            row[comp.columns.index(c)] = truth[c][j]
        rows.append(row)
    log = FlightLog(comp.columns, np.array(rows) if rows else np.empty((0, len(comp.columns))))
    run = dict(meta, command="stack", state_source="plant truth (plant/log.csv)")
    metrics, _ = write_run_folder(out, log, scenario, airframe, FlightOutcome(), run,
                                  figures=not args.no_figures)
    rmse = metrics.get("rmse_m", {})
    if all(rmse.get(a) is not None for a in "xyz"):
        print("truth RMSE: " + ", ".join(f"{a} {rmse[a] * 100:.2f} cm" for a in "xyz"))
    return 0


# -- registration ----------------------------------------------------------------------------


def _flight_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--airframe", metavar="FILE", help="airframe YAML")
    p.add_argument("--scenario", metavar="FILE", help="scenario YAML (default: the paper's)")
    p.add_argument("--duration", type=float, metavar="S", help="scenario duration, s")
    p.add_argument("--steps", action="store_true", help="step references")
    p.add_argument("--disturbance", choices=("command", "body", "off"),
                   help="roll disturbance placement (default: the scenario's)")
    p.add_argument("--gain-set", metavar="NAME",
                   help="gain set (default: the one designed for the 250 Hz telemetry loop)")
    p.add_argument("--fixed-gains", action="store_true", help="fixed PIV gains, no scheduling")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")


def register(subparsers) -> None:
    """Add `autopilot`, `companion` and `stack` to an argparse subparsers object."""
    a = subparsers.add_parser(
        "autopilot", help="a MAVLink autopilot standing in for PX4 (flies the plant)",
        description="Connect to the plant as PX4 SITL does (TCP, lockstep), estimate the state "
        "from HIL_SENSOR / HIL_GPS, fly with the fuzzy-PIV cascade, and talk to ground "
        "stations (UDP 14550) and APIs such as MAVSDK (UDP 14540) like PX4 SITL "
        "(docs/autopilot.md).")
    a.add_argument("--plant-host", default="127.0.0.1", help="plant address (default 127.0.0.1)")
    a.add_argument("--plant-port", type=int, metavar="P", help="plant TCP port (default 4560+N)")
    a.add_argument("--instance", type=int, default=0, metavar="N", help="instance (port 4560+N)")
    a.add_argument("--host", default="127.0.0.1",
                   help="address the GCS/API links send to and bind (default 127.0.0.1)")
    a.add_argument("--gcs-port", type=int, default=14550, metavar="P", help="GCS UDP port")
    a.add_argument("--api-port", type=int, default=14540, metavar="P", help="API UDP port")
    a.add_argument("--gcs-local-port", type=int, default=18570, metavar="P",
                   help="our UDP port of the GCS link (default 18570, as PX4 SITL)")
    a.add_argument("--api-local-port", type=int, default=14580, metavar="P",
                   help="our UDP port of the API link (default 14580, as PX4 SITL)")
    a.add_argument("--airframe", metavar="FILE", help="airframe YAML")
    a.add_argument("--params", metavar="FILE", help="parameter file (persisted on change)")
    a.add_argument("--signing-key", metavar="KEY",
                   help="MAVLink 2 signing on the GCS/API links: 64 hex digits or a passphrase")
    a.add_argument("--deterministic", action="store_true",
                   help="wait each step for the offboard setpoint stamped with that step's time")
    a.add_argument("--on-drop", choices=("exit", "reconnect"), default="exit",
                   help="when the plant connection drops")
    a.add_argument("--log-dir", metavar="DIR", help="events.log and estimate.csv here")
    a.add_argument("--quiet", action="store_true", help="no events on stderr")
    a.set_defaults(func=cmd_autopilot)

    c = subparsers.add_parser(
        "companion", help="the fuzzy-PIV controller as an offboard MAVLink process",
        description="Connect to an autopilot, wait for health, stream setpoints, switch to "
        "OFFBOARD, arm, fly a scenario (the paper's), land, and write log.csv and figures.")
    c.add_argument("--connect", default="udpin:0.0.0.0:14540",
                   help="mavutil or MAVSDK connection string (default udpin:0.0.0.0:14540)")
    c.add_argument("--output", choices=("actuators", "attitude"), default="actuators",
                   help="actuators: SET_ACTUATOR_CONTROL_TARGET (whole cascade here; octo-sitl's "
                   "autopilot); attitude: SET_ATTITUDE_TARGET (real PX4 >= 1.14)")
    c.add_argument("--signing-key", metavar="KEY", help="MAVLink 2 signing key")
    c.add_argument("--timeout", type=float, default=30.0, metavar="S",
                   help="wall seconds to wait for the autopilot (default 30)")
    c.add_argument("--out", metavar="DIR", help="run folder (default runs/companion-<time>)")
    _flight_options(c)
    c.set_defaults(func=cmd_companion)

    s = subparsers.add_parser(
        "stack", help="plant + autopilot + companion on loopback, one run folder",
        description="Start the plant, the autopilot and the companion as separate processes on "
        "127.0.0.1, fly the scenario, stop them all (at the end, on Ctrl-C, or when one dies).")
    s.add_argument("--realtime", action="store_true",
                   help="free-running at wall-clock speed for a ground station (GCS on UDP "
                   "14550); default: deterministic lockstep, as fast as possible")
    s.add_argument("--output", choices=("actuators", "attitude"), default="actuators")
    s.add_argument("--seed", type=int, metavar="N", help="sensor noise seed")
    s.add_argument("--no-noise", action="store_true", help="clean sensors")
    s.add_argument("--gcs-port", type=int, metavar="P", help="GCS UDP port")
    s.add_argument("--api-port", type=int, metavar="P", help="API UDP port")
    s.add_argument("--signing-key", metavar="KEY", help="MAVLink 2 signing on the links")
    s.add_argument("--out", metavar="DIR", help="run folder (default runs/stack-<time>)")
    s.add_argument("--cpu", metavar="N|auto|none",
                   help="run the three processes' loops on CPU N (default auto: in lockstep "
                   "the quietest CPU, as the chain is serial; none: let the OS place them)")
    _flight_options(s)
    s.set_defaults(func=cmd_stack)
