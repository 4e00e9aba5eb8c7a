"""Manual control input (MANUAL_CONTROL, RC_CHANNELS_OVERRIDE: virtual joysticks, MAVProxy's
`rc`) and what the manual modes make of it, after PX4 v1.15's flight tasks
(src/modules/flight_mode_manager/tasks/ManualPosition, ManualAltitude) and
mc_att_control's stabilized mode:

- sticks: x pitch (forward +), y roll (right +), r yaw (right +) in [-1, 1], z throttle in
  [0, 1] (0.5 centre); a dead zone of MAN_DEADZONE around the centres;
- POSCTL and ALTCTL: the sticks command velocities (x, y up to MPC_VEL_MANUAL in the heading
  frame; z above/below the centre up to MPC_Z_VEL_MAX_UP / _DN; yaw rate up to
  MPC_MAN_Y_MAX); centred sticks hold the position (ALTCTL is flown like POSCTL here: the
  horizontal position is held too, a documented simplification);
- MANUAL and STABILIZED: roll and pitch angles up to MPC_MAN_TILT_MAX, yaw rate, throttle as
  the collective thrust (0..1 of the maximum);
- input older than COM_RC_LOSS_T s (sim time) is lost: the modes hold the position, and the
  commander runs PX4's manual-control-loss failsafe (NAV_RCL_ACT, `failsafe.py`); armed, a
  switch to one of these modes without fresh input is refused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# PX4 v1.15 Commander::run() updates its health and arming checks (failsafe_flags, among them
# manual_control_signal_lost) at 10 Hz, "Run arming checks @ 10Hz" (or on a status change), and
# handles commands after them: new manual input counts from the first check after it came.
HEALTH_CHECK_PERIOD_US = 100_000


def seen_by_checks(since_us: int, now_us: int) -> bool:
    """Whether a 10 Hz health check (at multiples of HEALTH_CHECK_PERIOD_US, sim us) ran after
    since_us and by now_us: the input that came at since_us is valid for a mode switch now."""
    first = (since_us // HEALTH_CHECK_PERIOD_US + 1) * HEALTH_CHECK_PERIOD_US
    return now_us >= first


@dataclass
class Sticks:
    """The latest manual input and when it came (sim us)."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.5
    r: float = 0.0
    time_us: int = -(10**12)
    since_us: int = -(10**12)  # the start of the input's fresh run (sim us)

    def fresh(self, now_us: int, loss_t: float) -> bool:
        return (now_us - self.time_us) * 1e-6 <= loss_t


def deadzone(v: float, dz: float) -> float:
    """PX4's expo-free dead zone: 0 inside +-dz, rescaled to reach +-1 at the ends."""
    if abs(v) <= dz:
        return 0.0
    return math.copysign((abs(v) - dz) / (1.0 - dz), v)


def velocity_command(s: Sticks, yaw: float, v_xy: float, v_up: float, v_dn: float,
                     dz: float) -> tuple[float, float, float]:
    """POSCTL/ALTCTL: NED velocity (m/s) from the sticks, horizontal in the heading frame."""
    fwd = deadzone(s.x, dz) * v_xy
    right = deadzone(s.y, dz) * v_xy
    c, sn = math.cos(yaw), math.sin(yaw)
    climb = deadzone(2.0 * s.z - 1.0, dz)
    vz = -climb * (v_up if climb > 0 else v_dn)
    return c * fwd - sn * right, sn * fwd + c * right, vz


def attitude_command(s: Sticks, yaw: float, tilt_max: float) -> tuple[float, float, float]:
    """MANUAL/STABILIZED: (roll, pitch, yaw) rad from the sticks (pitch forward = nose down)."""
    return deadzone(s.y, 0.0) * tilt_max, -deadzone(s.x, 0.0) * tilt_max, yaw
