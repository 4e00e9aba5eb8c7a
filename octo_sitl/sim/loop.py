"""The in-process closed loop: references -> controller -> physics, logged per SPEC §11.

The compiled `fly_rows` composes the same kernels the plant and the autopilot use
(`control_step`, `physics_steps`, `reference_at`); Python drives it in chunks so that a
progress line can be shown and a crash ends the run cleanly.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numba as nb
import numpy as np

from octo_sitl.control import allocation as alloc
from octo_sitl.control import cascade as ctl
from octo_sitl.control import failsafe
from octo_sitl.control import failure_detector as fd
from octo_sitl.errors import ConfigError
from octo_sitl.log import EXTRA_COLUMNS, FAULT_COLUMNS, LOG_COLUMNS, FlightLog
from octo_sitl.physics import dynamics as dyn
from octo_sitl.physics.faults import RotorFault
from octo_sitl.physics.payload import Payload, applied_time
from octo_sitl.physics.plant import PhysicsModel, initial_state
from octo_sitl.physics.turbulence import air_velocity
from octo_sitl.physics.world import World
from octo_sitl.scenario import Scenario
from octo_sitl.sim.references import N_REF, reference_at
from octo_sitl.vehicle.airframe import Airframe
from octo_sitl.vehicle.geometry import effectiveness

COLUMNS = LOG_COLUMNS + EXTRA_COLUMNS + FAULT_COLUMNS
_IX = {name: i for i, name in enumerate(COLUMNS)}
L_T, L_POS, L_VEL, L_EULER, L_RATES = _IX["t"], _IX["x"], _IX["vx"], _IX["phi"], _IX["p"]
L_REF, L_PSI_REF, L_PHI_REF, L_THETA_REF = _IX["x_ref"], _IX["psi_ref"], _IX["phi_ref"], \
    _IX["theta_ref"]
L_GAMMA, L_W, L_DIST, L_GAINS = _IX["thrust"], _IX["w1"], _IX["dist_phi"], _IX["kp_x"]
L_DIST_CMD, L_VREF, L_SAT = _IX["dist_phi_cmd"], _IX["vx_ref"], _IX["saturated"]
L_HEALTH, L_DETECTED = _IX["health1"], _IX["detected_rotor"]
N_COLUMNS = len(COLUMNS)

WIND_MODELS = ("constant", "dryden")

# events array
E_FLIP, E_CRASH, E_SAT_STEPS, E_STEPS = 0, 1, 2, 3


@dataclass(frozen=True)
class FlightConfig:
    """Rates and options of an in-process flight. Defaults reproduce the paper (SPEC §4, §6)."""

    control_rate: float = 10_000.0  # Hz; the paper's gains need about 10 kHz
    physics_rate: float = 10_000.0  # Hz; an integer multiple of control_rate
    log_rate: float = 1_000.0  # Hz; control_rate must be a multiple of it
    schedule_rate: float = 1_000.0  # Hz of fuzzy gain scheduling; a multiple of log_rate
    fuzzy: bool = True  # False: the airframe's fixed gains
    tilt_max: float | None = None  # rad; None: the airframe's
    motor_time_constant: float | None = None  # s; None: the airframe's (0 for the paper)
    wind_force: tuple[float, float, float] = (0.0, 0.0, 0.0)  # N, NED (constant model)
    wind_model: str = "constant"  # constant: wind_force; dryden: drag in mean wind + gusts
    mean_wind: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m/s, NED (dryden)
    gust_intensity: str = "none"  # none | light | moderate | severe (dryden)
    seed: int = 0  # seeds the gusts
    printed_eq26: bool = False  # True: the paper's printed (inverted) Eq. (26) signs
    rotor_faults: tuple[RotorFault, ...] = ()  # injected in the plant (physics/faults.py)
    reallocation: bool = True  # False: a named rotor stays in the allocation (the baseline)
    world: World | None = None  # walls, pipes, ceiling the hull meets (None: outdoor, ground)
    payload: Payload | None = None  # heavy cargo in the plant (physics/payload.py)

    # Transport delay: rotor commands computed at step k are applied over step k + n (a
    # real-time stack or a real link adds 1-2 steps); 0 applies them at once (the paper).
    extra_delay_steps: int = 0
    # White noise of this density (rad/s/sqrt(Hz)) on the body rates the controller reads, sigma
    # density sqrt(control_rate); the plant's default is the airframe's sensors.gyroscope. 0:
    # truth feedback. Drawn from numpy's default_rng(noise_seed).
    gyro_noise_density: float = 0.0
    noise_seed: int = 1

    @classmethod
    def at_rate(cls, control_rate: float, **kw) -> FlightConfig:
        """The rates `octo-sitl fly` uses for `control_rate` Hz: physics at the control rate
        but at least 1 kHz, the log and the fuzzy scheduling at 1 kHz or the control rate if
        lower."""
        log_rate = min(1000.0, control_rate)
        return cls(control_rate=control_rate,
                   physics_rate=control_rate * max(1, math.ceil(1000.0 / control_rate)),
                   log_rate=log_rate, schedule_rate=log_rate, **kw)

    def ratios(self) -> tuple[int, int, int]:
        """(physics steps per control step, control steps per log row, control steps per
        scheduling); a clear ConfigError when the rates do not nest."""
        for name in ("control_rate", "physics_rate", "log_rate", "schedule_rate"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ConfigError(f"{name.replace('_', '-')} must be a positive number, got {v}")

        def ratio(a: float, b: float, what: str) -> int:
            n = round(a / b)
            if n < 1 or abs(n * b - a) > 1e-9 * a:
                raise ConfigError(what)
            return n

        phys = ratio(self.physics_rate, self.control_rate,
                     f"physics rate ({self.physics_rate:g} Hz) must be an integer multiple of "
                     f"the control rate ({self.control_rate:g} Hz)")
        per_row = ratio(self.control_rate, self.log_rate,
                        f"control rate ({self.control_rate:g} Hz) must be an integer multiple "
                        f"of the log rate ({self.log_rate:g} Hz)")
        sched = ratio(self.control_rate, self.schedule_rate,
                      f"control rate ({self.control_rate:g} Hz) must be an integer multiple of "
                      f"the schedule rate ({self.schedule_rate:g} Hz)")
        if per_row % sched:
            raise ConfigError(f"schedule rate ({self.schedule_rate:g} Hz) must be an integer "
                              f"multiple of the log rate ({self.log_rate:g} Hz)")
        d = self.extra_delay_steps
        if isinstance(d, bool) or not isinstance(d, int) or not 0 <= d <= 1000:
            raise ConfigError(f"extra-delay-steps must be an integer in [0, 1000], got {d!r}")
        g = self.gyro_noise_density
        if not (isinstance(g, int | float) and math.isfinite(g) and g >= 0):
            raise ConfigError(f"gyro-noise-density must be a number >= 0, got {g!r}")
        return phys, per_row, sched


@dataclass(frozen=True)
class FlightResult:
    """What a flight produced: the log and what happened."""

    log: FlightLog
    flip_time: float | None  # s, first time the body z axis pointed up
    crash_time: float | None  # s, ground impact too fast or too tilted
    crash_reason: str
    saturated_fraction: float  # fraction of control steps with any rotor at a limit
    control_steps: int
    wall_time: float  # s
    detections: tuple[tuple[int, float], ...] = ()  # (rotor 1..8, time named s) by the detector
    contacts: int = 0  # contacts of the hull with the world's geometry (a crash included)
    first_contact_time: float | None = None  # s
    max_contact_speed: float = 0.0  # m/s into the surface, the fastest contact
    last_contact: str = ""  # the primitive of the last contact, e.g. "wall 'north'"
    payload_time: float | None = None  # s, when the payload was picked up or dropped
    cpu_time: float = math.nan  # s of this process's CPU over the flight loop (benchmarks)


# inline="always": numba pastes the body into each caller (a plain call with ~40 array
# arguments per control step measured about 20 % slower than the body written in fly_rows).
# At most 30 arguments: CPython compiles a longer call as f(*args), which numba cannot inline;
# the scratch arrays stay separate (packed in a tuple too they cost ~10 % in fly).
@nb.njit(cache=True, nogil=True, inline="always")
def vehicle_step(k, row, first, dt_c, sched, s, pp, cp, pinv, fuzzy, integ, gains,
                 reference, log, events, detector, realloc, fs, gyro_noise, jj, detected,
                 w_delay, meas, ref, att_sp, gamma, aux, w_cmd, w_apply, g_sum):
    """One control step of one vehicle up to its physics, the body every loop shares
    (`fly_rows` for one vehicle, swarm_loop.swarm_rows for each): measure the state s,
    reference at t = k dt_c (s), failure detector on the commands applied over the last step
    (w_apply, 8, rad/s: w_cmd of n steps before with a transport delay of n) and the
    measured rates (a named rotor is taken out of the allocation when `realloc`; two named:
    land, control/failsafe.py), position and attitude control; on the row's `first` control
    step, log row `row` of `log` (rows, N_COLUMNS). gyro_noise (m, 3): added to the measured
    p, q, r (rad/s) at index jj, or m = 0. w_delay (n, 8): ring of the last n commands
    (transport delay of n control steps; n = 0: none); w_apply (8) gets the command to apply
    over control step k. Adds gamma to g_sum (4), counts steps and saturated steps in
    events. Grouped (under 30 arguments, so that numba can inline the call): fuzzy = (inputs,
    outputs, rules, input_max), reference = (axis, t0, delta, base, transition s), detector =
    (effectiveness, inertia, params, state); meas, ref, att_sp, gamma, aux: scratch arrays.
    Returns (detected rotor 1..8 or 0 so far, rotors at a limit this step)."""
    t = k * dt_c
    fz_in, fz_out, rules, in_max = fuzzy
    r_axis, r_t0, r_delta, r_base, r_duration = reference
    c_a, inertia, dp, ds = detector
    ctl.measurement_from_state(s, meas)
    reference_at(t, r_axis, r_t0, r_delta, r_base, r_duration, ref)
    if gyro_noise.shape[0] > 0:
        for a in range(3):
            meas[9 + a] += gyro_noise[jj, a]
    named = fd.detect(t, meas, w_apply, dt_c, sched, c_a, inertia, dp, ds)
    if named > 0:
        detected = named
        if realloc and alloc.remove_rotor(c_a, cp[ctl.C_ROTOR_OFF :], pinv, named - 1):
            cp[ctl.C_REALLOC] = 1.0
    if realloc:
        failsafe.land_reference(t, ds[fd.S_COUNT], meas, ref, fs)
    ctl.position_control(meas, ref, dt_c, sched, cp, fz_in, fz_out, rules, in_max, integ,
                         gains, att_sp)
    ctl.attitude_control(t, meas, att_sp, dt_c, sched, cp, pinv, fz_in, fz_out, rules,
                         in_max, integ, gains, gamma, w_cmd, aux)
    if first:
        log[row, L_T] = t
        for a in range(3):
            log[row, L_POS + a] = meas[a]
            log[row, L_VEL + a] = meas[3 + a]
            log[row, L_EULER + a] = meas[6 + a]
            log[row, L_RATES + a] = s[dyn.OMEGA + a]
            log[row, L_REF + a] = ref[a]
            log[row, L_VREF + a] = ref[4 + a]
        log[row, L_PSI_REF] = ref[3]
        log[row, L_PHI_REF] = aux[ctl.A_PHI_D]
        log[row, L_THETA_REF] = aux[ctl.A_THETA_D]
        log[row, L_DIST] = dyn.disturbance_torque(t, pp) if pp[dyn.P_DIST_BODY] != 0.0 else 0.0
        log[row, L_DIST_CMD] = aux[ctl.A_DIST_CMD]
        for a in range(6):
            for g in range(3):
                log[row, L_GAINS + 3 * a + g] = gains[a, g]
        for m in range(8):
            stuck = pp[dyn.P_STUCK_W + m] >= 0.0
            log[row, L_HEALTH + m] = -1.0 if stuck else pp[dyn.P_HEALTH + m]
        log[row, L_DETECTED] = detected
    for a in range(4):
        g_sum[a] += gamma[a]
    n_sat = aux[ctl.A_N_SAT]
    if n_sat > 0:
        events[E_SAT_STEPS] += 1.0
    events[E_STEPS] += 1.0
    n_delay = w_delay.shape[0]
    if n_delay > 0:
        slot = k % n_delay
        for m in range(8):
            w_apply[m] = w_delay[slot, m]
            w_delay[slot, m] = w_cmd[m]
    else:
        for m in range(8):
            w_apply[m] = w_cmd[m]
    return detected, n_sat


@nb.njit(cache=True, nogil=True)
def finish_row(row, done, phys_per_ctrl, log, g_sum, u_sum, n_sat_max):
    """Log row `row`'s mean thrusts and rotor speeds over the `done` control steps flown."""
    for a in range(4):
        log[row, L_GAMMA + a] = g_sum[a] / done
    for m in range(8):
        log[row, L_W + m] = math.sqrt(u_sum[m] / (done * phys_per_ctrl))
    log[row, L_SAT] = n_sat_max


@nb.njit(cache=True, nogil=True)
def fly_rows(step0, row0, n_rows, per_row, phys_per_ctrl, sched_every, dt_c,
             s, pp, inertia, inertia_inv, torque_map,
             cp, pinv, fz_in, fz_out, rules, in_max, integ, gains,
             r_axis, r_t0, r_delta, r_base, r_duration, log, events,
             c_a, dp, ds, realloc, fs, air, w_delay, gyro_noise, world):
    """Fly log rows row0 .. row0 + n_rows - 1 (control step step0 at the first); returns the
    number of rows written (fewer after a crash). Each control step is `vehicle_step`, then
    the physics. `air` (rows, 3): air velocity (m/s NED) per log row for the drag model, or
    empty. `w_delay` (n, 8): ring of the last n rotor commands (transport delay of n control
    steps; n = 0: none). `gyro_noise` (m, 3): added to the controller's p, q, r at the row's
    control steps (m = n_rows per_row), or m = 0. `world`: the geometry the hull meets
    (physics/collision.py; 0 rows: the ground only).
    """
    meas = np.zeros(12)
    ref = np.zeros(N_REF)
    att_sp = np.zeros(ctl.N_ATT_SP)
    gamma = np.zeros(4)
    w_cmd = np.zeros(8)
    w_apply = np.zeros(8)
    aux = np.zeros(4)
    work = np.zeros((6, dyn.N_STATE))
    u_mean = np.zeros(8)
    u_sum = np.zeros(8)
    g_sum = np.zeros(4)
    dt_p = dt_c / phys_per_ctrl
    fuzzy = (fz_in, fz_out, rules, in_max)
    reference = (r_axis, r_t0, r_delta, r_base, r_duration)
    detector = (c_a, inertia, dp, ds)
    detected = 0.0
    for m in range(8):
        if ds[fd.S_NAMED + m] == ds[fd.S_LAST_T]:
            detected = m + 1.0
    for i in range(n_rows):
        row = row0 + i
        if air.shape[0] > row:
            for a in range(3):
                pp[dyn.P_AIR + a] = air[row, a]
        u_sum[:] = 0.0
        g_sum[:] = 0.0
        n_sat_max = 0.0
        done = per_row
        for j in range(per_row):
            k = step0 + i * per_row + j
            t = k * dt_c
            detected, n_sat = vehicle_step(
                k, row, j == 0, dt_c, k % sched_every == 0, s, pp, cp, pinv, fuzzy, integ,
                gains, reference, log, events, detector, realloc, fs, gyro_noise,
                i * per_row + j, detected, w_delay, meas, ref, att_sp, gamma, aux, w_cmd,
                w_apply, g_sum)
            if n_sat > n_sat_max:
                n_sat_max = n_sat
            code = dyn.physics_steps(t, s, w_apply, dt_p, phys_per_ctrl, pp, inertia, inertia_inv,
                                     torque_map, work, u_mean, u_sum, world)
            qx, qy = s[dyn.QUAT + 1], s[dyn.QUAT + 2]
            if math.isnan(events[E_FLIP]) and 1.0 - 2.0 * (qx * qx + qy * qy) < 0.0:
                events[E_FLIP] = t + dt_c
            if code == dyn.STEP_CRASH:
                events[E_CRASH] = t + dt_c
                done = j + 1
                break
        finish_row(row, done, phys_per_ctrl, log, g_sum, u_sum, n_sat_max)
        if not math.isnan(events[E_CRASH]):
            return i + 1
    return n_rows


def last_hit_name(pp: np.ndarray, world_names: tuple[str, ...]) -> str:
    """The name of the world primitive of the hull's last contact ("" for none)."""
    k = int(pp[dyn.P_HIT_INDEX])
    return world_names[k] if 0 <= k < len(world_names) else ""


def crash_reason(pp: np.ndarray, last_hit: str, crash_t: float | None,
                 flip_t: float | None) -> str:
    """Why the flight crashed, from the physics params ("" when it did not)."""
    if crash_t is not None and pp[dyn.P_WALL_CRASHES] > 0:
        return (f"the hull hit {last_hit} at {pp[dyn.P_HIT_SPEED]:.2f} m/s (crash above "
                f"{pp[dyn.P_HULL_CRASH_SPEED]:g} m/s)")
    if crash_t is not None:
        return ("hit the ground upside down or tilted" if flip_t is not None
                else "hit the ground too fast or too tilted")
    return ""


def fly(
    airframe: Airframe,
    scenario: Scenario,
    config: FlightConfig | None = None,
    progress: Callable[[float, float], None] | None = None,
    chunk_seconds: float = 0.5,
    plant_airframe: Airframe | None = None,
) -> FlightResult:
    """Fly `scenario` with `airframe` in process; `progress(t, duration)` is called per chunk.

    `plant_airframe`: the vehicle that flies, when it is not the one the controller was
    designed for (a campaign's mass and inertia uncertainty)."""
    config = config or FlightConfig()
    phys_per_ctrl, per_row, sched_every = config.ratios()
    dt_c = 1.0 / config.control_rate
    if config.wind_model not in WIND_MODELS:
        raise ConfigError(f"wind model must be one of {WIND_MODELS}, got {config.wind_model!r}")
    dryden = config.wind_model == "dryden"
    pm = PhysicsModel.build(plant_airframe or airframe,
                            motor_time_constant=config.motor_time_constant,
                            wind_force=config.wind_force, disturbance=scenario.disturbance,
                            rotor_faults=config.rotor_faults, drag=dryden, world=config.world,
                            payload=config.payload)
    start_pos = (scenario.initial["x"], scenario.initial["y"], 0.0)
    if config.world is not None:
        config.world.check_start(start_pos, (plant_airframe or airframe).hull_radius)
    n_rows = int(round(scenario.duration * config.log_rate))
    air = (air_velocity(config.gust_intensity, config.mean_wind, scenario.duration,
                        1.0 / config.log_rate, config.seed)[: n_rows + 1]
           if dryden else np.zeros((0, 3)))
    cm = ctl.ControllerModel.build(airframe, fuzzy=config.fuzzy, tilt_max=config.tilt_max,
                                   disturbance=scenario.disturbance,
                                   printed_eq26=config.printed_eq26)
    s = initial_state(start_pos, yaw=scenario.initial["psi"])
    integ = np.zeros(ctl.N_INTEG)
    gains = cm.initial_gains()
    c_a = np.ascontiguousarray(effectiveness(airframe))
    dm = fd.DetectorModel.build(airframe, pm.params[dyn.P_MOTOR_TAU],
                                config.control_rate, config.schedule_rate)
    ds = dm.state()
    fs = failsafe.failsafe_state()
    r_axis, r_t0, r_delta, r_base = scenario.change_arrays()
    log = np.full((n_rows, N_COLUMNS), np.nan)
    events = np.array([np.nan, np.nan, 0.0, 0.0])
    chunk = max(1, int(round(chunk_seconds * config.log_rate)))
    # Before the first command arrives the rotors idle (the commands "in flight" at t = 0).
    w_delay = np.full((config.extra_delay_steps, 8), airframe.rotor_speed_min)
    sigma = config.gyro_noise_density * math.sqrt(config.control_rate)
    rng = np.random.default_rng(config.noise_seed) if sigma > 0.0 else None
    no_noise = np.zeros((0, 3))
    start, cpu0 = time.perf_counter(), time.process_time()
    row = 0
    while row < n_rows:
        n = min(chunk, n_rows - row)
        noise = no_noise if rng is None else rng.normal(0.0, sigma, (n * per_row, 3))
        done = fly_rows(row * per_row, row, n, per_row, phys_per_ctrl, sched_every, dt_c,
                        s, pm.params, pm.inertia, pm.inertia_inv, pm.torque_map,
                        cm.params, cm.pinv, cm.fuzzy_inputs, cm.fuzzy_outputs, cm.fuzzy_rules,
                        cm.fuzzy_input_max, integ, gains,
                        r_axis, r_t0, r_delta, r_base, scenario.transition_duration,
                        log, events, c_a, dm.params, ds, config.reallocation, fs, air,
                        w_delay, noise, pm.world)
        row += done
        if progress is not None:
            progress(row / config.log_rate, scenario.duration)
        if done < n:
            break
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu0
    crash_t = None if math.isnan(events[E_CRASH]) else float(events[E_CRASH])
    flip_t = None if math.isnan(events[E_FLIP]) else float(events[E_FLIP])
    pp = pm.params
    n_contacts = int(pp[dyn.P_CONTACTS])
    last_hit = last_hit_name(pp, pm.world_names)
    reason = crash_reason(pp, last_hit, crash_t, flip_t)
    steps = int(events[E_STEPS])
    return FlightResult(
        log=FlightLog(COLUMNS, log[:row]),
        flip_time=flip_t,
        crash_time=crash_t,
        crash_reason=reason,
        saturated_fraction=events[E_SAT_STEPS] / steps if steps else 0.0,
        control_steps=steps,
        wall_time=wall,
        detections=tuple(fd.named_rotors(ds)),
        contacts=n_contacts,
        first_contact_time=float(pp[dyn.P_FIRST_CONTACT_T]) if n_contacts else None,
        max_contact_speed=float(pp[dyn.P_MAX_HIT_SPEED]),
        last_contact=last_hit,
        payload_time=applied_time(pp),
        cpu_time=cpu,
    )
