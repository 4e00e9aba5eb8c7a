"""`AutopilotCore`: the fake autopilot's vehicle core (estimator + commander + flight control),
implementing the `VehicleCore` seam for the MAVLink endpoints. No sockets here.

`step(sample, gps)` runs once per HIL_SENSOR (250 Hz, sim time = sample.time_usec) and
returns the motor controls for HIL_ACTUATOR_CONTROLS (controls[0..7], or 16 when the actuator
map uses channels above 7). Commands (arm, set_mode, ...) are plain calls; events
(StatusText, MissionReached) queue up for `drain_events`. Parameters live in `params` (a
`ParamStore`); a change takes effect at the next step, in flight too.

The battery model: `battery.py`.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from pathlib import Path

import numpy as np

from octo_sitl.actuators import ActuatorMap
from octo_sitl.autopilot import params
from octo_sitl.autopilot.battery import Battery
from octo_sitl.autopilot.calibration import Calibration
from octo_sitl.autopilot.commander import SEV_INFO, SEV_WARNING, Commander
from octo_sitl.autopilot.estimator import AidingSettings, Estimator
from octo_sitl.autopilot.flight_control import FlightControl
from octo_sitl.autopilot.interface import (
    CommandResult,
    MissionItem,
    MissionReached,
    OffboardSetpoint,
    StatusText,
    VehicleKinematics,
    VehicleStatus,
)
from octo_sitl.autopilot.params import SCALE_GROUPS, LiveParams
from octo_sitl.control.airframe_tables import load_airframe
from octo_sitl.control.fuzzy import SYSTEMS
from octo_sitl.control.gain_sets import PAPER, load_gain_sets, select_gain_set
from octo_sitl.errors import ConfigError
from octo_sitl.physics.mocap import MocapSample
from octo_sitl.physics.sensors import GpsSample, SensorSample
from octo_sitl.vehicle.airframe import Airframe

# MAV_CMD_INJECT_FAILURE (PX4 vehicle_command FAILURE_UNIT_* / FAILURE_TYPE_*)
FAILURE_UNIT_GPS = 4
FAILURE_UNIT_MOTOR = 101
FAILURE_TYPE_OK = 0
FAILURE_TYPE_OFF = 1

CONTROL_RATE = 250.0  # Hz, one step per HIL_SENSOR


class AutopilotCore:
    """The vehicle core behind the MAVLink endpoints (implements `VehicleCore`)."""

    def __init__(self, airframe: Airframe | None = None, *, param_file: Path | None = None,
                 control_rate: float = CONTROL_RATE) -> None:
        self.airframe = airframe or load_airframe()
        self.control_rate = control_rate
        self.amap = ActuatorMap.from_airframe(self.airframe)
        self._events: deque[StatusText | MissionReached] = deque(maxlen=1000)
        self.calibration = Calibration()
        self.event_hook: Callable[[StatusText | MissionReached], None] | None = None
        self.gain_set_names = ["auto", PAPER, *load_gain_sets(self.airframe)]
        auto_name, auto_af, _ = select_gain_set(self.airframe, control_rate,
                                                self.amap.motor_time_constant)
        self.params = LiveParams(path=param_file)
        self._px4_names = params.define(self.params, self.airframe,
                                        math.degrees(auto_af.tilt_max), self.gain_set_names)
        warnings = self.params.load()
        for w in warnings:
            self.emit(StatusText(SEV_WARNING, w))
        self.estimator = Estimator(gps_delay=self.params.get("EKF2_GPS_DELAY") * 1e-3)
        self.fc = FlightControl(auto_af, self.amap)
        self.battery = Battery()
        self.commander = Commander(self.params, self.estimator, self.fc, self.emit)
        self._applied: tuple | None = None
        self.gain_set = auto_name
        self._apply_params()
        self._controls: tuple[float, ...] = self.fc.off()
        self.failed_motors = 0  # bit k-1: motor k's output held at 0 (failure injection)
        self.gps_off = False  # GPS failure injected: the estimator gets no GPS sample
        self._last_t: int | None = None
        self.last_sample: SensorSample | None = None  # the latest estimated from (HIGHRES_IMU)
        self._dt = 0.004  # s, the period of the last step (set by estimate)
        self._status: VehicleStatus | None = None
        self._battery_acc = 0.0
        self._battery_n = 0
        self._battery_warned = 0
        self.steps = 0
        self._warm_up()

    # -- parameters

    def _apply_params(self) -> None:
        """Push the parameters into the parts (called when any changed)."""
        g = self.params.get
        self._rev = self.params.revision
        self.commander.refresh_params()
        self.estimator.gps_delay = g("EKF2_GPS_DELAY") * 1e-3
        self.estimator.configure(AidingSettings(
            gps_ctrl=int(g("EKF2_GPS_CTRL")), ev_ctrl=int(g("EKF2_EV_CTRL")),
            hgt_ref=int(g("EKF2_HGT_REF")), mag_type=int(g("EKF2_MAG_TYPE")),
            ev_delay_s=g("EKF2_EV_DELAY") * 1e-3, noaid_tout_s=g("EKF2_NOAID_TOUT") * 1e-6))
        self.fc.feedforward = g("OCT_ACC_FF")
        try:
            self.fc.configure_px4({n: g(n) for n in self._px4_names})
        except ConfigError as e:
            self.emit(StatusText(SEV_WARNING, f"PX4 parameters not applied: {e}"[:200]))
        b = self.battery
        b.cells, b.capacity_mah, b.r_internal = (int(g("BAT1_N_CELLS")), g("BAT1_CAPACITY"),
                                                 g("BAT1_R_INTERNAL"))
        scales = np.ones((len(SYSTEMS), 3))
        for group, systems in SCALE_GROUPS.items():
            for j, k in enumerate(("KP", "KV", "KI")):
                for s in systems:
                    scales[s, j] = g(f"OCT_{group}_{k}")
        key = (int(g("OCT_GAIN_SET")), int(g("OCT_FUZZY")), g("OCT_TILT_MAX"),
               tuple(scales.ravel()))
        if key == self._applied:
            return
        index = key[0]
        requested = None if index == 0 else self.gain_set_names[index]
        name, af, notes = select_gain_set(self.airframe, self.control_rate,
                                          self.amap.motor_time_constant, requested,
                                          fuzzy=bool(key[1]))
        self.fc.configure(af, tilt_max=math.radians(key[2]), fuzzy=bool(key[1]), scales=scales)
        if self._applied is None or key[:2] != self._applied[:2]:
            self.gain_set = name
            self.emit(StatusText(SEV_INFO, f"Gain set {name} ({'fuzzy' if key[1] else 'fixed'})"))
            for n in notes:
                if n.startswith("warning"):
                    self.emit(StatusText(SEV_WARNING, n[:200]))
        self._applied = key

    def _warm_up(self) -> None:
        """Run the compiled kernels once (numba loads or compiles them) on scratch state."""
        fc = self.fc
        meas = np.zeros(12)
        fc.position(0.0, meas, 0.004)
        fc.attitude(0.0, meas, 0.004, (0.0, 0.0, 0.0), None, 1.0)
        fc.attitude(0.0, meas, 0.004, None, (0.0, 0.0, 0.0), 1.0)
        fc.actuators((0.0,) * 8)
        fc.reset()
        fc.off()
        from octo_sitl.autopilot import estimator as E
        from octo_sitl.autopilot.navigation.trajectory import traj_step
        x = np.zeros(E.N_X)
        x[E.X_Q] = 1.0
        hist = np.full((E.HIST, E.N_H), -1.0)
        E.imu_step(x, hist, 0, 0.0, 0.0, 0.0, -9.8, 0.0, 0.0, 0.0, 2e-5, 0.0, 4e-5, True, 488.0,
                   0.02, 0.004, self.estimator.k, np.zeros(12))
        E.gps_step(x, hist, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, self.estimator._gps_gains, 0.1)
        E.ev_step(x, hist, 0.0, 0.0, 0.0, 0.0, 0.0, True, True, True, 5.0, 1.0, 0.1, 0.01, False)
        E.align(x, 0.0, 0.0, -9.8, 2e-5, 0.0, 4e-5, 0.0, False)
        r = np.zeros(10)
        traj_step(r, 0, np.zeros(3), np.zeros(3), 0.0, self.commander.lim, 0.004, math.nan,
                  np.zeros(7), np.zeros(3))

    def reset_vehicle(self) -> None:
        """A new simulator connection: forget the estimate, disarm, land; keep parameters,
        the mission, the geofence and the rally points."""
        self.estimator.reset()
        c = self.commander
        items, current = c.mission_items, c.mission_current
        fence, rally = c.fence, c.rally_points
        self.commander = Commander(self.params, self.estimator, self.fc, self.emit)
        self.commander.mission_items, self.commander.mission_current = items, current
        self.commander.fence, self.commander.rally_points = fence, rally
        self.fc.reset()
        self.fc.off()
        self._last_t = None
        self._status = None
        self._controls = self.fc.off()

    # -- events

    def emit(self, event: StatusText | MissionReached) -> None:
        """Queue an event for the endpoints (and pass it to `event_hook`, e.g. a log)."""
        self._events.append(event)
        if self.event_hook is not None:
            self.event_hook(event)

    def drain_events(self) -> list[StatusText | MissionReached]:
        if not self._events:  # the common case, every step
            return []
        out = list(self._events)
        self._events.clear()
        return out

    # -- the control step

    def step(self, sample: SensorSample, gps: GpsSample | None = None,
             vision: MocapSample | None = None) -> tuple[float, ...]:
        """One control step at sample.time_usec: estimate, decide, control. Returns the motor
        controls (a repeated or older sample returns the last controls unchanged)."""
        if self.estimate(sample, gps, vision):
            return self.control()
        return self._controls

    def estimate(self, sample: SensorSample, gps: GpsSample | None = None,
                 vision: MocapSample | None = None) -> bool:
        """First half of a step: the estimator takes the sample (the published status now
        describes time sample.time_usec). False for a repeated or older sample."""
        t = sample.time_usec
        last = self._last_t
        if last is not None and t <= last:
            return False
        self._dt = 1.0 / self.control_rate if last is None else min((t - last) * 1e-6, 0.02)
        self._last_t = t
        if self.params.revision != self._rev:
            self._apply_params()
        self.estimator.update(sample, None if self.gps_off else gps, vision)
        self.last_sample = sample
        for line in self.calibration.step(t, sample.accel):
            self.emit(line)
        self._status = None
        return True

    def calibrate(self, params: tuple[float, ...]) -> tuple[CommandResult, str]:
        """MAV_CMD_PREFLIGHT_CALIBRATION (its seven params), run by `calibration`."""
        return self.calibration.start(params, self._last_t or 0, self.armed)

    def inject_failure(self, unit: int, kind: int, instance: int) -> tuple[CommandResult, str]:
        """MAV_CMD_INJECT_FAILURE as PX4 v1.15 SITL takes it (DENIED unless SYS_FAILURE_EN = 1,
        mavlink_receiver.cpp), type 0 OK / 1 OFF. Unit 101 motor, instance 1..8 or 0 = all
        (commander/failure_detector/FailureInjector.cpp): an OFF motor's output goes to 0 in
        HIL_ACTUATOR_CONTROLS, so its rotor runs down to the minimum speed. Unit 4 GPS, any
        instance (simulation/simulator_mavlink/SimulatorMavlink.cpp blocks the receiver): the
        estimator gets no GPS sample until OK; without a position the commander lands blind
        (`failsafe.position_loss`)."""
        if int(self.params.get("SYS_FAILURE_EN")) != 1:
            return CommandResult.DENIED, "Failure injection disabled (SYS_FAILURE_EN)"
        if unit == FAILURE_UNIT_GPS and kind in (FAILURE_TYPE_OK, FAILURE_TYPE_OFF):
            self.gps_off = kind == FAILURE_TYPE_OFF
            self.emit(StatusText(SEV_WARNING if self.gps_off else SEV_INFO,
                                 f"Failure injection: GPS {'off' if self.gps_off else 'ok'}"))
            return CommandResult.ACCEPTED, ""
        if unit != FAILURE_UNIT_MOTOR or kind not in (FAILURE_TYPE_OK, FAILURE_TYPE_OFF):
            return CommandResult.UNSUPPORTED, ""
        if not 0 <= instance <= len(self.amap.channels):
            return CommandResult.DENIED, f"no motor {instance}"
        bits = (1 << len(self.amap.channels)) - 1 if instance == 0 else 1 << (instance - 1)
        if kind == FAILURE_TYPE_OFF:
            self.failed_motors |= bits
        else:
            self.failed_motors &= ~bits
        which = "all motors" if instance == 0 else f"motor {instance}"
        self.emit(StatusText(SEV_WARNING if kind == FAILURE_TYPE_OFF else SEV_INFO,
                             f"Failure injection: {which} {'off' if kind else 'ok'}"))
        return CommandResult.ACCEPTED, ""

    def _without_failed_motors(self, out: tuple[float, ...]) -> tuple[float, ...]:
        c = list(out)
        for k, ch in enumerate(self.amap.channels):
            if self.failed_motors & (1 << k):
                c[ch] = 0.0
        return tuple(c)

    def control(self) -> tuple[float, ...]:
        """Second half of a step: the commander decides and flight control answers with the
        motor controls for the sample `estimate` took (setpoints received in between count)."""
        t, dt = self._last_t, self._dt
        est = self.estimator
        cmd = self.commander
        kind = cmd.update(t, dt)
        fc = self.fc
        ts = t * 1e-6
        if kind == FlightControl.POSITION:
            out = fc.position(ts, est.meas, dt)
        elif kind == FlightControl.ATTITUDE and cmd.attitude_setpoint is not None:
            e, r, th = cmd.attitude_setpoint
            fc.landed = cmd.landed
            out = fc.attitude(ts, est.meas, dt, e, r, th)
        elif kind == FlightControl.ACTUATORS:
            out = fc.actuators(cmd.offboard_sp.motors)  # type: ignore[union-attr]
        elif kind == FlightControl.IDLE:
            out = fc.idle()
        else:
            out = fc.off()
        if self.failed_motors:
            out = self._without_failed_motors(out)
        self._controls = out
        self.steps += 1
        self._status = None
        # battery, integrated over 25 steps (10 Hz)
        if cmd.armed:
            w = fc.w_cmd
            self._battery_acc += float(np.dot(w, w * w)) * dt
        self._battery_n += 1
        if self._battery_n >= 25:
            self._battery_update()
        return out

    def _battery_update(self) -> None:
        b = self.battery
        span = self._battery_n / self.control_rate
        ct = self.fc.thrust_coefficient
        mean = self._battery_acc / span * ct ** 1.5  # sum f^1.5, N^1.5
        b.draw(mean, span)
        self._battery_acc = 0.0
        self._battery_n = 0
        for level, text, sev in ((0.2, "Low battery", SEV_WARNING),
                                 (0.1, "Critical battery: land now", 2)):
            if b.remaining < level and self._battery_warned < (1 if level == 0.2 else 2):
                self._battery_warned = 1 if level == 0.2 else 2
                self.emit(StatusText(sev, f"{text} ({b.remaining * 100:.0f} % remaining)"))

    # -- VehicleCore

    @property
    def armed(self) -> bool:
        return self.commander.armed

    @property
    def last_setpoint_stamp_usec(self) -> int:
        """The newest time_usec stamp of the offboard setpoints received (-1: none)."""
        return self.commander.last_setpoint_stamp_usec

    @property
    def offboard_streaming(self) -> bool:
        """The latest offboard setpoint is younger than COM_OF_LOSS_T (sim time)."""
        return self.commander.offboard_stream_ok()

    def kinematics(self) -> VehicleKinematics:
        """What `status()` says of time, estimate and mission item, without the rest (for the
        telemetry streamed every step)."""
        s = self._status
        if s is not None:
            return VehicleKinematics(s.time_usec, s.position, s.velocity, s.attitude,
                                     s.quaternion, s.body_rates, s.mission_current)
        pos, vel, euler, q, rates = self.estimator.kinematic_state()
        return VehicleKinematics(self._last_t or 0, pos, vel, euler, q, rates,
                                 self.commander.mission_current)

    def status(self) -> VehicleStatus:
        if self._status is not None:
            return self._status
        est, cmd = self.estimator, self.commander
        t = self._last_t or 0
        h = est.health(t)
        why = cmd.prearm_failure()
        lat, lon, alt = est.geodetic()
        home = est.home
        g = est.last_gps
        nan = math.nan
        self._status = VehicleStatus(
            time_usec=t,
            armed=cmd.armed,
            mode=cmd.mode,
            landed_state=cmd.landed_state(),
            position=est.position,
            velocity=est.velocity,
            attitude=est.euler,
            quaternion=est.quaternion,
            body_rates=est.body_rates,
            latitude_deg=lat,
            longitude_deg=lon,
            altitude_amsl_m=alt,
            home=None if home is None else (home.latitude_deg, home.longitude_deg,
                                            home.altitude_m),
            gps_fix_type=0 if g is None else g.fix_type,
            gps_satellites=0 if g is None else g.satellites,
            gps_eph_m=nan if g is None else g.eph,
            gps_epv_m=nan if g is None else g.epv,
            gps_latitude_deg=nan if g is None else g.latitude_deg,
            gps_longitude_deg=nan if g is None else g.longitude_deg,
            gps_altitude_m=nan if g is None else g.altitude_m,
            gps_velocity=(nan, nan, nan) if g is None else g.velocity,
            sensors_healthy={"gyro": h.gyro, "accel": h.accel, "mag": h.mag, "baro": h.baro,
                             "gps": h.gps},
            armable=why == "",
            prearm_failure=why,
            battery_voltage=self.battery.voltage,
            battery_remaining=self.battery.remaining,
            mission_current=cmd.mission_current,
            mission_count=len(cmd.mission_items),
            throttle=(min(1.0, max(0.0, self.fc.commanded_thrust / self.fc.thrust_max))
                      if cmd.armed else 0.0),
        )
        return self._status

    def _done(self, res: tuple[CommandResult, str]) -> tuple[CommandResult, str]:
        self._status = None
        return res

    def arm(self, force: bool = False) -> tuple[CommandResult, str]:
        return self._done(self.commander.arm(force))

    def disarm(self, force: bool = False) -> tuple[CommandResult, str]:
        return self._done(self.commander.disarm(force, "forced" if force else ""))

    def set_mode(self, custom_mode: int) -> tuple[CommandResult, str]:
        return self._done(self.commander.set_mode(custom_mode))

    def takeoff(self, altitude_m: float | None = None) -> tuple[CommandResult, str]:
        return self._done(self.commander.takeoff(altitude_m))

    def land(self) -> tuple[CommandResult, str]:
        return self._done(self.commander.land())

    def return_to_launch(self) -> tuple[CommandResult, str]:
        return self._done(self.commander.return_to_launch())

    def set_mission(self, items: list[MissionItem]) -> tuple[CommandResult, str]:
        return self._done(self.commander.set_mission(items))

    def mission(self) -> list[MissionItem]:
        return list(self.commander.mission_items)

    def set_current_mission_item(self, seq: int) -> tuple[CommandResult, str]:
        return self._done(self.commander.set_current_mission_item(seq))

    def start_mission(self) -> tuple[CommandResult, str]:
        return self._done(self.commander.start_mission())

    def start_landing(self) -> tuple[CommandResult, str]:
        """MAV_CMD_DO_LAND_START: jump to the mission's landing sequence."""
        return self._done(self.commander.start_landing())

    def reposition(self, lat: float | None, lon: float | None, alt: float | None,
                   yaw: float | None, speed: float | None = None) -> tuple[CommandResult, str]:
        """MAV_CMD_DO_REPOSITION: lat/lon deg, altitude m above home, yaw rad (None: keep),
        ground speed m/s (None or <= 0: MPC_XY_CRUISE)."""
        return self._done(self.commander.reposition(lat, lon, alt, yaw, speed))

    def orbit(self, radius: float, velocity: float, yaw_behaviour: float, lat: float,
              lon: float, alt: float | None) -> tuple[CommandResult, str]:
        """MAV_CMD_DO_ORBIT: radius m (sign: direction), speed m/s, yaw behaviour, centre
        lat/lon deg, altitude m above home (NaN / None: keep)."""
        return self._done(self.commander.orbit(radius, velocity, yaw_behaviour, lat, lon, alt))

    @property
    def orbit_status(self) -> tuple[float, float, float, float, int] | None:
        """The orbit being flown (ORBIT_EXECUTION_STATUS): signed radius m (+ clockwise),
        centre latitude, longitude deg, altitude m AMSL, yaw behaviour; None: not orbiting."""
        o = self.commander.orbit_status
        proj = self.estimator.projection
        if o is None or proj is None:
            return None
        lat, lon, alt = proj.to_geodetic(*o.center)
        return o.radius, lat, lon, alt, o.yaw_behaviour

    def follow_target(self, lat: float, lon: float, alt_amsl: float,
                      velocity: tuple[float, float, float] | None) -> None:
        """FOLLOW_TARGET: the target at lat/lon deg, alt m AMSL, velocity NED m/s (None:
        unknown); dropped before home is set."""
        ned = self.to_local(lat, lon, alt_amsl)
        if ned is not None:
            self.commander.follow_target_fix(ned, velocity)

    def manual_control(self, x: float, y: float, z: float, r: float) -> None:
        """MANUAL_CONTROL / RC override sticks: x, y, r in [-1, 1], z throttle in [0, 1]."""
        self.commander.manual_control(x, y, z, r)

    def to_local(self, lat: float, lon: float, alt_amsl: float
                 ) -> tuple[float, float, float] | None:
        """A global position in the local NED frame from home, m (None before home is set)."""
        est = self.estimator
        if est.projection is None or est.home is None:
            return None
        return est.projection.to_ned(lat, lon, alt_amsl)

    def set_global_origin(self, lat: float, lon: float, alt_amsl: float) -> bool:
        """SET_GPS_GLOBAL_ORIGIN (deg, deg, m AMSL): the estimator's origin and home where GPS
        gives none (False: refused)."""
        ok = self.estimator.set_origin(lat, lon, alt_amsl)
        if ok:
            self.emit(StatusText(SEV_INFO, f"New NED origin (LLA): {lat:.7f}, {lon:.7f}, "
                                           f"{alt_amsl:.3f}"))
        self._status = None
        return ok

    def set_geofence(self, items: list[MissionItem]) -> tuple[CommandResult, str]:
        return self._done(self.commander.set_geofence(items))

    def set_rally(self, items: list[MissionItem]) -> tuple[CommandResult, str]:
        return self._done(self.commander.set_rally(items))

    def offboard_setpoint(self, setpoint: OffboardSetpoint) -> None:
        self.commander.offboard_setpoint(setpoint)
