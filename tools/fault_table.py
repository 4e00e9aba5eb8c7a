"""The rotor-failure figures of the README: each of the eight rotors lost at t = 12 s, and
two-rotor losses (adjacent and opposite pairs), with reallocation and the baseline without.

    python tools/fault_table.py

Prints a Markdown table: outcome, detection latency, RMSE per axis (over the whole 30 s
scenario) and, for the pairs, the touchdown.
"""

from __future__ import annotations

from octo_sitl.control.airframe_tables import load_airframe
from octo_sitl.physics.faults import RotorFault
from octo_sitl.report.fault_report import rmse, touchdown
from octo_sitl.scenario import load_scenario
from octo_sitl.sim.loop import FlightConfig, fly

T_FAIL = 12.0
CASES = [(k,) for k in range(1, 9)] + [(1, 2), (2, 3), (1, 5), (3, 7)]


def row(airframe, scenario, rotors, reallocation):
    cfg = FlightConfig(rotor_faults=tuple(RotorFault(k, T_FAIL) for k in rotors),
                       reallocation=reallocation)
    res = fly(airframe, scenario, cfg)
    e = rmse(res.log)
    outcome = "crash" if res.crash_time is not None else "ok"
    if res.crash_time is not None:
        outcome += f" {res.crash_time:.2f} s"
    lat = ", ".join(f"m{k} {1000 * (t - T_FAIL):.0f}" for k, t in res.detections) or "none"
    td = touchdown(res.log, T_FAIL) if len(rotors) > 1 else None
    tds = f"{td.speed:.2f} m/s, {td.tilt_deg:.1f} deg" if td else "-"
    return (f"| {'+'.join(f'm{k}' for k in rotors)} | {'yes' if reallocation else 'no'} | "
            f"{outcome} | {lat} | {100 * e['x']:.2f} / {100 * e['y']:.2f} / "
            f"{100 * e['z']:.2f} | {tds} |")


def main() -> None:
    airframe, scenario = load_airframe(), load_scenario()
    print("| lost at 12 s | reallocation | outcome | named after (ms) | RMSE x / y / z (cm) "
          "| touchdown |")
    print("| --- | --- | --- | --- | --- | --- |")
    for rotors in CASES:
        for re in (True, False):
            print(row(airframe, scenario, rotors, re), flush=True)


if __name__ == "__main__":
    main()
