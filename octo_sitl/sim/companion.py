"""The fuzzy-PIV controller as an offboard companion: telemetry from an autopilot in, the
cascade at the telemetry rate, setpoints out (SPEC §8).

Two output levels:
- `actuators`: the whole cascade runs here; SET_ACTUATOR_CONTROL_TARGET carries the eight
  normalised motor commands (octo-sitl's autopilot; PX4 >= 1.14 ignores this message).
- `attitude`: navigation and altitude layers run here; SET_ATTITUDE_TARGET carries
  (phi_d, theta_d, psi_d) and the normalised collective thrust f_T / f_T,max; the autopilot's
  attitude controller and allocator do the rest (the level a real PX4 accepts).

Every setpoint is stamped with the time of the telemetry sample it answers, so a lockstep
autopilot can wait for it and two runs with the same seed are identical.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from octo_sitl.actuators import ActuatorMap
from octo_sitl.control import cascade as ctl
from octo_sitl.log import FlightLog
from octo_sitl.mavlink.offboard_client import AutopilotTimeout, OffboardClient, VehicleSample
from octo_sitl.physics import dynamics as dyn
from octo_sitl.scenario import Scenario
from octo_sitl.sim.loop import (
    COLUMNS,
    L_DIST,
    L_DIST_CMD,
    L_EULER,
    L_GAINS,
    L_GAMMA,
    L_PHI_REF,
    L_POS,
    L_PSI_REF,
    L_RATES,
    L_REF,
    L_SAT,
    L_T,
    L_THETA_REF,
    L_VEL,
    L_VREF,
    L_W,
)
from octo_sitl.sim.references import N_REF, reference_at
from octo_sitl.vehicle.airframe import Airframe
from octo_sitl.vehicle.geometry import collective_thrust_max

OUTPUTS = ("actuators", "attitude")
# ATTITUDE_QUATERNION, GLOBAL_POSITION_INT, VFR_HUD, GPS_RAW_INT, BATTERY_STATUS: not used.
UNUSED_STREAMS = (31, 33, 74, 24, 147)
MAV_RESULT_ACCEPTED = 0


@dataclass(frozen=True)
class CompanionConfig:
    """How the companion flies."""

    output: str = "actuators"  # actuators | attitude
    fuzzy: bool = True
    tilt_max: float | None = None  # rad; None: the airframe's
    preflight_s: float = 1.0  # sim seconds of setpoints before asking for OFFBOARD (> 2 Hz)
    heartbeat_timeout: float = 30.0  # s wall
    telemetry_timeout: float = 10.0  # s wall without a state sample: the link is dead
    telemetry_interval_us: int = 4000  # requested LOCAL_POSITION_NED / ATTITUDE interval
    land_timeout_s: float = 20.0  # sim seconds to wait for touchdown after the scenario


@dataclass(frozen=True)
class CompanionResult:
    """The flight as the companion saw it (the autopilot's estimate, its own commands)."""

    log: FlightLog  # t = 0 at arming (the scenario's clock); positions from the start point
    events: list[str]
    landed: bool
    start_time_usec: int  # autopilot (sim) time of t = 0
    origin: tuple[float, float, float]  # local NED of the start point, m


def _quaternion(phi: float, theta: float, psi: float) -> tuple[float, float, float, float]:
    q = np.zeros(4)
    dyn.quat_from_euler(phi, theta, psi, q)
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def fly_companion(
    client: OffboardClient,
    airframe: Airframe,
    scenario: Scenario,
    config: CompanionConfig,
    progress: Callable[[float, float], None] | None = None,
    say: Callable[[str], None] = print,
) -> CompanionResult:
    """Wait for the autopilot, stream setpoints, switch to OFFBOARD, arm, fly `scenario`
    (relative to where the vehicle stands), land and disarm."""
    if config.output not in OUTPUTS:
        raise ValueError(f"output must be one of {OUTPUTS}, got {config.output!r}")
    events: list[str] = []

    def note(text: str) -> None:
        events.append(text)
        say(text)

    cm = ctl.ControllerModel.build(airframe, fuzzy=config.fuzzy, tilt_max=config.tilt_max,
                                   disturbance=scenario.disturbance)
    amap = ActuatorMap.from_airframe(airframe)
    f_max = collective_thrust_max(airframe)

    hb = client.wait_heartbeat(config.heartbeat_timeout)
    note(f"autopilot {client.target_system}/{client.target_component} found "
         f"(autopilot type {hb.autopilot}, vehicle type {hb.type})")
    for msg_id in (32, 30):  # LOCAL_POSITION_NED, ATTITUDE
        client.set_message_interval(msg_id, config.telemetry_interval_us)
    for msg_id in UNUSED_STREAMS:  # fewer messages to decode on both sides of the link
        client.set_message_interval(msg_id, -1)
    client.wait_for(lambda m: m.get_type() == "HOME_POSITION"
                    or (m.get_type() == "SYS_STATUS"
                        and m.onboard_control_sensors_health & (1 << 28)),
                    config.heartbeat_timeout, "a home position or pre-arm health")
    note("autopilot healthy")

    first = client.next_sample(config.telemetry_timeout)
    origin = np.array(first.position)
    origin[2] = 0.0 if abs(first.position[2]) < 0.2 else first.position[2]
    r_axis, r_t0, r_delta, r_base = scenario.change_arrays()
    r_base = r_base + np.array([origin[0], origin[1], origin[2], 0.0])
    r_base[3] += first.attitude[2] - scenario.initial["psi"]

    # Pre-flight: hold setpoints for `preflight_s` of sim time, then OFFBOARD and arm.
    sample = first
    t_start = first.time_usec
    while sample.time_usec - t_start < config.preflight_s * 1e6:
        _send_hold(client, config, sample)
        sample = client.next_sample(config.telemetry_timeout)
    for _ in range(20):
        if client.set_offboard_mode() == MAV_RESULT_ACCEPTED:
            break
        _send_hold(client, config, sample)
        sample = client.next_sample(config.telemetry_timeout)
    else:
        raise AutopilotTimeout("the autopilot refused OFFBOARD")
    note("OFFBOARD")
    _send_hold(client, config, sample)
    if client.arm(True) != MAV_RESULT_ACCEPTED:
        raise AutopilotTimeout("the autopilot refused to arm")
    note("armed")

    integ = np.zeros(ctl.N_INTEG)
    gains = cm.initial_gains()
    meas = np.zeros(12)
    ref = np.zeros(N_REF)
    att_sp = np.zeros(ctl.N_ATT_SP)
    gamma, w_cmd, aux = np.zeros(4), np.zeros(8), np.zeros(4)
    rows: list[np.ndarray] = []
    t0_usec = sample.time_usec
    last_usec = sample.time_usec
    landed = False
    end_usec = t0_usec + int(scenario.duration * 1e6)
    wall0 = time.perf_counter()
    while True:
        sample = client.next_sample(config.telemetry_timeout)
        if sample.time_usec <= last_usec:
            continue
        dt = (sample.time_usec - last_usec) * 1e-6
        last_usec = sample.time_usec
        t = (sample.time_usec - t0_usec) * 1e-6
        if sample.time_usec >= end_usec:
            break
        meas[0:3], meas[3:6] = sample.position, sample.velocity
        meas[6:9], meas[9:12] = sample.attitude, sample.body_rates
        reference_at(t, r_axis, r_t0, r_delta, r_base, scenario.transition_duration, ref)
        ctl.position_control(meas, ref, dt, True, cm.params, cm.fuzzy_inputs, cm.fuzzy_outputs,
                             cm.fuzzy_rules, cm.fuzzy_input_max, integ, gains, att_sp)
        if config.output == "actuators":
            ctl.attitude_control(t, meas, att_sp, dt, True, cm.params, cm.pinv, cm.fuzzy_inputs,
                                 cm.fuzzy_outputs, cm.fuzzy_rules, cm.fuzzy_input_max, integ,
                                 gains, gamma, w_cmd, aux)
            client.send_actuators(sample.time_usec, tuple(amap.control(w) for w in w_cmd))
        else:
            gamma[:] = (att_sp[ctl.AS_THRUST], math.nan, math.nan, math.nan)
            w_cmd[:] = math.nan
            aux[:] = (att_sp[ctl.AS_PHI], att_sp[ctl.AS_THETA], 0.0, math.nan)
            client.send_attitude(sample.time_usec,
                                 _quaternion(att_sp[ctl.AS_PHI], att_sp[ctl.AS_THETA],
                                             att_sp[ctl.AS_PSI]),
                                 min(1.0, att_sp[ctl.AS_THRUST] / f_max))
        rows.append(_row(t, meas, ref, aux, gamma, w_cmd, gains, origin))
        if progress is not None and len(rows) % 250 == 0:
            progress(t, scenario.duration)
    note(f"scenario done at t = {t:.2f} s ({time.perf_counter() - wall0:.1f} s wall)")

    # Land (the paper's scenario already ends on the ground) and disarm.
    if sample.position[2] < origin[2] - 0.15:
        client.land()
        note("landing")
        deadline = sample.time_usec + int(config.land_timeout_s * 1e6)
        while sample.time_usec < deadline:
            sample = client.next_sample(config.telemetry_timeout)
            ext = client.last.get("EXTENDED_SYS_STATE")
            if ext is not None and ext.landed_state == 1:
                break
    ext = client.last.get("EXTENDED_SYS_STATE")
    landed = sample.position[2] >= origin[2] - 0.15 or (ext is not None and ext.landed_state == 1)
    result = client.arm(False, force=not landed)
    note(f"disarm {'accepted' if result == MAV_RESULT_ACCEPTED else f'result {result}'}")
    data = np.array(rows) if rows else np.empty((0, len(COLUMNS)))
    return CompanionResult(FlightLog(COLUMNS, data), events, landed, t0_usec,
                           (float(origin[0]), float(origin[1]), float(origin[2])))


def _send_hold(client: OffboardClient, config: CompanionConfig, sample: VehicleSample) -> None:
    """A harmless setpoint before take-off: idle motors / zero thrust level attitude."""
    if config.output == "actuators":
        client.send_actuators(sample.time_usec, (0.0,) * 8)
    else:
        client.send_attitude(sample.time_usec, _quaternion(0.0, 0.0, sample.attitude[2]), 0.0)


def _row(t, meas, ref, aux, gamma, w_cmd, gains, origin) -> np.ndarray:
    row = np.full(len(COLUMNS), np.nan)
    row[L_T] = t
    for a in range(3):
        row[L_POS + a] = meas[a] - origin[a]
        row[L_VEL + a] = meas[3 + a]
        row[L_EULER + a] = meas[6 + a]
        row[L_RATES + a] = meas[9 + a]
        row[L_REF + a] = ref[a] - origin[a]
        row[L_VREF + a] = ref[4 + a]
    row[L_PSI_REF] = ref[3]
    row[L_PHI_REF] = aux[ctl.A_PHI_D]
    row[L_THETA_REF] = aux[ctl.A_THETA_D]
    row[L_GAMMA:L_GAMMA + 4] = gamma
    row[L_W:L_W + 8] = w_cmd
    row[L_DIST] = 0.0
    row[L_DIST_CMD] = aux[ctl.A_DIST_CMD]
    row[L_GAINS:L_GAINS + 18] = gains.reshape(-1)
    row[L_SAT] = aux[ctl.A_N_SAT]
    return row
