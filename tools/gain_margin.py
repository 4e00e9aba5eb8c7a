"""Delay, lag and gyro-noise margin of the gain sets (docs/gain_sets.md, "Delay robustness").

Flies the paper's scenario (SPEC §6, smooth references, 4 N m command disturbance) in the
in-process loop (`octo_sitl.sim.loop.fly`) at the set's control rate with 0, 1, 2 (and more)
extra control steps of transport delay on the rotor commands, motor lags of 10/20/30 ms, and
white gyro noise at the plant's default density on the controller's p, q, r:

    python tools/gain_margin.py table  [--set NAME] [--delays 0 1 2] [--lags 0.01 0.02 0.03]
    python tools/gain_margin.py noise  [--set NAME] [--seeds 10]      (flights passing, per cell)
    python tools/gain_margin.py margins [--set NAME]                  (linear sampled model)
    python tools/gain_margin.py fly --delay 2 --lag 0.02 [--noise --seed 3] [--scale roll.kv=0.02]
    python tools/gain_margin.py attitude [--set px4_attitude]   (companion over PX4's loop)

Without --set, every gain set of the airframe that flies the cascade's own attitude loop
(`attitude`: every set of layer "attitude"). `attitude` flies `sim/over_px4.py` (with the
companion's acceleration feedforward) with PX4's parameters from the airframe file and with
PX4 v1.15's default MC_* gains, telemetry at 250 and 50 Hz, 0, 20 and 40 ms of extra latency,
with and without noise (OVER_PX4_NOISE).
"Passing" is the acceptance of issue 7 item 5: no crash or flip, truth RMSE <= 2 cm on x, y and
z, rotors at a limit in < 1 % of the control steps.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, replace

import numpy as np
from scipy.linalg import expm

from octo_sitl.control.airframe_tables import load_airframe
from octo_sitl.control.fuzzy import OUTPUTS, SYSTEMS
from octo_sitl.control.gain_sets import GainSet, apply_gain_set, load_gain_sets
from octo_sitl.control.px4_multicopter import PX4_DEFAULTS
from octo_sitl.physics.sensors import SensorConfig
from octo_sitl.scenario import Scenario, load_scenario
from octo_sitl.sim.loop import FlightConfig, fly
from octo_sitl.sim.over_px4 import OverPx4Config, fly_over_px4
from octo_sitl.vehicle.airframe import Airframe

LAGS = (0.01, 0.02, 0.03)  # s
DELAYS = (0, 1, 2)  # extra control steps
RMSE_MAX = 0.02  # m, per axis
SAT_MAX = 0.01  # fraction of control steps
# The attitude-level check: besides the airframe file's tuning, PX4 v1.15's default MC_* gains
# (a vehicle flown without our airframe's tuning), and the noise of the reported estimate
# (docs/gain_sets.md, px4_attitude).
PX4_DEFAULT_MC = tuple((k, v) for k, v in PX4_DEFAULTS.items() if k.startswith("MC_"))
OVER_PX4_NOISE = {"gyro_noise_density": 8.7e-4, "position_noise": 0.05,
                  "velocity_noise": 0.05, "attitude_noise": 0.005}
ATT_RMSE_MAX = (0.05, 0.10)  # m per axis: clean, noisy
# Representative inputs (|error|, |rate error|) of each fuzzy level of roll/pitch (Table 2).
LEVELS = {"Z": (0.0, 0.0), "SP": (0.0, 0.3), "BP": (0.3, 0.3)}


@dataclass(frozen=True)
class DelayedFlight:
    delay: int  # extra control steps
    lag: float  # s
    rmse: tuple[float, float, float]  # m, x y z (truth)
    saturated: float  # fraction of control steps with any rotor at a limit
    max_tilt_deg: float
    y_dev: float  # m, max |y - y_ref| within +-3 s of the disturbance peak
    crash_time: float | None
    flip_time: float | None
    max_level: float  # largest roll/pitch kv over its Z-level value

    @property
    def ok(self) -> bool:
        return (self.crash_time is None and self.flip_time is None
                and max(self.rmse) <= RMSE_MAX and self.saturated < SAT_MAX)


def fly_delayed(airframe: Airframe, scenario: Scenario, rate: float, *, delay: int, lag: float,
                gyro_noise: float = 0.0, seed: int = 1) -> DelayedFlight:
    """The scenario at `rate` Hz (physics 1 kHz or the control rate if faster), `delay` extra
    steps, motor lag `lag` s, gyro noise density `gyro_noise` rad/s/sqrt(Hz)."""
    config = FlightConfig(control_rate=rate, physics_rate=max(1000.0, rate), log_rate=rate,
                          schedule_rate=rate, motor_time_constant=lag, extra_delay_steps=delay,
                          gyro_noise_density=gyro_noise, noise_seed=seed)
    r = fly(airframe, scenario, config)
    log = r.log
    t = log["t"]
    err = np.column_stack([log[a] - log[f"{a}_ref"] for a in "xyz"])
    near = np.abs(t - scenario.disturbance.peak_time) <= 3.0
    kv_z = [airframe.fuzzy.evaluate(s, 0.0, 0.0)[1] for s in ("roll", "pitch")]
    level = max(float(np.max(log["kv_phi"])) / kv_z[0], float(np.max(log["kv_theta"])) / kv_z[1])
    cos_tilt = np.cos(log["phi"]) * np.cos(log["theta"])
    return DelayedFlight(
        delay=delay, lag=lag,
        rmse=tuple(float(v) for v in np.sqrt(np.mean(err**2, axis=0))),
        saturated=r.saturated_fraction,
        max_tilt_deg=math.degrees(math.acos(float(np.clip(cos_tilt.min(), -1.0, 1.0)))),
        y_dev=float(np.max(np.abs(err[near, 1]))) if near.any() else math.nan,
        crash_time=r.crash_time, flip_time=r.flip_time, max_level=level,
    )


# ---------------------------------------------------------------------------------------------
# Linear sampled model of one lateral chain (frozen gains)
# ---------------------------------------------------------------------------------------------


def chain_matrix(att: tuple[float, float, float], outer: tuple[float, float, float] | None,
                 inertia: float, lag: float, delay: int, *, period: float,
                 gravity: float = 9.81, level: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """(A, B): x[k+1] = A x[k] + B d[k] for the lateral chain closed by the cascade.

    State: y, v_y, phi, p, applied torque (lag), `delay` buffered commands, the attitude and
    the position integrals. `att` (kp, kv, ki) of the attitude PIV, multiplied by `level`;
    `outer` (kp, kv, ki) of the position PIV, or None for the attitude loop alone (yaw: the
    y, v_y and position-integral states are dropped). d is a torque added to the command, as
    the paper's command disturbance."""
    kp, kv, ki = (level * g for g in att)
    kpy, kvy, kiy = (0.0, 0.0, 0.0) if outer is None else outer
    ac = np.zeros((5, 5))
    ac[0, 1], ac[1, 2], ac[2, 3], ac[3, 4] = 1.0, gravity, 1.0, 1.0 / inertia
    bc = np.zeros(5)
    if lag > 0.0:
        ac[4, 4], bc[4] = -1.0 / lag, 1.0 / lag
    else:  # ideal motors: the torque state follows the command within the period
        ac[3, 4], ac[3, :] = 0.0, 0.0
        bc[3] = 1.0 / inertia
    m = np.zeros((6, 6))
    m[:5, :5], m[:5, 5] = ac * period, bc * period
    e = expm(m)
    ad, bd = e[:5, :5], e[:5, 5]
    n = 5 + delay + 2
    ia, iy = 5 + delay, 6 + delay
    err = np.zeros(n)  # e_phi = phi_d - phi, phi_d = kpy e_y + kvy e_vy + kiy int(e_y)
    err[0], err[1], err[iy], err[2] = -kpy, -kvy, kiy, -1.0
    cmd = kp * err
    cmd[3] -= kv
    cmd[ia] += ki
    a = np.zeros((n, n))
    b = np.zeros(n)
    a[:5, :5] = ad
    if delay == 0:
        a[:5, :] += np.outer(bd, cmd)
        b[:5] = bd
    else:
        a[:5, 5] = bd
        for i in range(delay - 1):
            a[5 + i, 6 + i] = 1.0
        a[4 + delay, :] = cmd
        b[4 + delay] = 1.0
    a[ia, :] = err * period
    a[ia, ia] += 1.0
    a[iy, iy], a[iy, 0] = 1.0, -period
    if outer is None:
        keep = [i for i in range(n) if i not in (0, 1, iy)]
        return a[np.ix_(keep, keep)], b[keep]
    return a, b


def chain_damping(att, outer, inertia, lag, delay, *, period: float,
                  level: float = 1.0) -> tuple[float, float]:
    """(zeta, omega rad/s) of the least damped closed-loop pole, mapped by s = ln(z) / T."""
    z = np.linalg.eigvals(chain_matrix(att, outer, inertia, lag, delay, period=period,
                                       level=level)[0])
    s = np.log(z[np.abs(z) > 1e-9].astype(complex)) / period
    zeta = -s.real / np.abs(s)
    i = int(np.argmin(zeta))
    return float(zeta[i]), float(abs(s[i]))


def level_gains(airframe: Airframe, system: str) -> dict[str, np.ndarray]:
    """(kp, kv, ki) of `system` at the representative inputs of each fuzzy level."""
    return {name: np.array(airframe.fuzzy.evaluate(system, *inp))
            for name, inp in LEVELS.items()}


def print_margins(af: Airframe, rate: float) -> None:
    """Least damped pole of each lateral chain (and yaw alone) at the Z, SP and BP levels."""
    j = {"roll": af.inertia[0, 0], "pitch": af.inertia[1, 1], "yaw": af.inertia[2, 2]}
    outer = {"roll": "y", "pitch": "x", "yaw": None}
    for system in ("roll", "pitch", "yaw"):
        lv = level_gains(af, system)
        out = None if outer[system] is None else level_gains(af, outer[system])["Z"]
        att = lv["Z"]
        print(f"{system}: Z gains kp {att[0]:.3g} kv {att[1]:.3g} ki {att[2]:.3g}; "
              + ("no outer loop" if out is None else
                 f"{outer[system]} kp {out[0]:.3g} kv {out[1]:.3g} ki {out[2]:.3g}"))
        print("  lag ms  delay  zeta(Z) omega  zeta(SP) zeta(BP)")
        for lag in LAGS:
            for delay in (*DELAYS, DELAYS[-1] + 1):
                zz, wz = chain_damping(att, out, j[system], lag, delay, period=1.0 / rate)
                ratio = {k: float(lv[k][1] / att[1]) for k in ("SP", "BP")}
                zs, _ = chain_damping(att, out, j[system], lag, delay, period=1.0 / rate,
                                      level=ratio["SP"])
                zb, _ = chain_damping(att, out, j[system], lag, delay, period=1.0 / rate,
                                      level=ratio["BP"])
                print(f"  {lag * 1e3:6g}  {delay:5d}  {zz:7.3f} {wz:5.1f}  {zs:8.3f} {zb:8.3f}")


def print_over_px4(af: Airframe, scenario: Scenario, seed: int) -> None:
    """The px4_attitude acceptance table (docs/gain_sets.md)."""
    print("| PX4 params | telemetry Hz | extra latency ms | noise | RMSE x cm | RMSE y cm | "
          "RMSE z cm | motors at 0/1 % | tilt-limit switches | at limit % | max roll, pitch ° | "
          "outcome |\n|" + "---|" * 12)
    for pname, overrides in (("airframe file", ()), ("PX4 defaults", PX4_DEFAULT_MC)):
        for rate in (250.0, 50.0):
            for extra in (0.0, 0.02, 0.04):
                for noisy in (False, True):
                    cfg = OverPx4Config(telemetry_rate=rate, extra_latency=extra,
                                        px4_overrides=overrides, seed=seed,
                                        **(OVER_PX4_NOISE if noisy else {}))
                    r = fly_over_px4(af, scenario, cfg)
                    rmse = r.rmse
                    ok = (r.crash_time is None and r.tilt_limit_switches() == 0
                          and float(np.max(rmse)) <= ATT_RMSE_MAX[noisy])
                    tilt = math.degrees(float(np.max(np.abs(r.euler[:, :2]))))
                    print(f"| {pname} | {rate:g} | {extra * 1e3:g} | {'yes' if noisy else 'no'} "
                          f"| {100 * rmse[0]:.2f} | {100 * rmse[1]:.2f} | {100 * rmse[2]:.2f} | "
                          f"{100 * r.saturated:.2f} | {r.tilt_limit_switches()} | "
                          f"{100 * float(np.mean(r.tilt_limited)):.1f} | {tilt:.1f} | "
                          f"{'ok' if ok else ('crash' if r.crash_time else 'FAIL')} |",
                          flush=True)


# ---------------------------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------------------------


def _with_overrides(gs: GainSet, overrides: list[str]) -> GainSet:
    scale = np.array(gs.scale)
    tilt = gs.tilt_max
    for item in overrides:
        key, _, value = item.partition("=")
        if key == "tilt":
            tilt = math.radians(float(value))
            continue
        system, _, output = key.partition(".")
        scale[SYSTEMS.index(system), OUTPUTS.index(output)] = float(value)
    return replace(gs, scale=scale, tilt_max=tilt)


def _row(r: DelayedFlight) -> str:
    x, y, z = (100 * v for v in r.rmse)
    out = "ok" if r.ok else ("crash" if r.crash_time is not None else
                             "flip" if r.flip_time is not None else "FAIL")
    return (f"| {r.delay} | {r.lag * 1e3:g} | {x:.2f} | {y:.2f} | {z:.2f} | "
            f"{100 * r.saturated:.2f} | {r.max_tilt_deg:.1f} | {100 * r.y_dev:.2f} | "
            f"{r.max_level:.2f} | {out} |")


HEAD = ("| extra delay (steps) | lag ms | RMSE x cm | RMSE y cm | RMSE z cm | sat % | "
        "max tilt ° | y dev cm | max kv level | outcome |\n|" + "---|" * 10)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("what", choices=("table", "fly", "noise", "margins", "attitude"))
    p.add_argument("--set", action="append", help="gain set(s) of the airframe (default: all "
                   "sets flying the cascade's attitude loop)")
    p.add_argument("--scale", nargs="*", metavar="SYSTEM.OUTPUT=V",
                   help="override factors, e.g. roll.kv=0.02 (tilt=DEG for the tilt limit)")
    p.add_argument("--delay", type=int, default=2, help="extra steps (fly)")
    p.add_argument("--lag", type=float, default=0.02, help="motor lag, s (fly)")
    p.add_argument("--delays", type=int, nargs="*", default=list(DELAYS))
    p.add_argument("--lags", type=float, nargs="*", default=list(LAGS))
    p.add_argument("--noise", action="store_true", help="gyro noise at the plant's default "
                   "density (fly, table)")
    p.add_argument("--seed", type=int, default=1, help="noise seed (fly, table)")
    p.add_argument("--seeds", type=int, default=10, help="noise seeds 1..N per cell (noise)")
    args = p.parse_args(argv)
    base = load_airframe()
    sets = load_gain_sets(base)
    layer = "attitude" if args.what == "attitude" else "actuators"
    names = args.set or [n for n, gs in sets.items() if gs.layer == layer]
    scenario = load_scenario()
    density = SensorConfig.from_airframe(base).gyro_noise_density
    noise = density if args.noise else 0.0
    for name in names:
        gs = _with_overrides(sets[name], args.scale or [])
        af = apply_gain_set(base, gs)
        rate = gs.control_rate
        print(f"\n{name} at {rate:g} Hz" + (f" (overrides {' '.join(args.scale)})"
                                          if args.scale else ""))
        if args.what == "attitude":
            print_over_px4(af, scenario, args.seed)
            continue
        if args.what == "fly":
            print(HEAD)
            print(_row(fly_delayed(af, scenario, rate, delay=args.delay, lag=args.lag,
                                   gyro_noise=noise, seed=args.seed)))
        elif args.what == "table":
            print(HEAD)
            for delay in args.delays:
                for lag in args.lags:
                    print(_row(fly_delayed(af, scenario, rate, delay=delay, lag=lag,
                                           gyro_noise=noise, seed=args.seed)), flush=True)
        elif args.what == "noise":
            print(f"flights passing of {args.seeds} (gyro noise {density:g} rad/s/sqrt(Hz), "
                  f"seeds 1..{args.seeds}); worst RMSE cm / worst sat %")
            print("| extra delay (steps) | " + " | ".join(f"lag {lag * 1e3:g} ms"
                                                          for lag in args.lags)
                  + " |\n|" + "---|" * (len(args.lags) + 1))
            for delay in args.delays:
                cells = []
                for lag in args.lags:
                    runs = [fly_delayed(af, scenario, rate, delay=delay, lag=lag,
                                        gyro_noise=density, seed=seed)
                            for seed in range(1, args.seeds + 1)]
                    worst = max(max(r.rmse) for r in runs)
                    sat = max(r.saturated for r in runs)
                    cells.append(f"{sum(r.ok for r in runs)} ({100 * worst:.2f} / "
                                 f"{100 * sat:.2f})")
                print(f"| {delay} | " + " | ".join(cells) + " |", flush=True)
        else:
            print_margins(af, rate)
    return 0


if __name__ == "__main__":
    sys.exit(main())
