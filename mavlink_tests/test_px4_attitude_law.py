"""Our autopilot's attitude level runs PX4's law (octo_sitl/control/px4_multicopter.py): the
same SET_ATTITUDE_TARGET sequence (attitude_sequence.py: climb, brake, hover, roll and pitch
doublets, a 30 deg yaw step; open loop in position) flown in OFFBOARD by real PX4 v1.15.4 on
our plant and by our autopilot on our plant, `--no-noise`, real time; the two truth
trajectories (the plants' log.csv) are compared from the brake on.

The script times the sequence on the ATTITUDE stamps (sim time), but its setpoints reach the
autopilot after a delay that load changes between the two runs (a yaw step more than 100 ms
apart on CI). So each stretch of the input is compared from the command edge that began it,
found where it reached the motors (the plant's log of c1..c8), and what the edges' measured
timing explains in the velocities and positions (a stretch dd longer: its acceleration x dd)
is taken out before their bounds; the angles' bounds are the law's.

Needs the build of `../shared/px4` (real_px4.py); skips without it unless
OCTO_SITL_REQUIRE_PX4=1 (CI), where a missing PX4 fails. About 50 s of wall time.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import attitude_sequence as seq
import numpy as np
from real_px4 import REPO, Px4Sitl, px4_instance
from test_real_px4_flight import read_log

from octo_sitl.control.airframe_tables import load_airframe
from octo_sitl.px4.airframe_files import px4_params

CLI = [sys.executable, "-m", "octo_sitl.cli"]
GRID = np.arange(0.0, seq.DURATION - 1.2, 0.004)  # s after the brake (1 s into the sequence)


def climb_time(log: dict[str, np.ndarray]) -> float:
    """Plant time of the step at which the sequence's climb thrust reached the motors (their
    commands rise from 0 in one step once armed in OFFBOARD)."""
    c = np.mean([log[f"c{i}"] for i in range(1, 9)], axis=0)
    i = int(np.argmax((log["armed"] > 0.5) & (c > 0.3)))
    assert c[i] > 0.3, "the sequence never reached the motors"
    return float(log["t"][i])


def brake_time(log: dict[str, np.ndarray]) -> float:
    """Plant time of the step at which the sequence's brake thrust (after the 1 s climb)
    reached the motors: the runs are compared from there (t = 0 of GRID)."""
    c = np.mean([log[f"c{i}"] for i in range(1, 9)], axis=0)
    i = int(np.searchsorted(log["t"], climb_time(log)))
    j = i + int(np.argmax(c[i:] < c[i] - 0.05))
    assert j > i, "no brake step after the climb"
    return float(log["t"][j])


def on_grid(log: dict[str, np.ndarray], key: str, shift: float = 0.0) -> np.ndarray:
    return np.interp(GRID + brake_time(log) + shift, log["t"], log[key])


# The sequence's command edges after the brake (s, attitude_sequence.sequence less 1 s): the
# brake's end (collective), the roll doublet's three, the pitch doublet's three, the yaw step.
EDGES_AFTER_BRAKE = (("thrust", 1.0), ("phi", 2.0), ("phi", 2.8), ("phi", 3.6),
                     ("theta", 5.0), ("theta", 5.8), ("theta", 6.6), ("psi", 8.0))


def axis_commands(log: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The motors' collective and the roll, pitch and yaw torques their commands make
    (normalised commands c1..c8 weighted by the rotors' -y, x and spin: geometry.py)."""
    af = load_airframe()
    c = np.vstack([log[f"c{i}"] for i in range(1, 9)])
    return {"thrust": c.mean(axis=0), "phi": -af.rotor_position[:, 1] @ c,
            "theta": af.rotor_position[:, 0] @ c, "psi": af.rotor_spin @ c}


def command_edges(log: dict[str, np.ndarray]) -> np.ndarray:
    """Plant times of the sequence's edges where they reached the motors: the climb, the
    brake, then each of EDGES_AFTER_BRAKE at the first step at which its axis's command
    moved by half of its largest move within 1 s (a setpoint step moves the torque command
    in one control cycle: PX4's and ours' rate loops are proportional on the attitude
    error's step) and held it for 3 steps (a setpoint taken back at once is no edge).
    Each is searched from 0.3 s after the previous one: the companion times them on the
    ATTITUDE stamps, so under load any of them may come late, by more than 100 ms."""
    t = log["t"]
    b = brake_time(log)
    cmd = axis_commands(log)
    edges = [climb_time(log), b]
    for axis, after in EDGES_AFTER_BRAKE:
        i0 = int(np.searchsorted(t, max(edges[-1] + 0.3, b + after - 0.5)))
        i1 = int(np.searchsorted(t, t[i0] + 1.0))
        move = np.abs(cmd[axis][i0:i1] - cmd[axis][i0])
        held = np.convolve(move >= 0.5 * move.max(), np.ones(3), "valid") == 3
        assert move.max() > 0.0 and held.any(), f"no {axis} edge near {after} s after the brake"
        edges.append(float(t[i0 + int(np.argmax(held))]))
    return np.array(edges)


@dataclass(frozen=True)
class Aligned:
    """Our run on PX4's grid (from the brake, edge 1), each stretch between two command
    edges aligned at its edge."""

    px4: dict[str, np.ndarray]
    ours: dict[str, np.ndarray]
    px4_edges: np.ndarray
    shift: np.ndarray  # s: our edge less PX4's, per edge

    @classmethod
    def of(cls, ours: dict[str, np.ndarray], px4: dict[str, np.ndarray]) -> Aligned:
        ep, eo = command_edges(px4), command_edges(ours)
        return cls(px4, ours, ep, eo - ep)

    def grid(self) -> np.ndarray:
        """PX4's plant times of GRID."""
        return GRID + self.px4_edges[1]

    def _k(self) -> np.ndarray:
        return np.clip(np.searchsorted(self.px4_edges, self.grid(), side="right") - 1, 1, None)

    def pair(self, key: str) -> tuple[np.ndarray, np.ndarray]:
        """(ours, PX4) of `key` on the grid."""
        tp = self.grid()
        to = tp + self.shift[self._k()]
        return np.interp(to, self.ours["t"], self.ours[key]), \
            np.interp(tp, self.px4["t"], self.px4[key])

    def input_timing(self, key: str) -> np.ndarray:
        """What the edges' timing explains in `key` on the grid: where the shift grows by
        dd at an edge, our stretch before it was dd longer than PX4's, so `key` (a velocity
        or position: an integral of the tilt or thrust) moved on for dd at its rate just
        before the edge (PX4's: the mean over 0.1 s), and a position moves on at the
        velocity that left for the rest of the run. Zero where every edge came at the same
        delay in both runs."""
        t, v = self.px4["t"], self.px4[key]
        tp = self.grid()
        out = np.zeros_like(tp)
        deriv = {"x": "vx", "y": "vy", "z": "vz"}.get(key)
        for k in range(1, len(self.px4_edges)):
            e, dd = self.px4_edges[k], self.shift[k] - self.shift[k - 1]
            i0, i1 = np.searchsorted(t, [e - 0.1, e])
            rate = (v[i1] - v[i0]) / (t[i1] - t[i0])
            after = tp >= e
            out[after] += rate * dd
            if deriv is not None:  # the velocity offset that edge left, integrated
                dv = self.px4[deriv]
                acc = (dv[i1] - dv[i0]) / (t[i1] - t[i0])
                out[after] += acc * dd * (tp[after] - e)
        return out


@contextlib.contextmanager
def our_stack(run: Path, n: int):
    """`octo-sitl plant` + `octo-sitl autopilot` on instance n (ports as PX4 instance n)."""
    run.mkdir(parents=True)
    procs = []
    out = open(run / "stderr.txt", "wb")  # noqa: SIM115
    try:
        for argv in (["plant", "--instance", str(n), "--no-noise", "--speed", "1", "--once",
                      "--quiet", "--log-dir", str(run)],
                     ["autopilot", "--instance", str(n), "--api-port", str(14540 + n),
                      "--api-local-port", str(14580 + n), "--gcs-local-port", str(18570 + n),
                      "--quiet", "--log-dir", str(run / "autopilot")]):
            procs.append(subprocess.Popen([*CLI, *argv], cwd=REPO, stdout=out, stderr=out,
                                          stdin=subprocess.DEVNULL, start_new_session=True))
        yield
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)
        for p in reversed(procs):
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(10)
        out.close()


def fly(port: int, hover: float) -> None:
    conn = seq.connect(port)
    try:
        seq.fly_sequence(conn, hover, rate_hz=250.0)
    finally:
        conn.close()


def test_our_attitude_level_flies_like_real_px4(px4_build, tmp_path):
    hover = px4_params(load_airframe())["MPC_THR_HOVER"]
    with px4_instance() as n:
        with Px4Sitl(px4_build, tmp_path / "px4", n, args=["--no-noise"]) as sitl:
            sitl.wait_console("Ready for takeoff", timeout=120)
            fly(sitl.api_port, hover)
            assert sitl.stop() == 0, sitl.tail()
        with our_stack(tmp_path / "ours", n):
            fly(14540 + n, hover)
    px4 = read_log(tmp_path / "px4" / "log.csv")
    ours = read_log(tmp_path / "ours" / "log.csv")
    compare(ours, px4)


def compare(ours: dict[str, np.ndarray], px4: dict[str, np.ndarray]) -> None:
    """Our truth against PX4's, each stretch between two command edges aligned at its edge
    (`Aligned`): the companion times the sequence on the ATTITUDE stamps, so its setpoints
    reach the autopilot at delays that differ between the runs, by more than 100 ms under
    load (a yaw step 100+ ms apart, psi 8.6 deg RMS, seen on CI). Each edge is found where it
    reached the motors, so the law is compared from the step it answered."""
    a = Aligned.of(ours, px4)
    print("\ncommand edges (s after PX4's brake) and ours less PX4's (ms): " + ", ".join(
        f"{axis} {e - a.px4_edges[1]:.3f} {d * 1e3:+.0f}" for (axis, _), e, d in
        zip((("climb", -1.0), ("brake", 0.0), *EDGES_AFTER_BRAKE), a.px4_edges, a.shift,
            strict=True)))
    rms, raw, diff = {}, {}, {}
    for k in ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi"):
        o, p = a.pair(k)
        d = o - p
        if k == "psi":
            d = np.angle(np.exp(1j * d))
        raw[k] = float(np.sqrt(np.mean(d * d)))
        if k[-1] in "xyz":
            d = d - a.input_timing(k)
        diff[k] = d
        rms[k] = float(np.sqrt(np.mean(d * d)))

    def fmt(k: str, v: float) -> str:
        return f"{k} {v * 100:.1f} cm" if k in "xyz" else f"{k} {v * 100:.1f} cm/s" \
            if k[0] == "v" else f"{k} {math.degrees(v):.2f} deg"

    print(f"ours vs real PX4, same attitude sequence (--no-noise), RMS over {GRID[-1]:.1f} s "
          "from the brake, aligned at the edges: " + ", ".join(fmt(k, v) for k, v in
                                                              raw.items()))
    print("less what the edges' timing explains: " + ", ".join(
        fmt(k, rms[k]) for k in ("x", "y", "z", "vx", "vy", "vz")))
    for k in ("phi", "theta", "psi"):
        assert math.degrees(rms[k]) <= 0.5, f"{k}: {math.degrees(rms[k]):.2f} deg RMS"
    # the doublets and the yaw step happened (the comparison is not of two vehicles at rest)
    assert np.max(np.abs(on_grid(px4, "phi"))) > math.radians(6.0)
    assert np.max(on_grid(px4, "psi")) > math.radians(25.0)
    # Velocities and positions integrate the tilt and the open-loop thrust: a stretch of the
    # input dd longer in one run leaves (its acceleration x dd) of velocity offset, which
    # `input_timing` takes out; what remains is the law's. Measured on an idle machine
    # (edges within 12 ms): vx 1.3 cm/s, x 6.5 cm (1 cm/s integrated over 10 s)
    for k in ("vx", "vy", "vz"):
        assert rms[k] <= 0.05, f"{k}: {rms[k] * 100:.1f} cm/s RMS"
    for k, bound in (("x", 0.20), ("y", 0.20), ("z", 0.05)):
        assert rms[k] <= bound, f"{k}: {rms[k] * 100:.1f} cm RMS"
    # z: the thrust is open loop, so any climb-rate offset left at the brake's end integrates
    # into a drift; the law shows in what remains once offset and drift are removed, and the
    # drift itself must stay within the vz bound
    fit = np.vstack([np.ones_like(GRID), GRID]).T
    coef = np.linalg.lstsq(fit, diff["z"], rcond=None)[0]
    shape = float(np.sqrt(np.mean((diff["z"] - fit @ coef) ** 2)))
    print(f"z: drift {coef[1] * 100:.1f} cm/s, {shape * 100:.1f} cm RMS without offset and "
          "drift")
    assert abs(coef[1]) <= 0.05, f"z drifts {coef[1] * 100:.1f} cm/s from PX4's"
    assert shape <= 0.05, f"z: {shape * 100:.1f} cm RMS without offset and drift"
