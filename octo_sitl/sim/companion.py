"""The fuzzy-PIV controller as an offboard companion: telemetry from an autopilot in, the
cascade at the telemetry rate, setpoints out (SPEC §8).

Two output levels:
- `actuators`: the whole cascade runs here; SET_ACTUATOR_CONTROL_TARGET carries the eight
  normalised motor commands (octo-sitl's autopilot; PX4 >= 1.14 ignores this message).
- `attitude`: navigation and altitude layers run here; SET_ATTITUDE_TARGET carries
  (phi_d, theta_d, psi_d) and the normalised collective thrust f_T / f_T,max; the autopilot's
  attitude controller and allocator do the rest (the level a real PX4 accepts). The
  reference's acceleration is fed forward to tilt and thrust (`acc_feedforward`).

Every setpoint is stamped with the time of the telemetry sample it answers, so a lockstep
autopilot can wait for it and two runs with the same seed are identical.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from octo_sitl.actuators import ActuatorMap
from octo_sitl.control import cascade as ctl
from octo_sitl.control.feedforward import add_acceleration_feedforward
from octo_sitl.log import FlightLog
from octo_sitl.mavlink.offboard_client import (
    PX4_CUSTOM_MODE_AUTO_LAND,
    PX4_CUSTOM_MODE_OFFBOARD,
    AutopilotTimeout,
    OffboardClient,
    VehicleSample,
)
from octo_sitl.physics import dynamics as dyn
from octo_sitl.scenario import Scenario
from octo_sitl.sim.formation import Slot, slot_reference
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
from octo_sitl.sim.references import N_REF, acceleration_at, reference_at
from octo_sitl.vehicle.airframe import Airframe
from octo_sitl.vehicle.geometry import collective_thrust_max

OUTPUTS = ("actuators", "attitude")
# ATTITUDE_QUATERNION, GLOBAL_POSITION_INT, VFR_HUD, GPS_RAW_INT, BATTERY_STATUS, and the
# onboard link's other fast streams of PX4 v1.15 (mavlink_main.cpp, MAVLINK_MODE_ONBOARD):
# HIGHRES_IMU (50 Hz), ODOMETRY (30 Hz), SERVO_OUTPUT_RAW, ALTITUDE, ATTITUDE_TARGET,
# POSITION_TARGET_LOCAL_NED (10 Hz each): not used. Off, they cost neither side CPU
# (a companion on PX4 decoded about 170 of them per sim second besides its 500 telemetry
# messages: tools/bench_swarm_stack.py --cpu, cProfile).
UNUSED_STREAMS = (31, 33, 74, 24, 147, 105, 331, 36, 141, 83, 85)
MAV_RESULT_ACCEPTED = 0


@dataclass(frozen=True)
class CompanionConfig:
    """How the companion flies."""

    output: str = "actuators"  # actuators | attitude
    fuzzy: bool = True
    tilt_max: float | None = None  # rad; None: the airframe's
    preflight_s: float = 1.0  # sim seconds of setpoints before asking for OFFBOARD (> 2 Hz)
    # s wall: the autopilot's first start after an install or update compiles its numba
    # kernels (measured 33-70 s on a loaded 2-core machine, where 30 s failed the stack)
    heartbeat_timeout: float = 180.0
    telemetry_timeout: float = 10.0  # s wall without a state sample: the link is dead
    telemetry_interval_us: int = 4000  # requested LOCAL_POSITION_NED / ATTITUDE interval
    land_timeout_s: float = 30.0  # sim seconds to wait for landing and disarm after the scenario
    disarm_wait_s: float = 3.0  # sim s on the ground before asking to disarm (PX4 auto-disarms
    #                            after COM_DISARM_LAND, 2 s)
    crash_tilt: float = math.radians(60.0)  # rad: a tilt past this ends the flight as a crash
    # Attitude level: weight of the reference acceleration fed forward to tilt and thrust
    # (control/feedforward.py; PX4's attitude loop is slower than the paper's inner PIV, so
    # the navigation gains are lower and would lag an accelerating reference); 0: off. The
    # actuator level flies the paper's cascade as `fly` does, without it.
    acc_feedforward: float = 1.0
    # Extra latency (sim s) between a telemetry sample and the setpoint computed from it, to
    # test a slower link or computer: each setpoint is held back this long and then answers
    # the sample of that time (so a deterministic autopilot still gets one per sample).
    extra_latency_s: float = 0.0
    health_timeout_s: float = 60.0  # sim seconds to wait for a home position / pre-arm health
    # Without GPS (motion capture): EKF2's origin (lat deg, lon deg, alt m), sent once per sim
    # second until healthy; PX4 v1.15 sets no home and fails pre-arm in Hold without one.
    ekf_origin: tuple[float, float, float] | None = None
    # A formation slot (sim/formation.py, `stack --vehicles N`): fly the slot's reference
    # (the scenario's plus the slot's offset and its changes) relative to the slot's start,
    # where this vehicle stands; None: the scenario's reference.
    slot: Slot | None = None
    # Autopilot (sim) time, us, before which the pre-flight does not begin even when healthy:
    # N companions given one start arm together and fly the formation on one clock (in
    # lockstep, deterministically). None: as soon as healthy.
    start_usec: int | None = None


@dataclass(frozen=True)
class CompanionResult:
    """The flight as the companion saw it (the autopilot's estimate, its own commands)."""

    log: FlightLog  # t = 0 at arming (the scenario's clock); positions from the start point
    events: list[str]
    landed: bool  # ended disarmed
    start_time_usec: int  # autopilot (sim) time of t = 0
    origin: tuple[float, float, float]  # local NED of the start point, m
    failure: str = ""  # why the flight failed (failsafe, crash, not disarmed); '' if it did not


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
    ready: Callable[[], None] | None = None,
) -> CompanionResult:
    """Wait for the autopilot, stream setpoints, switch to OFFBOARD, arm, fly `scenario`
    (relative to where the vehicle stands), land and disarm. `ready` is called once the
    controller is built, before waiting for the autopilot."""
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

    _warm_up(cm)  # load the compiled kernels now, not while an autopilot waits on us
    if ready is not None:
        ready()
    hb = client.wait_heartbeat(config.heartbeat_timeout)
    note(f"autopilot {client.target_system}/{client.target_component} found "
         f"(autopilot type {hb.autopilot}, vehicle type {hb.type})")
    for msg_id in (32, 30):  # LOCAL_POSITION_NED, ATTITUDE
        client.set_message_interval(msg_id, config.telemetry_interval_us)
    for msg_id in UNUSED_STREAMS:  # fewer messages to decode on both sides of the link
        client.set_message_interval(msg_id, -1)
    # From here on every telemetry sample gets exactly one setpoint (a harmless one until
    # armed), so an autopilot in deterministic lockstep can wait for each; this first one
    # tells it the companion is there.
    _send_hold(client, config, None)
    # What arrived before (e.g. the autopilot's first HOME_POSITION, if this process was
    # already listening then) depends on start-up timing: judge health from here on only.
    client.last.clear()

    def healthy() -> bool:
        st = client.last.get("SYS_STATUS")
        return "HOME_POSITION" in client.last or (
            st is not None and bool(st.onboard_control_sensors_health & (1 << 28)))

    # The first sample may take as long as the heartbeat: a swarm plant's world starts only
    # when every vehicle's autopilot is connected (each may still be loading its kernels).
    sample = client.next_sample(max(config.telemetry_timeout, config.heartbeat_timeout))
    deadline = sample.time_usec + int(config.health_timeout_s * 1e6)
    origin_sent = None
    while not healthy():
        if config.ekf_origin is not None and (
                origin_sent is None or sample.time_usec - origin_sent >= 1_000_000):
            client.set_global_origin(*config.ekf_origin)
            origin_sent = sample.time_usec
        if sample.time_usec > deadline:
            raise AutopilotTimeout(f"no home position or pre-arm health within "
                                   f"{config.health_timeout_s:g} s of sim time")
        _send_hold(client, config, sample)
        sample = client.next_sample(config.telemetry_timeout)
    note("autopilot healthy")
    if config.start_usec is not None:
        if sample.time_usec > config.start_usec:
            note(f"healthy at {sample.time_usec * 1e-6:.3f} s, after the common start "
                 f"{config.start_usec * 1e-6:.3f} s: this vehicle starts late")
        while sample.time_usec < config.start_usec:
            _send_hold(client, config, sample)
            sample = client.next_sample(config.telemetry_timeout)

    first = sample
    origin = np.array(first.position)
    origin[2] = 0.0 if abs(first.position[2]) < 0.2 else first.position[2]
    r_axis, r_t0, r_delta, r_base = _reference_arrays(scenario, config.slot)
    r_base = r_base + np.array([origin[0], origin[1], origin[2], 0.0])
    r_base[3] += first.attitude[2] - scenario.initial["psi"]

    # Pre-flight: hold setpoints for `preflight_s` of sim time, then OFFBOARD and arm.
    t_start = first.time_usec
    while sample.time_usec - t_start < config.preflight_s * 1e6:
        _send_hold(client, config, sample)
        sample = client.next_sample(config.telemetry_timeout)
    for _ in range(20):
        accepted = client.set_offboard_mode() == MAV_RESULT_ACCEPTED
        _send_hold(client, config, sample)
        sample = client.next_sample(config.telemetry_timeout)
        if accepted:
            break
    else:
        raise AutopilotTimeout("the autopilot refused OFFBOARD")
    note("OFFBOARD")
    if client.arm(True) != MAV_RESULT_ACCEPTED:
        raise AutopilotTimeout("the autopilot refused to arm")
    armed_heartbeats = client.heartbeats  # heartbeats up to here may predate the arming
    _send_hold(client, config, sample)
    note("armed")

    integ = np.zeros(ctl.N_INTEG)
    gains = cm.initial_gains()
    meas = np.zeros(12)
    ref = np.zeros(N_REF)
    att_sp = np.zeros(ctl.N_ATT_SP)
    gamma, w_cmd, aux = np.zeros(4), np.zeros(8), np.zeros(4)
    acc = np.zeros(3)
    ff = config.acc_feedforward if config.output == "attitude" else 0.0
    rows: list[list[float]] = []
    t0_usec = sample.time_usec
    end_usec = t0_usec + int(scenario.duration * 1e6)

    delay_line: deque[tuple[int, tuple]] = deque()  # (due time_usec, setpoint)
    latency_usec = int(round(config.extra_latency_s * 1e6))
    held: list[tuple | None] = [None]  # the setpoint in force while the delay line fills

    def send(sample: VehicleSample, setpoint: tuple) -> None:
        """Send `setpoint` ('actuators', motors) or ('attitude', q, thrust) as the answer to
        `sample`, `extra_latency_s` after it was computed."""
        if latency_usec > 0:
            delay_line.append((sample.time_usec + latency_usec, setpoint))
            while delay_line and delay_line[0][0] <= sample.time_usec:
                held[0] = delay_line.popleft()[1]
            setpoint = held[0]
            if setpoint is None:
                _send_hold(client, config, sample)
                return
        if setpoint[0] == "actuators":
            client.send_actuators(sample.time_usec, setpoint[1])
        else:
            client.send_attitude(sample.time_usec, setpoint[1], setpoint[2])

    def control(sample: VehicleSample, t: float, dt: float) -> None:
        """The cascade on one sample at scenario time t; sends its setpoint."""
        meas[0:3], meas[3:6] = sample.position, sample.velocity
        meas[6:9], meas[9:12] = sample.attitude, sample.body_rates
        reference_at(t, r_axis, r_t0, r_delta, r_base, scenario.transition_duration, ref)
        ctl.position_control(meas, ref, dt, True, cm.params, cm.fuzzy_inputs, cm.fuzzy_outputs,
                             cm.fuzzy_rules, cm.fuzzy_input_max, integ, gains, att_sp)
        if config.output == "actuators":
            ctl.attitude_control(t, meas, att_sp, dt, True, cm.params, cm.pinv, cm.fuzzy_inputs,
                                 cm.fuzzy_outputs, cm.fuzzy_rules, cm.fuzzy_input_max, integ,
                                 gains, gamma, w_cmd, aux)
            send(sample, ("actuators", amap.controls(w_cmd)))
        else:
            if ff != 0.0:
                acceleration_at(t, r_axis, r_t0, r_delta, scenario.transition_duration, acc)
                add_acceleration_feedforward(meas, acc, ff, cm.params, att_sp)
            gamma[:] = (att_sp[ctl.AS_THRUST], math.nan, math.nan, math.nan)
            w_cmd[:] = math.nan
            aux[:] = (att_sp[ctl.AS_PHI], att_sp[ctl.AS_THETA], 0.0, math.nan)
            send(sample, ("attitude", _quaternion(att_sp[ctl.AS_PHI], att_sp[ctl.AS_THETA],
                                                  att_sp[ctl.AS_PSI]),
                          min(1.0, att_sp[ctl.AS_THRUST] / f_max)))

    failure = ""
    last_usec = sample.time_usec
    t = 0.0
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
        failure = _flight_failure(client, sample, t, config,
                                  client.heartbeats > armed_heartbeats)
        if failure:
            note(failure)  # the autopilot's failsafe (or the crash) has the vehicle now
            break
        control(sample, t, dt)
        rows.append(_row(t, meas, ref, aux, gamma, w_cmd, gains, origin))
        if progress is not None and len(rows) % 250 == 0:
            progress(t, scenario.duration)
    if not failure:
        note(f"scenario done at t = {t:.2f} s ({time.perf_counter() - wall0:.2f} s wall)")
    end_failure = _land_and_disarm(client, config, sample, last_usec,
                                   lambda s, dt: control(s, scenario.duration, dt), note,
                                   take_over=not failure or
                                   client.custom_mode == PX4_CUSTOM_MODE_OFFBOARD)
    failure = failure or end_failure
    landed = client.armed is False
    data = np.array(rows) if rows else np.empty((0, len(COLUMNS)))
    return CompanionResult(FlightLog(COLUMNS, data), events, landed, t0_usec,
                           (float(origin[0]), float(origin[1]), float(origin[2])), failure)


def _reference_arrays(scenario: Scenario, slot: Slot | None):
    """(axis, t0, delta, base) of the reference to fly relative to the start point: the
    scenario's, or the slot's less its offset at the start (the vehicle stands there)."""
    if slot is None:
        return scenario.change_arrays()
    r = slot_reference(scenario, slot)
    base = r.base.copy()
    base[0] -= slot.north
    base[1] -= slot.east
    return r.axis, r.t0, r.delta, base


def _tilt(sample: VehicleSample) -> float:
    """Angle between body z and NED z, rad."""
    phi, theta = sample.attitude[0], sample.attitude[1]
    return math.acos(max(-1.0, min(1.0, math.cos(phi) * math.cos(theta))))


def _flight_failure(client: OffboardClient, sample: VehicleSample, t: float,
                    config: CompanionConfig, heartbeat_fresh: bool) -> str:
    """Why the flight has failed at this sample ('' while it has not): the autopilot left
    OFFBOARD or disarmed (a failsafe or an operator: judged from a heartbeat newer than the
    arming, `heartbeat_fresh`), or the vehicle tilted past `crash_tilt` (the plant's crash
    classification)."""
    tilt = _tilt(sample)
    if tilt > config.crash_tilt:
        return f"failure: tilted {math.degrees(tilt):.0f} deg at t = {t:.2f} s (crash)"
    if not heartbeat_fresh:
        return ""
    if client.armed is False:
        return f"failure: the autopilot disarmed at t = {t:.2f} s"
    mode = client.custom_mode
    if mode is not None and mode != PX4_CUSTOM_MODE_OFFBOARD:
        return (f"failure: the autopilot left OFFBOARD at t = {t:.2f} s (custom_mode {mode}"
                f"{_last_text(client)})")
    return ""


def _last_text(client: OffboardClient) -> str:
    return f"; autopilot said: {client.status_texts[-1]!r}" if client.status_texts else ""


def _land_and_disarm(client: OffboardClient, config: CompanionConfig, sample: VehicleSample,
                     last_usec: int, hold: Callable[[VehicleSample, float], None],
                     note: Callable[[str], None], take_over: bool = True) -> str:
    """End a flight safely; returns a failure ('' when it ended disarmed on the ground).

    Never sends zero thrust or zero motors and never force-disarms: while the autopilot is
    in OFFBOARD the controller keeps flying the scenario's last reference (`hold`); AUTO.LAND
    is asked for (and asked again while the autopilot is in neither OFFBOARD nor AUTO.LAND,
    or when a disarm was refused), and a disarm is asked for only once the autopilot's land
    detector reports ON_GROUND and it has not disarmed by itself (PX4: COM_DISARM_LAND).
    After a failsafe (`take_over` False: the autopilot left OFFBOARD by itself) its own action
    is left alone; this only waits for the disarm."""
    deadline = sample.time_usec + int(config.land_timeout_s * 1e6)
    next_land_usec = sample.time_usec
    on_ground_since: int | None = None
    disarm_asked = False
    while client.armed is not False:
        if sample.time_usec > deadline:
            return (f"failure: not disarmed {config.land_timeout_s:g} s after the scenario "
                    f"(custom_mode {client.custom_mode}, on ground {client.on_ground}"
                    f"{_last_text(client)})")
        mode = client.custom_mode
        if take_over and (mode not in (PX4_CUSTOM_MODE_AUTO_LAND, PX4_CUSTOM_MODE_OFFBOARD)
                          or mode == PX4_CUSTOM_MODE_OFFBOARD):
            if sample.time_usec >= next_land_usec:
                result = client.land()
                note("landing (AUTO.LAND)" if result == MAV_RESULT_ACCEPTED
                     else f"AUTO.LAND refused (result {result}); still holding")
                next_land_usec = sample.time_usec + 1_000_000
        if client.on_ground:
            on_ground_since = sample.time_usec if on_ground_since is None else on_ground_since
            if not disarm_asked and sample.time_usec - on_ground_since > \
                    config.disarm_wait_s * 1e6:
                disarm_asked = True
                result = client.arm(False)
                note("disarm accepted" if result == MAV_RESULT_ACCEPTED
                     else f"disarm refused (result {result}); landing again")
                if result != MAV_RESULT_ACCEPTED:
                    next_land_usec = sample.time_usec  # keep landing
                    on_ground_since, disarm_asked, take_over = None, False, True
        else:
            on_ground_since = None
        if client.custom_mode == PX4_CUSTOM_MODE_OFFBOARD and client.armed:
            hold(sample, max(1e-6, (sample.time_usec - last_usec) * 1e-6))
        last_usec = sample.time_usec
        sample = client.next_sample(config.telemetry_timeout)
    note("disarmed")
    return ""


def _warm_up(cm: ctl.ControllerModel) -> None:
    """Run both cascade layers once on scratch arrays (numba loads or compiles them)."""
    meas, ref = np.zeros(12), np.zeros(N_REF)
    integ, gains, att_sp = np.zeros(ctl.N_INTEG), cm.initial_gains(), np.zeros(ctl.N_ATT_SP)
    gamma, w_cmd, aux = np.zeros(4), np.zeros(8), np.zeros(4)
    ctl.position_control(meas, ref, 0.004, True, cm.params, cm.fuzzy_inputs, cm.fuzzy_outputs,
                         cm.fuzzy_rules, cm.fuzzy_input_max, integ, gains, att_sp)
    ctl.attitude_control(0.0, meas, att_sp, 0.004, True, cm.params, cm.pinv, cm.fuzzy_inputs,
                         cm.fuzzy_outputs, cm.fuzzy_rules, cm.fuzzy_input_max, integ, gains,
                         gamma, w_cmd, aux)
    reference_at(0.0, np.zeros(1, dtype=np.int64), np.zeros(1), np.zeros(1), np.zeros(4), 1.0,
                 ref)
    acc = np.zeros(3)
    acceleration_at(0.0, np.zeros(1, dtype=np.int64), np.zeros(1), np.zeros(1), 1.0, acc)
    add_acceleration_feedforward(meas, acc, 1.0, cm.params, att_sp)


def _send_hold(client: OffboardClient, config: CompanionConfig,
               sample: VehicleSample | None) -> None:
    """A harmless setpoint before take-off (idle motors / zero thrust, level), stamped with
    the sample's time (0 without a sample)."""
    stamp = 0 if sample is None else sample.time_usec
    if config.output == "actuators":
        client.send_actuators(stamp, (0.0,) * 8)
    else:
        yaw = 0.0 if sample is None else sample.attitude[2]
        client.send_attitude(stamp, _quaternion(0.0, 0.0, yaw), 0.0)


def _row(t, meas, ref, aux, gamma, w_cmd, gains, origin) -> list[float]:
    """One log row (COLUMNS) as Python floats (np.array(rows) at the end: the same doubles
    as filling a float64 row element by element)."""
    m, r, x, o = meas.tolist(), ref.tolist(), aux.tolist(), origin.tolist()
    row = [math.nan] * len(COLUMNS)
    row[L_T] = t
    row[L_POS:L_POS + 3] = (m[0] - o[0], m[1] - o[1], m[2] - o[2])
    row[L_VEL:L_VEL + 3] = m[3:6]
    row[L_EULER:L_EULER + 3] = m[6:9]
    row[L_RATES:L_RATES + 3] = m[9:12]
    row[L_REF:L_REF + 3] = (r[0] - o[0], r[1] - o[1], r[2] - o[2])
    row[L_VREF:L_VREF + 3] = r[4:7]
    row[L_PSI_REF] = r[3]
    row[L_PHI_REF] = x[ctl.A_PHI_D]
    row[L_THETA_REF] = x[ctl.A_THETA_D]
    row[L_GAMMA:L_GAMMA + 4] = gamma.tolist()
    row[L_W:L_W + 8] = w_cmd.tolist()
    row[L_DIST] = 0.0
    row[L_DIST_CMD] = x[ctl.A_DIST_CMD]
    row[L_GAINS:L_GAINS + 18] = gains.ravel().tolist()
    row[L_SAT] = x[ctl.A_N_SAT]
    return row
