"""Benchmark `octo-sitl plant`: lockstep steps per second against a null autopilot.

The null autopilot runs in another process (so the two sides use both cores, as PX4 and the
plant do): it decodes every HIL_SENSOR with pymavlink and answers at once with a pymavlink-
encoded HIL_ACTUATOR_CONTROLS carrying the hover command. The plant runs in this process with
its real code path (PlantRunner: sensors with noise, physics substeps, MAVLink encode/decode,
HIL_GPS at 10 Hz, HIL_STATE_QUATERNION every 5 ms). Prints steps/s.

With --world, the same run is made without a world and with it, alternately (--rounds times
each, the best of each kept), and both figures and their ratio are printed. `--world 50boxes`
is a generated world of 50 yawed 4 m walls in a ring 2 m around the vehicle, each within
reach of the bounding-sphere test, so that every physics step runs the box test of all 50.

    .venv/bin/python tools/bench_plant.py [--steps 20000] [--log] [--profile]
        [--world 50boxes|NAME|FILE] [--rounds 3]
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import os
import socket
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def null_autopilot(port: int, hover: float, ready) -> None:
    """Connect, PX4 handshake, then answer every HIL_SENSOR at once until the plant closes.

    It finds HIL_SENSOR frames by MAVLink 2 framing (length byte, message id), reads their
    time_usec and answers with a FastPacker-encoded HIL_ACTUATOR_CONTROLS (byte-identical to
    pymavlink's), so that the plant, not this stand-in for PX4, is what is measured."""
    os.environ.setdefault("MAVLINK20", "1")
    import struct

    from pymavlink.dialects.v20 import common as mavlink

    from octo_sitl.mavlink.simulator_link import FastPacker

    actuator = FastPacker(mavlink.MAVLink_hil_actuator_controls_message)
    enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    time_usec = struct.Struct("<Q")
    sock = socket.create_connection(("127.0.0.1", port), timeout=30)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    sock.sendall(mavlink.MAVLink_heartbeat_message(0, 12, 0, 0, 0, 3).pack(enc))
    sock.sendall(mavlink.MAVLink_command_long_message(
        0, 0, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 115, 5000, 0, 0, 0, 0, 0).pack(enc))
    controls = [hover] * 8 + [0.0] * 8
    ready.set()
    buf = b""
    while True:
        try:
            data = sock.recv(65536)
        except OSError:
            break
        if not data:
            break
        buf += data
        pos = 0
        while len(buf) - pos >= 12:
            if buf[pos] != 253:  # COMMAND_ACK and our messages are all MAVLink 2
                pos += 1
                continue
            end = pos + 12 + buf[pos + 1]
            if end > len(buf):
                break
            if buf[pos + 7] == mavlink.MAVLINK_MSG_ID_HIL_SENSOR and buf[pos + 8] == 0:
                payload = buf[pos + 10:end - 2] + bytes(8)
                t = time_usec.unpack_from(payload)[0]  # PX4 would send t - first t
                out = actuator.pack(enc, (t, controls, 129, 1))
                try:
                    sock.sendall(out)
                except OSError:
                    return
            pos = end
        buf = buf[pos:]
    sock.close()


def ring_of_boxes(n: int = 50, radius: float = 2.0):
    """A world of n yawed 4 m x 0.1 m x 2 m walls tangent to a circle of `radius` m."""
    import math

    from octo_sitl.physics.world import parse_world

    walls = []
    for k in range(n):
        a = 2.0 * math.pi * k / n
        walls.append({"name": f"w{k}", "centre_m": [radius * math.cos(a), radius * math.sin(a),
                                                    -1.0],
                      "size_m": [0.1, 4.0, 2.0], "yaw_deg": math.degrees(a)})
    return parse_world({"name": f"{n}boxes", "positioning": "gps",
                        "floor": {"height_m": 0.0}, "walls": walls}, f"{n}boxes")


def run_once(args, world) -> tuple[float, int, float, float]:
    """One plant session against the null autopilot: (steps/s, steps, wall s, the plant
    process's CPU s)."""
    import time

    from octo_sitl.actuators import ActuatorMap
    from octo_sitl.control.airframe_tables import load_airframe
    from octo_sitl.sim.plant_runner import EventLog, PlantConfig, PlantRunner

    af = load_airframe()
    hover = ActuatorMap.from_airframe(af).control(af.hover_rotor_speed)
    tmp = tempfile.TemporaryDirectory()
    cfg = PlantConfig(port=0, once=True, duration=args.steps * 0.004, noise=not args.no_noise,
                      boot_wait=10.0, log_dir=Path(tmp.name) if args.log else None,
                      world=world)
    runner = PlantRunner(af, cfg, EventLog(None, echo=None))
    port = runner.open()
    ctx = mp.get_context("spawn")
    ready = ctx.Event()
    proc = ctx.Process(target=null_autopilot, args=(port, hover, ready), daemon=True)
    proc.start()
    cpu0 = time.process_time()
    try:
        runner.serve()
    finally:
        runner.close()
    cpu = time.process_time() - cpu0
    proc.join(30)
    if proc.is_alive():
        proc.terminate()
    tmp.cleanup()
    res = runner.sessions[0]
    return res.steps / res.wall_time, res.steps, res.wall_time, cpu


def physics_step_cost(world, rounds: int = 60, steps: int = 2000) -> tuple[float, float]:
    """The compiled physics step alone, hovering at 1 m (inside the ring of `ring_of_boxes`):
    least s per step over `rounds` (without the world, with it)."""
    import time

    import numpy as np

    from octo_sitl.control.airframe_tables import load_airframe
    from octo_sitl.physics import dynamics as dyn
    from octo_sitl.physics.plant import PhysicsModel, Plant, initial_state

    af = load_airframe()
    w = np.full(dyn.N_ROTORS, af.hover_rotor_speed)
    s0 = initial_state((0.0, 0.0, -1.0))
    s0[dyn.ROTOR:dyn.ROTOR + dyn.N_ROTORS] = af.hover_rotor_speed
    plants = [Plant(af, PhysicsModel.build(af, world=x), physics_rate=1000.0, state=s0)
              for x in (None, world)]
    best = [math.inf, math.inf]
    for _ in range(rounds):
        for k, pl in enumerate(plants):
            pl.reset()
            m = pl.model
            t0 = time.perf_counter()
            dyn.physics_steps(0.0, pl.s, w, 0.001, steps, m.params, m.inertia, m.inertia_inv,
                              m.torque_map, pl._work, pl._u_mean, pl._u_sum, m.world)
            best[k] = min(best[k], (time.perf_counter() - t0) / steps)
    return best[0], best[1]


def compare_worlds(args) -> int:
    """Without and with the world, alternately (`rounds` each); the best and median rates,
    the plant process's CPU time per step, and the ratios. On a loaded machine the wall rates
    scatter with the load; the CPU time per step is the steadier figure."""
    import statistics

    from octo_sitl.physics.world import load_world

    world = ring_of_boxes() if args.world == "50boxes" else load_world(args.world)
    n = len(world.primitive_names())
    run_once(args, world)  # compile (or load) every kernel first
    rates: dict[str, list[float]] = {"none": [], "world": []}
    cpus: dict[str, list[float]] = {"none": [], "world": []}
    for r in range(args.rounds):
        for key, w in (("none", None), ("world", world)):
            rate, steps, wall, cpu = run_once(args, w)
            print(f"round {r + 1} {'no world' if w is None else world.name:>9}: {steps} steps "
                  f"in {wall:.2f} s: {rate:,.0f} steps/s, plant CPU {cpu / steps * 1e6:.1f} "
                  f"us/step", flush=True)
            rates[key].append(rate)
            cpus[key].append(cpu / steps)
    for what, f in (("best", max), ("median", statistics.median)):
        a, b = f(rates["none"]), f(rates["world"])
        print(f"{what} of {args.rounds}: without a world {a:,.0f} steps/s, with "
              f"'{world.name}' ({n} primitives) {b:,.0f} steps/s: {b / a * 100:.1f} %")
    a, b = physics_step_cost(world)
    print(f"the physics step alone (least of 60 x 2000, hovering at 1 m): without a world "
          f"{a * 1e9:.0f} ns, with {b * 1e9:.0f} ns (+{(b - a) * 1e9:.0f} ns, 4 steps per "
          f"lockstep step)")
    a, b = min(cpus["none"]), min(cpus["world"])
    print(f"plant CPU per lockstep step (least of {args.rounds}): without {a * 1e6:.1f} us, "
          f"with {b * 1e6:.1f} us: {a / b * 100:.1f} % of the steps/s it allows "
          f"(noise {'off' if args.no_noise else 'on'})")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000, help="lockstep steps (4 ms each)")
    ap.add_argument("--log", action="store_true", help="also write log.csv (every step)")
    ap.add_argument("--no-noise", action="store_true")
    ap.add_argument("--profile", action="store_true", help="cProfile the plant side")
    ap.add_argument("--world", metavar="50boxes|NAME|FILE",
                   help="compare the plant without a world and with this one (50boxes: 50 "
                   "walls in a ring around the vehicle)")
    ap.add_argument("--rounds", type=int, default=3, help="with --world: runs of each")
    args = ap.parse_args(argv)
    if args.world:
        return compare_worlds(args)

    from octo_sitl.actuators import ActuatorMap
    from octo_sitl.control.airframe_tables import load_airframe
    from octo_sitl.sim.plant_runner import EventLog, PlantConfig, PlantRunner

    af = load_airframe()
    hover = ActuatorMap.from_airframe(af).control(af.hover_rotor_speed)
    tmp = tempfile.TemporaryDirectory()
    cfg = PlantConfig(port=0, once=True, duration=args.steps * 0.004, noise=not args.no_noise,
                      boot_wait=10.0, log_dir=Path(tmp.name) if args.log else None)
    runner = PlantRunner(af, cfg, EventLog(None, echo=None))
    port = runner.open()
    ctx = mp.get_context("spawn")
    ready = ctx.Event()
    proc = ctx.Process(target=null_autopilot, args=(port, hover, ready), daemon=True)
    proc.start()
    if args.profile:
        import cProfile
        import pstats

        prof = cProfile.Profile()
        prof.enable()
        runner.serve()
        prof.disable()
        pstats.Stats(prof).sort_stats("tottime").print_stats(25)
    else:
        runner.serve()
    proc.join(30)
    if proc.is_alive():
        proc.terminate()
    tmp.cleanup()
    res = runner.sessions[0]
    rate = res.steps / res.wall_time
    print(f"{res.steps} lockstep steps in {res.wall_time:.2f} s wall: {rate:,.0f} steps/s "
          f"({rate * 0.004:.1f}x real time at 250 Hz; log {'on' if args.log else 'off'}, "
          f"noise {'off' if args.no_noise else 'on'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
