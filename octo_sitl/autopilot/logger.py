"""The autopilot's logger, as PX4 v1.15's (src/modules/logger): one ULog file per logging
session under `<run folder>/log/<YYYY-MM-DD>/<HH_MM_SS>.ulg`, with PX4's topics, formats and
intervals (octo_sitl/ulog_topics.py), every parameter ('P', changes in flight too) and the
operator messages ('L', STATUSTEXT's). `<run folder>/log.ulg` links to the latest file.

SDLOG_MODE as PX4's: -1 off, 0 from arming to disarming (the parameter's default on a
board), 1 from the first sensor sample to disarming (and again from each arming), 2 from the
first sample until the autopilot stops. (3, AUX1, is not offered.) The mode is read at each
step. Default 1, as PX4 SITL's startup sets it (ROMFS init.d-posix/rcS: `param set-default
SDLOG_MODE 1`), so a fresh vehicle has a log to list and download, as PX4 SITL has.

Rows are buffered per topic (one tuple per row) and the file is written when the session ends,
in a background thread (the lockstep loop does not wait for it; `close()` does).
"""

from __future__ import annotations

import math
import os
import platform
import threading
from collections import deque
from datetime import datetime
from pathlib import Path
from typing import Any

from octo_sitl.autopilot.interface import PARAM_INT32, FlightMode, LandedState, ParamStore
from octo_sitl.control import cascade as ctl
from octo_sitl.control import px4_multicopter as px4
from octo_sitl.ulog import ULogWriter
from octo_sitl.ulog_topics import (
    DATA_FORMAT,
    FORMATS,
    INTERVAL_US,
    SYS_NAME,
    VER_HW,
    VER_SW_RELEASE,
)

# vehicle_status.nav_state (msg/VehicleStatus.msg NAVIGATION_STATE_*)
NAV_STATE = {
    FlightMode.MANUAL: 0, FlightMode.ALTCTL: 1, FlightMode.POSCTL: 2,
    FlightMode.AUTO_MISSION: 3, FlightMode.AUTO_LOITER: 4, FlightMode.AUTO_RTL: 5,
    FlightMode.OFFBOARD: 14, FlightMode.STABILIZED: 15, FlightMode.AUTO_TAKEOFF: 17,
    FlightMode.AUTO_LAND: 18, FlightMode.AUTO_READY: 4, FlightMode.AUTO_FOLLOW_TARGET: 19,
}
ARMING_STATE_DISARMED, ARMING_STATE_ARMED = 1, 2  # VehicleStatus.msg
VEHICLE_TYPE_ROTARY_WING = 1
MAV_TYPE_OCTOROTOR = 14
PWM_DISARMED, PWM_MIN, PWM_MAX = 900.0, 1000.0, 2000.0  # PX4 SITL's actuator_outputs (pwm_out_sim)
STATUS_PERIOD_US = 500_000  # vehicle_status & co. are published at 2 Hz and on change
LAND_PERIOD_US = 1_000_000  # vehicle_land_detected at 1 Hz and on change
SDLOG_MODES = (-1, 0, 1, 2)


def define_params(params: ParamStore) -> None:
    """SDLOG_MODE (PX4's logger parameter), if the store has none yet."""
    if "SDLOG_MODE" not in params.params:
        params.define("SDLOG_MODE", 1, kind=PARAM_INT32, minimum=-1, maximum=2,
                      description="logging: -1 off, 0 arming to disarming, 1 boot to "
                      "disarming, 2 boot to shutdown (PX4 logger)")


def _nan_to_num(v: float) -> float:
    return v if v == v else 0.0


class _Session:
    """One ULog file being collected."""

    def __init__(self, path: Path, t0: int, core: Any) -> None:
        self.path = path
        params = core.params.params
        self.param_values = {n: p.value for n, p in params.items()}
        self.w = w = ULogWriter(path, t0, info={
            "sys_name": SYS_NAME, "ver_hw": VER_HW, "ver_sw": "octo-sitl",
            "ver_sw_release": ("uint32_t", VER_SW_RELEASE),
            "sys_os_name": platform.system(), "sys_toolchain": "CPython",
            "sys_toolchain_ver": platform.python_version(),
            "ver_data_format": ("uint32_t", DATA_FORMAT), "time_ref_utc": 0,
            "sys_uuid": "octo-sitl-autopilot",
        }, params={n: (int(p.value) if p.kind == PARAM_INT32 else float(p.value))
                   for n, p in params.items()})
        T = {}

        def topic(name: str, *fields: str) -> None:
            T[name] = w.topic(name, FORMATS[name]).bind(*fields)
        topic("vehicle_attitude", "timestamp", "timestamp_sample", "q")
        topic("vehicle_angular_velocity", "timestamp", "timestamp_sample", "xyz")
        topic("vehicle_local_position", "timestamp", "timestamp_sample", "ref_timestamp",
              "ref_lat", "ref_lon", "ref_alt", "x", "y", "z", "vx", "vy", "vz", "z_deriv",
              "heading", "xy_valid", "z_valid", "v_xy_valid", "v_z_valid", "xy_global",
              "z_global", "heading_good_for_control", "eph", "epv")
        topic("vehicle_global_position", "timestamp", "timestamp_sample", "lat", "lon", "alt",
              "alt_ellipsoid", "eph", "epv")
        topic("sensor_combined", "timestamp", "gyro_rad", "gyro_integral_dt",
              "accelerometer_m_s2", "accelerometer_integral_dt")
        topic("vehicle_gps_position", "timestamp", "timestamp_sample", "latitude_deg",
              "longitude_deg", "altitude_msl_m", "altitude_ellipsoid_m", "eph", "epv",
              "vel_m_s", "vel_n_m_s", "vel_e_m_s", "vel_d_m_s", "cog_rad", "vel_ned_valid",
              "fix_type", "satellites_used", "device_id")
        topic("vehicle_attitude_setpoint", "timestamp", "roll_body", "pitch_body", "yaw_body",
              "q_d", "thrust_body")
        topic("vehicle_rates_setpoint", "timestamp", "roll", "pitch", "yaw", "thrust_body")
        topic("vehicle_local_position_setpoint", "timestamp", "x", "y", "z", "vx", "vy", "vz",
              "acceleration", "thrust", "yaw", "yawspeed")
        topic("trajectory_setpoint", "timestamp", "position", "velocity", "acceleration",
              "jerk", "yaw", "yawspeed")
        topic("actuator_motors", "timestamp", "timestamp_sample", "control")
        topic("actuator_outputs", "timestamp", "noutputs", "output")
        topic("vehicle_status", "timestamp", "armed_time", "takeoff_time",
              "nav_state_timestamp", "arming_state", "nav_state", "nav_state_user_intention",
              "vehicle_type", "system_type", "system_id", "component_id", "failsafe",
              "pre_flight_checks_pass")
        topic("vehicle_control_mode", "timestamp", "flag_armed",
              "flag_multicopter_position_control_enabled", "flag_control_auto_enabled",
              "flag_control_offboard_enabled", "flag_control_position_enabled",
              "flag_control_velocity_enabled", "flag_control_altitude_enabled",
              "flag_control_climb_rate_enabled", "flag_control_attitude_enabled",
              "flag_control_rates_enabled", "flag_control_allocation_enabled")
        topic("actuator_armed", "timestamp", "armed", "ready_to_arm")
        topic("vehicle_land_detected", "timestamp", "ground_contact", "maybe_landed",
              "landed", "at_rest")
        topic("battery_status", "timestamp", "voltage_v", "voltage_filtered_v", "current_a",
              "current_filtered_a", "current_average_a", "remaining", "scale",
              "time_remaining_s", "connected", "cell_count", "warning")
        topic("failsafe_flags", "timestamp", "angular_velocity_invalid", "attitude_invalid",
              "local_altitude_invalid", "local_position_invalid", "local_velocity_invalid",
              "global_position_invalid", "auto_mission_missing",
              "offboard_control_signal_lost", "home_position_invalid", "battery_warning",
              "fd_motor_failure")
        topic("home_position", "timestamp", "lat", "lon", "alt", "x", "y", "z", "yaw",
              "update_count", "valid_alt", "valid_hpos", "valid_lpos")
        topic("vehicle_attitude_groundtruth", "timestamp", "timestamp_sample", "q")
        topic("vehicle_angular_velocity_groundtruth", "timestamp", "timestamp_sample", "xyz")
        topic("vehicle_local_position_groundtruth", "timestamp", "timestamp_sample", "x",
              "y", "z", "vx", "vy", "vz", "heading", "xy_valid", "z_valid", "v_xy_valid",
              "v_z_valid")
        topic("vehicle_global_position_groundtruth", "timestamp", "timestamp_sample", "lat",
              "lon", "alt", "alt_ellipsoid")
        self.T = T
        self.due = {name: 0 for name in T}
        self.last_key: dict[str, tuple] = {}
        self.home_count = 0

    def due_now(self, name: str, t: int) -> bool:
        if t < self.due[name]:
            return False
        self.due[name] = t + INTERVAL_US.get(name, 0)
        return True

    def on_change(self, name: str, t: int, key: tuple, period: int) -> bool:
        if key == self.last_key.get(name) and t < self.due[name]:
            return False
        self.last_key[name] = key
        self.due[name] = t + period
        return True


class AutopilotLogger:
    """PX4's logger for our autopilot: `update` once per step, `message` for each operator
    text, `close` at the end. `root` is the run folder (logs under root/log/)."""

    def __init__(self, root: Path, params: ParamStore) -> None:
        self.root = root
        self.log_dir = root / "log"
        self.params = params
        define_params(params)
        self.session: _Session | None = None
        self._was_armed = False
        self._booted = False
        self._recent: deque[tuple[int, int, str]] = deque(maxlen=32)
        self._writers: list[threading.Thread] = []
        self.files: list[Path] = []  # the files written (or being written)
        self.write_seconds: list[float] = []  # wall time of each file's write
        self._link_lock = threading.Lock()
        self._linked = -1  # index in `files` of the file log.ulg links to

    @property
    def mode(self) -> int:
        try:
            m = int(self.params.get("SDLOG_MODE"))
        except KeyError:
            return 0
        return m if m in SDLOG_MODES else 0

    # -- the session

    def _start(self, core: Any, t: int) -> None:
        now = datetime.now()
        day = self.log_dir / now.strftime("%Y-%m-%d")
        path = day / (now.strftime("%H_%M_%S") + ".ulg")
        k = 1
        while path.exists() or path in self.files:
            path = day / (now.strftime("%H_%M_%S") + f"_{k}.ulg")
            k += 1
        self.session = _Session(path, t, core)
        self.files.append(path)
        for tm, sev, text in self._recent:
            if tm >= t - 1_000_000:
                self.session.w.log(tm, sev, text)
        self._recent.clear()

    def _stop(self) -> None:
        s = self.session
        if s is None:
            return
        self.session = None
        th = threading.Thread(target=self._write, args=(s,), name="ulog-writer", daemon=False)
        th.start()
        self._writers.append(th)

    def _write(self, s: _Session) -> None:
        import time
        t0 = time.perf_counter()
        s.w.close()
        self.write_seconds.append(time.perf_counter() - t0)
        self._link_latest(s.path)

    def _link_latest(self, path: Path) -> None:
        """Link log.ulg to the written file `path` unless a later session's file is linked
        already (the writer threads finish in any order: an early long session can end its
        write after a later short one)."""
        latest = self.root / "log.ulg"
        with self._link_lock:
            index = self.files.index(path)
            if index < self._linked:
                return
            self._linked = index
            try:
                if latest.exists() or latest.is_symlink():
                    latest.unlink()
                os.link(path, latest)
            except OSError:
                pass

    def current(self) -> tuple[Path, bytes] | None:
        """The session being logged: its file's path and the ULog of what it holds so far
        (the file itself is written when the session ends), or None."""
        s = self.session
        return None if s is None else (s.path, s.w.to_bytes())

    def close(self) -> None:
        """End the session in progress and wait for every file to be written."""
        self._stop()
        for th in self._writers:
            th.join()
        self._writers.clear()

    def message(self, t: int, severity: int, text: str) -> None:
        """An operator text at sim time t (us). Those of the second before a session starts
        go in it too (the arming message comes just before the first armed step)."""
        if self.session is not None:
            self.session.w.log(t, severity, text)
        else:
            self._recent.append((t, severity, text))

    # -- per step

    def update(self, core: Any, step: Any) -> None:
        """After the core's step of `step` (SimStep: sensor, gps, truth)."""
        t = int(step.sensor.time_usec)
        armed = bool(core.armed)
        mode = self.mode
        if self.session is None:
            if (mode in (0, 1) and armed and not self._was_armed) or \
                    (mode in (1, 2) and not self._booted):
                self._start(core, t)
        elif mode in (0, 1) and self._was_armed and not armed:
            self._record(core, step, t)
            self._stop()
        self._booted = True
        self._was_armed = armed
        if self.session is not None:
            self._record(core, step, t)

    def _record(self, core: Any, step: Any, t: int) -> None:
        s = self.session
        assert s is not None
        T = s.T
        est, cmd, fc = core.estimator, core.commander, core.fc
        armed = bool(core.armed)
        nan = math.nan
        pos, vel, euler, q, rates = est.kinematic_state()
        T["vehicle_attitude"].add((t, t, *q))
        T["vehicle_angular_velocity"].add((t, t, *rates))
        home = est.home
        proj_ok = est.projection is not None
        ref = (home.latitude_deg, home.longitude_deg, home.altitude_m) if home else (0, 0, 0)
        T["vehicle_local_position"].add((
            t, t, t if home else 0, *ref, *pos, *vel, vel[2], euler[2], proj_ok, True,
            proj_ok, True, proj_ok, proj_ok, True, 0.0, 0.0))
        if proj_ok:
            lat, lon, alt = est.geodetic()
            T["vehicle_global_position"].add((t, t, lat, lon, alt, alt, 0.0, 0.0))
        sn = step.sensor
        T["sensor_combined"].add((t, *sn.gyro, 4000, *sn.accel, 4000))
        g = step.gps
        if g is not None and s.due_now("vehicle_gps_position", t):
            vn, ve, vd = g.velocity
            T["vehicle_gps_position"].add((
                t, g.time_usec, g.latitude_deg, g.longitude_deg, g.altitude_m, g.altitude_m,
                g.eph, g.epv, math.hypot(vn, ve), vn, ve, vd, math.atan2(ve, vn), True,
                g.fix_type, g.satellites, 0))
        thr = min(1.0, max(0.0, fc.commanded_thrust / fc.thrust_max)) if armed else 0.0
        if s.due_now("vehicle_attitude_setpoint", t):
            sp = cmd.attitude_setpoint if cmd.mode == FlightMode.OFFBOARD else None
            if sp is not None and sp[0] is not None:
                r, p, y = sp[0]
            else:
                a = fc.att_sp
                r, p, y = a[ctl.AS_PHI], a[ctl.AS_THETA], a[ctl.AS_PSI]
            qd = px4.euler_to_quaternion(r, p, y)
            T["vehicle_attitude_setpoint"].add((t, r, p, y, *qd, 0.0, 0.0, -thr))
        if s.due_now("vehicle_rates_setpoint", t):
            rs = fc.px4.state[px4.S_RATE_SP:px4.S_RATE_SP + 3]
            T["vehicle_rates_setpoint"].add((t, *rs, 0.0, 0.0, -thr))
        ref7, acc = fc.ref, fc.acc
        if s.due_now("vehicle_local_position_setpoint", t):
            T["vehicle_local_position_setpoint"].add((
                t, ref7[0], ref7[1], ref7[2], ref7[4], ref7[5], ref7[6], *acc, 0.0, 0.0, -thr,
                ref7[3], nan))
        if s.due_now("trajectory_setpoint", t):
            T["trajectory_setpoint"].add((t, ref7[0], ref7[1], ref7[2], ref7[4], ref7[5],
                                          ref7[6], *acc, nan, nan, nan, ref7[3], nan))
        if s.due_now("actuator_motors", t):
            out = fc.out
            T["actuator_motors"].add((t, t, *out, nan, nan, nan, nan))
        if s.due_now("actuator_outputs", t):
            c = core._controls
            pwm = [PWM_DISARMED] * 16
            if armed:
                for ch in core.amap.channels:
                    pwm[ch] = PWM_MIN + (PWM_MAX - PWM_MIN) * _nan_to_num(c[ch])
            T["actuator_outputs"].add((t, 16, *pwm))
        mode = cmd.mode
        landed = cmd.landed_state()
        key = (armed, int(mode), int(landed))
        if s.on_change("vehicle_status", t, key, STATUS_PERIOD_US):
            nav = NAV_STATE.get(mode, 4)
            why = cmd.prearm_failure()
            T["vehicle_status"].add((
                t, 0, 0, t, ARMING_STATE_ARMED if armed else ARMING_STATE_DISARMED, nav, nav,
                VEHICLE_TYPE_ROTARY_WING, MAV_TYPE_OCTOROTOR, 1, 1, False, why == ""))
            auto = mode in (FlightMode.AUTO_MISSION, FlightMode.AUTO_LOITER,
                            FlightMode.AUTO_RTL, FlightMode.AUTO_TAKEOFF, FlightMode.AUTO_LAND,
                            FlightMode.AUTO_READY, FlightMode.AUTO_FOLLOW_TARGET)
            posctl = auto or mode in (FlightMode.POSCTL, FlightMode.OFFBOARD)
            alt = posctl or mode == FlightMode.ALTCTL
            T["vehicle_control_mode"].add((
                t, armed, True, auto, mode == FlightMode.OFFBOARD, posctl, posctl, alt, alt,
                True, True, True))
            T["actuator_armed"].add((t, armed, why == ""))
            h = est.health(t)
            b = core.battery
            T["failsafe_flags"].add((
                t, not h.gyro, not h.accel, not h.baro, not proj_ok, not proj_ok, not proj_ok,
                len(cmd.mission_items) == 0,
                mode == FlightMode.OFFBOARD and not cmd.offboard_stream_ok(), home is None,
                0 if b.remaining >= 0.2 else (1 if b.remaining >= 0.1 else 2),
                core.failed_motors != 0))
        if s.on_change("vehicle_land_detected", t, (int(landed),), LAND_PERIOD_US):
            on_ground = landed == LandedState.ON_GROUND
            T["vehicle_land_detected"].add((t, on_ground, on_ground, on_ground, on_ground))
        if s.due_now("battery_status", t):
            b = core.battery
            cells = int(core.params.get("BAT1_N_CELLS"))
            T["battery_status"].add((t, b.voltage, b.voltage, b.current, b.current, b.current,
                                     b.remaining, 1.0, nan, True, cells,
                                     0 if b.remaining >= 0.2 else 1))
        if home is not None and s.home_count == 0:
            s.home_count = 1
            T["home_position"].add((t, home.latitude_deg, home.longitude_deg, home.altitude_m,
                                    0.0, 0.0, 0.0, euler[2], 1, True, True, True))
        tr = step.truth
        if tr is not None:
            T["vehicle_attitude_groundtruth"].add((t, tr.time_usec, *tr.quaternion))
            T["vehicle_angular_velocity_groundtruth"].add((t, tr.time_usec, *tr.body_rates))
            if s.due_now("vehicle_global_position_groundtruth", t):
                T["vehicle_global_position_groundtruth"].add((
                    t, tr.time_usec, tr.latitude_deg, tr.longitude_deg, tr.altitude_m,
                    tr.altitude_m))
            if proj_ok and s.due_now("vehicle_local_position_groundtruth", t):
                n, e, _ = est.projection.to_ned(tr.latitude_deg, tr.longitude_deg,
                                                tr.altitude_m)
                d = ref[2] - tr.altitude_m
                yaw = _yaw(tr.quaternion)
                T["vehicle_local_position_groundtruth"].add((
                    t, tr.time_usec, n, e, d, *tr.velocity, yaw, True, True, True, True))
        self._params(t)

    def _params(self, t: int) -> None:
        s = self.session
        assert s is not None
        rev = getattr(self.params, "revision", None)
        if rev is not None and rev == getattr(s, "rev", None):
            return
        s.rev = rev
        for n, p in self.params.params.items():
            if s.param_values.get(n) != p.value:
                s.param_values[n] = p.value
                s.w.param_changed(t, n, int(p.value) if p.kind == PARAM_INT32
                                  else float(p.value))


def armed_(core: Any) -> bool:
    return bool(core.armed)


def _yaw(q: tuple[float, float, float, float]) -> float:
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
