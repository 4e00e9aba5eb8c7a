"""PX4's failure detector, attitude part (src/modules/commander/failure_detector/
FailureDetector.cpp `updateAttitudeStatus`): roll beyond FD_FAIL_R (deg, 0 = off) for
FD_FAIL_R_TTRI s, or pitch beyond FD_FAIL_P for FD_FAIL_P_TTRI s, is an attitude failure; the
flag drops as soon as the angle is back within the limit (PX4's hysteresis: delayed on,
immediate off). Evaluated in every mode with attitude control (all of ours), armed or not.

What the commander does with it follows PX4 v1.15's Commander.cpp / failsafe: in the air
within COM_LKDOWN_TKO s of take-off, lockdown (motors off); later, flight termination (motors
off) only when the flight-termination circuit breaker is disengaged (CBRK_FLIGHTTERM !=
121212; PX4's default keeps it engaged: the failure is reported, nothing else); arming is
denied while the flag is set (checks/failureDetectorCheck.cpp).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

CBRK_FLIGHTTERM_ENGAGED = 121212


@dataclass
class AttitudeFailure:
    """The attitude failure flags and their hysteresis timers (sim time, us)."""

    roll: bool = False
    pitch: bool = False
    _roll_since: int | None = None
    _pitch_since: int | None = None

    @property
    def failed(self) -> bool:
        return self.roll or self.pitch

    def update(self, now_us: int, roll: float, pitch: float, max_roll_deg: float,
               roll_ttri: float, max_pitch_deg: float, pitch_ttri: float) -> bool:
        """One step with the estimate's roll and pitch (rad); True when a flag turned on."""
        was = self.failed
        self.roll, self._roll_since = _hysteresis(now_us, roll, max_roll_deg, roll_ttri,
                                                  self._roll_since)
        self.pitch, self._pitch_since = _hysteresis(now_us, pitch, max_pitch_deg, pitch_ttri,
                                                    self._pitch_since)
        return self.failed and not was

    def describe(self, roll: float, pitch: float) -> str:
        parts = []
        if self.roll:
            parts.append(f"roll {math.degrees(roll):.0f} deg")
        if self.pitch:
            parts.append(f"pitch {math.degrees(pitch):.0f} deg")
        return ", ".join(parts)


def _hysteresis(now_us: int, angle: float, limit_deg: float, ttri: float,
                since: int | None) -> tuple[bool, int | None]:
    """(flag, time the condition started) for one axis."""
    limit = abs(math.radians(limit_deg))
    bad = limit > 1e-6 and not abs(angle) <= limit  # NaN counts as beyond
    if not bad:
        return False, None
    if since is None:
        since = now_us
    return (now_us - since) * 1e-6 >= ttri, since
