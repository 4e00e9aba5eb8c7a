"""Our autopilot's attitude level runs PX4's law (octo_sitl/control/px4_multicopter.py): the
same SET_ATTITUDE_TARGET sequence (attitude_sequence.py: climb, brake, hover, roll and pitch
doublets, a 30 deg yaw step; open loop in position) flown in OFFBOARD by real PX4 v1.15.4 on
our plant and by our autopilot on our plant, `--no-noise`, real time; the two truth
trajectories (the plants' log.csv) are compared from the sequence start.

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
from pathlib import Path

import attitude_sequence as seq
import numpy as np
from real_px4 import REPO, Px4Sitl, px4_instance
from test_real_px4_flight import read_log

from octo_sitl.control.airframe_tables import load_airframe
from octo_sitl.px4.airframe_files import px4_params

CLI = [sys.executable, "-m", "octo_sitl.cli"]
GRID = np.arange(0.0, seq.DURATION - 1.2, 0.004)  # s after the brake (1 s into the sequence)


def brake_time(log: dict[str, np.ndarray]) -> float:
    """Plant time of the step at which the sequence's brake thrust (after the 1 s climb)
    reached the motors: the runs are aligned there, since the first setpoint after arming
    takes a different path through each autopilot (PX4: offboard mode entry)."""
    c = np.mean([log[f"c{i}"] for i in range(1, 9)], axis=0)
    i = int(np.argmax((log["armed"] > 0.5) & (c > 0.3)))
    assert c[i] > 0.3, "the sequence never reached the motors"
    j = i + int(np.argmax(c[i:] < c[i] - 0.05))
    assert j > i, "no brake step after the climb"
    return float(log["t"][j])


def brake_length(log: dict[str, np.ndarray]) -> float:
    """s from the brake step to the motors' rise at its end (the companion's timing)."""
    c = np.mean([log[f"c{i}"] for i in range(1, 9)], axis=0)
    k = int(np.searchsorted(log["t"], brake_time(log)))
    return float(log["t"][k + int(np.argmax(c[k:] > c[k] + 0.03))] - log["t"][k])


def on_grid(log: dict[str, np.ndarray], key: str, shift: float = 0.0) -> np.ndarray:
    return np.interp(GRID + brake_time(log) + shift, log["t"], log[key])


MAX_SHIFT_S = 0.1  # the companion's wall-clock jitter of a manoeuvre's edges allowed for


def aligned_angle_rms(ours: dict[str, np.ndarray], px4: dict[str, np.ndarray],
                      key: str) -> tuple[float, float]:
    """RMS difference of angle `key` (rad) with our log shifted in time by the step of up
    to MAX_SHIFT_S that fits best, and that shift (s). Each angle has its own manoeuvre
    (roll doublet, pitch doublet, yaw step), and the script times its edges on the wall
    clock: 20-56 ms apart between the runs were measured on a loaded machine."""
    ref = on_grid(px4, key)
    best = (math.inf, 0.0)
    for shift in np.arange(-MAX_SHIFT_S, MAX_SHIFT_S + 1e-9, 0.004):
        d = np.angle(np.exp(1j * (on_grid(ours, key, float(shift)) - ref)))
        best = min(best, (float(np.sqrt(np.mean(d * d))), float(shift)))
    return best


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
    rms = {}
    for k in ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi"):
        d = on_grid(ours, k) - on_grid(px4, k)
        if k == "psi":
            d = np.angle(np.exp(1j * d))
        rms[k] = float(np.sqrt(np.mean(d * d)))
    print("\nours vs real PX4, same attitude sequence (--no-noise), RMS over "
          f"{GRID[-1]:.1f} s from the brake: " + ", ".join(
              f"{k} {v * 100:.1f} cm" if k in "xyz" else f"{k} {v * 100:.1f} cm/s"
              if k[0] == "v" else f"{k} {math.degrees(v):.2f} deg" for k, v in rms.items()))
    for k in ("phi", "theta", "psi"):
        err, shift = aligned_angle_rms(ours, px4, k)
        print(f"{k}: {math.degrees(err):.2f} deg RMS with ours shifted {shift * 1e3:+.0f} ms")
        assert math.degrees(err) <= 0.5, f"{k}: {math.degrees(err):.2f} deg RMS"
    # vx, vy, x, y integrate the tilt: the companion times the doublets' edges by the ATTITUDE
    # stamps (late under load), and each edge a few ms off leaves a velocity offset (6 deg of
    # roll is 1.03 m/s^2: 20 ms is 2 cm/s, four edges per doublet). Bounds from that: 10 cm/s,
    # 40 cm. Measured:
    # vy 6.0 cm/s and y 19.6 cm on a CI run under load (phi 0.29 deg RMS, aligned); the law's
    # own check is the angles' above
    assert rms["vz"] <= 0.05, f"vz: {rms['vz'] * 100:.1f} cm/s RMS"
    for k in ("vx", "vy"):
        assert rms[k] <= 0.10, f"{k}: {rms[k] * 100:.1f} cm/s RMS"
    for k in "xy":
        assert rms[k] <= 0.40, f"{k}: {rms[k] * 100:.1f} cm RMS"
    # the doublets and the yaw step happened (the comparison is not of two vehicles at rest)
    assert np.max(np.abs(on_grid(px4, "phi"))) > math.radians(6.0)
    assert np.max(on_grid(px4, "psi")) > math.radians(25.0)
    # z: the thrust is open loop, so the companion's wall-clock timing of the brake's end
    # (a few ms apart between the runs, more under load: 0.992 s against 1.000 s measured)
    # leaves a constant climb-rate offset (1.7 m/s^2 of brake x the difference) that z
    # integrates into a drift (8.4 and 25.5 cm RMS seen). The law shows in what remains once that
    # offset and drift are removed; the drift itself must stay within the vz bound
    dz = on_grid(ours, "z") - on_grid(px4, "z")
    fit = np.vstack([np.ones_like(GRID), GRID]).T
    coef = np.linalg.lstsq(fit, dz, rcond=None)[0]
    shape = float(np.sqrt(np.mean((dz - fit @ coef) ** 2)))
    print(f"z: {rms['z'] * 100:.1f} cm RMS raw, drift {coef[1] * 100:.1f} cm/s, "
          f"{shape * 100:.1f} cm RMS without offset and drift; brake "
          f"{brake_length(px4):.3f} s (PX4), {brake_length(ours):.3f} s (ours)")
    assert abs(coef[1]) <= 0.05, f"z drifts {coef[1] * 100:.1f} cm/s from PX4's"
    assert shape <= 0.05, f"z: {shape * 100:.1f} cm RMS without offset and drift"
