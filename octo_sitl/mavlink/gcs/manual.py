"""Manual control input: MANUAL_CONTROL (virtual joysticks, QGC, MAVSDK ManualControl) and
RC_CHANNELS_OVERRIDE (MAVProxy's `rc`), to the core's `manual_control(x, y, z, r)`. PX4:
src/modules/mavlink/mavlink_receiver.cpp `handle_message_manual_control` (x pitch, y roll,
r yaw in [-1000, 1000], z throttle in [0, 1000]) and `handle_message_rc_channels_override`
with PX4 SITL's RC mapping (channel 1 roll, 2 pitch (reversed: low PWM = forward), 3
throttle, 4 yaw; 1000..2000 us, centre 1500, throttle from 1000). An override channel of 0 or
UINT16_MAX leaves that channel as it was. Messages to another system, or with a value out of
range, are counted and dropped whole: a message is one sample, taken entirely or not at all
(PX4 publishes one input_rc sample per valid message), so a rejected message leaves no
channel behind for a later one to fly.
"""

from __future__ import annotations

from octo_sitl.mavlink.gcs.core import Dispatch
from octo_sitl.mavlink.gcs.ids import mavlink
from octo_sitl.mavlink.gcs.transport import Link

_IGNORE = (0, 0xFFFF)


class ManualControl:
    """Stick input for the manual modes."""

    def __init__(self, ep: Dispatch) -> None:
        self.ep = ep
        self._rc = [1500, 1500, 1000, 1500]  # channels 1..4, us
        ep.on(mavlink.MAVLINK_MSG_ID_MANUAL_CONTROL, self._on_manual_control)
        ep.on(mavlink.MAVLINK_MSG_ID_RC_CHANNELS_OVERRIDE, self._on_rc_override)

    def _sink(self, lk: Link):
        f = getattr(self.ep.core, "manual_control", None)
        if f is None:
            lk.stats.unsupported += 1
        return f

    def _on_manual_control(self, lk: Link, m: mavlink.MAVLink_message) -> None:
        if m.target not in (0, self.ep.system_id):
            lk.stats.wrong_target += 1
            return
        x, y, z, r = int(m.x), int(m.y), int(m.z), int(m.r)
        if not (all(-1000 <= v <= 1000 for v in (x, y, r)) and 0 <= z <= 1000):
            lk.stats.invalid += 1
            return
        f = self._sink(lk)
        if f is not None:
            f(x / 1000.0, y / 1000.0, z / 1000.0, r / 1000.0)

    def _on_rc_override(self, lk: Link, m: mavlink.MAVLink_message) -> None:
        if not self.ep.for_us(lk, m):
            return
        raw = (int(m.chan1_raw), int(m.chan2_raw), int(m.chan3_raw), int(m.chan4_raw))
        if any(v not in _IGNORE and not 800 <= v <= 2200 for v in raw):
            lk.stats.invalid += 1
            return  # nothing of it is stored
        sample = [rc if v in _IGNORE else min(2000, max(1000, v))
                  for rc, v in zip(self._rc, raw, strict=True)]
        self._rc = sample
        f = self._sink(lk)
        if f is None:
            return
        roll, pitch, thr, yaw = self._rc
        f(-(pitch - 1500) / 500.0, (roll - 1500) / 500.0, (thr - 1000) / 1000.0,
          (yaw - 1500) / 500.0)
