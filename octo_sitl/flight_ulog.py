"""A flight log (log.py, SPEC §11 columns) as a ULog file with PX4 v1.15's topics
(ulog_topics.py), so Flight Review, PlotJuggler and pyulog read `fly`, `plant`, `companion`
and `stack` runs as they read PX4's logs. One sample per log row, the row's time as the
timestamp (us); values are the log's (float32 in the file where PX4's field is a float).

What maps (and nothing else: PX4 has no topic for the fuzzy gains or for rotor speeds in
rad/s):

- truth: vehicle_local_position_groundtruth (x, y, z, vx, vy, vz, m and m/s NED; heading =
  psi), vehicle_attitude_groundtruth (q from phi, theta, psi, ZYX Euler),
  vehicle_angular_velocity_groundtruth (xyz = p, q, r, rad/s FRD)
- `state_is_estimate`: the same as vehicle_local_position / vehicle_attitude /
  vehicle_angular_velocity (`fly` and `companion`: the controller flies on that state)
- references: trajectory_setpoint and vehicle_local_position_setpoint (x_ref, y_ref, z_ref,
  vx_ref.., yaw = psi_ref), vehicle_attitude_setpoint (roll_body, pitch_body, yaw_body =
  phi_ref, theta_ref, psi_ref; q_d from them)
- the plant's controls c1..c8 (0..1, what HIL_ACTUATOR_CONTROLS drove): actuator_motors
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from octo_sitl.log import FlightLog
from octo_sitl.ulog import ULogWriter
from octo_sitl.ulog_topics import FORMATS, SYS_NAME, VER_SW_RELEASE


def euler_to_quaternion(phi: np.ndarray, theta: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """(n, 4) body->NED quaternions (w, x, y, z) of ZYX Euler angles (rad)."""
    cr, sr = np.cos(phi / 2), np.sin(phi / 2)
    cp, sp = np.cos(theta / 2), np.sin(theta / 2)
    cy, sy = np.cos(psi / 2), np.sin(psi / 2)
    return np.stack([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy], axis=1)


def _finite_rows(log: FlightLog, cols: tuple[str, ...]) -> np.ndarray:
    ok = np.ones(len(log), bool)
    for c in cols:
        ok &= np.isfinite(log[c])
    return ok


def write_flight_ulog(log: FlightLog, path: Path, *, source: str,
                      state_is_estimate: bool = False, time_column: str = "t",
                      time_unit: float = 1.0,
                      params: dict[str, int | float] | None = None) -> int:
    """Write `log` to `path` as ULog; returns the file's size in bytes. `source` names the
    command (ver_hw, e.g. "OCTO_SITL_FLY"); `time_column` holds the rows' time in
    `time_unit` s (the plant: time_usec, 1e-6)."""
    t_s = log[time_column] * time_unit
    keep = np.isfinite(t_s)
    t_us = np.round(np.where(keep, t_s, 0.0) * 1e6).astype(np.int64)
    t0 = int(t_us[keep][0]) if keep.any() else 0
    w = ULogWriter(path, max(t0, 0), info={
        "sys_name": SYS_NAME, "ver_hw": source, "ver_sw": "octo-sitl",
        "ver_sw_release": ("uint32_t", VER_SW_RELEASE), "sys_toolchain": "CPython",
    }, params=dict(params or {}))

    def topic(name: str, rows: np.ndarray, **fields: np.ndarray) -> None:
        rows = rows & keep & (t_us >= 0)
        if not rows.any():
            return
        tp = w.topic(name, FORMATS[name])
        r = tp.empty(int(rows.sum()))
        r["timestamp"] = t_us[rows]
        if "timestamp_sample" in r.dtype.names:
            r["timestamp_sample"] = t_us[rows]
        for k, v in fields.items():
            r[k] = v[rows] if v.ndim == 1 else v[rows, :]
        tp.append(r)

    everything = np.ones(len(log), bool)
    state = ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "p", "q", "r")
    if all(c in log for c in state):
        ok = _finite_rows(log, state)
        q = euler_to_quaternion(log["phi"], log["theta"], log["psi"])
        rates = np.stack([log["p"], log["q"], log["r"]], axis=1)
        pos = {c: log[c] for c in ("x", "y", "z", "vx", "vy", "vz")}
        valid = np.ones(len(log), np.uint8)
        for suffix in ("_groundtruth", "") if state_is_estimate else ("_groundtruth",):
            topic("vehicle_local_position" + suffix, ok, **pos, heading=log["psi"],
                  xy_valid=valid, z_valid=valid, v_xy_valid=valid, v_z_valid=valid)
            topic("vehicle_attitude" + suffix, ok, q=q)
            topic("vehicle_angular_velocity" + suffix, ok, xyz=rates)
    ref = ("x_ref", "y_ref", "z_ref", "psi_ref")
    if all(c in log for c in ref):
        ok = _finite_rows(log, ref)
        nan = np.full(len(log), math.nan)
        vel = [log[c] if c in log else nan for c in ("vx_ref", "vy_ref", "vz_ref")]
        pos3 = np.stack([log["x_ref"], log["y_ref"], log["z_ref"]], axis=1)
        topic("trajectory_setpoint", ok, position=pos3, velocity=np.stack(vel, axis=1),
              acceleration=np.full((len(log), 3), math.nan),
              jerk=np.full((len(log), 3), math.nan), yaw=log["psi_ref"], yawspeed=nan)
        topic("vehicle_local_position_setpoint", ok, x=log["x_ref"], y=log["y_ref"],
              z=log["z_ref"], vx=vel[0], vy=vel[1], vz=vel[2], yaw=log["psi_ref"],
              yawspeed=nan, acceleration=np.full((len(log), 3), math.nan),
              thrust=np.full((len(log), 3), math.nan))
    att = ("phi_ref", "theta_ref", "psi_ref")
    if all(c in log for c in att):
        ok = _finite_rows(log, att)
        topic("vehicle_attitude_setpoint", ok, roll_body=log["phi_ref"],
              pitch_body=log["theta_ref"], yaw_body=log["psi_ref"],
              q_d=euler_to_quaternion(log["phi_ref"], log["theta_ref"], log["psi_ref"]),
              thrust_body=np.full((len(log), 3), math.nan))
    controls = tuple(f"c{k}" for k in range(1, 9))
    if all(c in log for c in controls):
        c = np.full((len(log), 12), math.nan)
        c[:, :8] = np.stack([log[k] for k in controls], axis=1)
        topic("actuator_motors", everything, control=c)
    return w.close()
