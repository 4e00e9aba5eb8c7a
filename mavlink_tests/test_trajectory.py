"""The reference generator (octo_sitl/autopilot/navigation/trajectory.py) on its own, against
PX4 v1.15's position controller rules (src/modules/mc_pos_control/PositionControl/
PositionControl.cpp `_positionControl`: velocity setpoint = MPC_XY_P x position error +
velocity feedforward, constrained to MPC_XY_VEL_MAX by ControlMath::constrainXY, the position
part first). No plant: the compiled step, sim time only."""

from __future__ import annotations

import math

import numpy as np

from octo_sitl.autopilot.navigation.trajectory import (
    L_ADN,
    L_AUP,
    L_AXY,
    L_JERK,
    L_VDN,
    L_VUP,
    L_VXY,
    L_YAWRATE,
    N_L,
    N_R,
    R_P,
    R_V,
    T_GOTO,
    T_TRACK,
    traj_step,
)

DT = 0.004  # s, the control step
ACC_TILT = 9.81 * math.tan(math.radians(35.0))  # m/s^2, what offboard / follow-target get


def _limits(vxy: float = 12.0, axy: float = ACC_TILT) -> np.ndarray:
    lim = np.zeros(N_L)
    lim[L_VXY], lim[L_VUP], lim[L_VDN] = vxy, 3.0, 1.5
    lim[L_AXY], lim[L_AUP], lim[L_ADN], lim[L_JERK] = axy, 4.0, 3.0, 4.0
    lim[L_YAWRATE] = math.radians(45.0)
    return lim


def _run(r: np.ndarray, mode: int, target, velocity, lim: np.ndarray, seconds: float,
         on_step=None) -> None:
    ref, acc = np.zeros(7), np.zeros(3)
    for k in range(int(round(seconds / DT))):
        tp, tv = target(k * DT), np.asarray(velocity, dtype=float)
        traj_step(r, mode, tp, tv, 0.0, lim, DT, math.nan, ref, acc)
        if on_step is not None:
            on_step(k * DT, r)


def test_track_catches_up_with_a_moving_setpoint_and_keeps_no_lag():
    """A setpoint moving east at 5 m/s with its velocity as feedforward (offboard position +
    velocity, follow-me), 10 m ahead of a reference at rest: PX4's controller converges on it
    (P error + feedforward), so the lag goes to zero. Ours braked the position part for a
    stop that never comes (the braking curve of the whole speed, not the closing speed): it
    settled metres behind, which follow-me hid behind a velocity-only workaround."""
    speed = 5.0
    r = np.zeros(N_R)
    r[R_P + 2] = -5.0
    lags = []

    def target(t: float) -> np.ndarray:
        return np.array([0.0, 10.0 + speed * t, -5.0])

    def watch(t: float, rr: np.ndarray) -> None:
        p = target(t + DT)
        lags.append(math.hypot(p[0] - rr[R_P], p[1] - rr[R_P + 1]))
    _run(r, T_TRACK, target, (0.0, speed, 0.0), _limits(), 20.0, watch)
    print(f"\nlag behind a 5 m/s setpoint: {lags[int(5 / DT)]:.3f} m after 5 s, "
          f"{lags[-1]:.4f} m after 20 s")
    assert lags[-1] < 0.05
    assert abs(r[R_V + 1] - speed) < 0.05 and abs(r[R_V]) < 0.01


def test_track_to_a_fixed_setpoint_still_brakes_without_overshoot():
    """A fixed setpoint 40 m north, no feedforward: the reference stays within MPC_XY_VEL_MAX
    and arrives without overshooting (the braking curve, now of the closing speed, is the
    same curve when the setpoint does not move)."""
    r = np.zeros(N_R)
    peak = {"v": 0.0, "x": 0.0}

    def watch(t: float, rr: np.ndarray) -> None:
        peak["v"] = max(peak["v"], math.hypot(rr[R_V], rr[R_V + 1]))
        peak["x"] = max(peak["x"], rr[R_P])
    _run(r, T_TRACK, lambda t: np.array([40.0, 0.0, 0.0]), (0.0, 0.0, 0.0), _limits(), 25.0,
         watch)
    assert peak["v"] <= 12.0 + 1e-9
    assert peak["x"] < 40.0 + 0.05 and abs(r[R_P] - 40.0) < 0.02


def test_a_reference_faster_than_mpc_xy_vel_max_is_clamped_to_it_at_once():
    """A mode entered above MPC_XY_VEL_MAX (the reference starts at the vehicle's 8 m/s, the
    limit 3 m/s): PX4 constrains the velocity setpoint to the limit whatever its trajectory
    holds; ours then braked along MPC_ACC_HOR (2.7 s from 8 m/s at 3 m/s^2, jerk-limited)."""
    for mode in (T_GOTO, T_TRACK):
        r = np.zeros(N_R)
        r[R_V], r[R_V + 1] = 8.0 * math.cos(0.3), 8.0 * math.sin(0.3)
        speeds = []
        _run(r, mode, lambda t: np.array([200.0, 60.0, 0.0]), (0.0, 0.0, 0.0),
             _limits(vxy=3.0, axy=3.0), 2.0,
             lambda t, rr, s=speeds: s.append(math.hypot(rr[R_V], rr[R_V + 1])))
        assert max(speeds) <= 3.0 + 1e-3, mode  # (the step after the clamp: 4e-5 over)
