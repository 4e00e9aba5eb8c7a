"""The plant's noteworthy events of a session: crashes and contacts (sim time in s, speeds in
m/s), the payload, malformed and clamped autopilot input (rate limited: one per sim second),
motion-capture dropouts, and what the world's positioning serves. Mixed into PlantRunner."""

from __future__ import annotations

import math

from octo_sitl.actuators import ActuatorCommand, RotorCommand
from octo_sitl.mavlink.simulator_link import SimulatorConnection
from octo_sitl.physics import dynamics as dyn
from octo_sitl.physics.mocap import MocapSensor
from octo_sitl.physics.payload import applied_time
from octo_sitl.sim.plant_session import _SessionState


class PlantEventsMixin:
    """PlantRunner's session events (uses its config, events, plant, model and sensors)."""

    def _positioning_note(self, later: list[str]) -> str:
        """What the plant sends for the world's positioning (the `world` event)."""
        parts = []
        if self.mocap is not None:
            m = self.config.mocap
            d = m.delivered_latency(self.step)
            parts.append(f"mocap: ODOMETRY (estimator {m.estimator}) at {m.rate_hz:g} Hz, noise "
                         f"{m.position_noise_m * 1e3:g} mm / {m.attitude_noise_deg:g} deg / "
                         f"{m.velocity_noise_m_s:g} m/s, latency {d * 1e3:g} ms"
                         + "".join(f", dropout {a:g}-{b:g} s" for a, b in m.dropouts))
        if self.ranges is not None:
            rc = self.ranges.config
            parts.append(f"range: DISTANCE_SENSOR down, up, right, left at {rc.rate_hz:g} Hz, "
                         f"{rc.min_m:g}-{rc.max_m:g} m, noise {rc.noise_m * 100:g} cm")
        if self.flow is not None:
            fc = self.flow.config
            parts.append(f"flow: HIL_OPTICAL_FLOW at {fc.rate_hz:g} Hz, {fc.min_m:g}-"
                         f"{fc.max_m:g} m, noise {fc.noise_rad_s:g} rad/s")
        if not self.send_gps:
            parts.append("no GPS: HIL_GPS not sent")
        if later:
            parts.append(f"not served yet: {', '.join(later)}")
        return f" ({'; '.join(parts)})" if parts else ""

    def _report_mocap(self, mocap: MocapSensor, sim_t: float) -> None:
        """Events where a dropout begins and ends (the log shows the dropout)."""
        lost = mocap.in_dropout(sim_t)
        if lost != self._mocap_lost:
            self._mocap_lost = lost
            self.events.emit("mocap", "dropout: no motion-capture poses from now on" if lost
                             else "dropout over: motion-capture poses again", sim_t)

    def _report_step(self, conn: SimulatorConnection, ss: _SessionState, cmd: RotorCommand,
                     answer: ActuatorCommand | None, code: int, sim_t: float) -> None:
        """Crash, malformed input and clamped commands (rate limited: one per sim second)."""
        ev, n = self.events, ss.n
        af = self.airframe
        contacts = self.plant.contacts
        if code == dyn.STEP_CRASH and self.plant.wall_crash:
            ss.crashes += 1
            ss.contacts = contacts
            what, speed = self.plant.last_contact()
            ev.emit("crash", f"crash {ss.crashes}: the hull hit {what} at {speed:.2f} m/s "
                             f"(crash above {af.hull_crash_speed:g} m/s into a surface); the "
                             f"simulation goes on (the vehicle stays against it)",
                    sim_t + self.step)
        elif code == dyn.STEP_CRASH:  # every impact (Plant.step: once per crash)
            ss.crashes += 1
            vz, tilt = self.plant.impact
            ev.emit("crash", f"crash {ss.crashes}: the vehicle hit the ground at "
                             f"{max(vz, 0.0):.1f} m/s, tilted {math.degrees(tilt):.0f} deg "
                             f"(crash above {af.crash_speed:g} m/s or "
                             f"{math.degrees(af.crash_tilt):.0f} deg); the simulation goes on "
                             f"(the vehicle lies where it hit and can take off again)",
                    sim_t + self.step)
        if not ss.payload_reported and self.config.payload is not None:
            t_payload = applied_time(self.model.params)
            if t_payload is not None:
                ss.payload_reported = True
                pl = self.config.payload
                ev.emit("payload", f"{'dropped' if pl.drop else 'picked up'} {pl.mass:g} kg "
                                   f"at the centre of gravity: the vehicle's mass is now "
                                   f"{self.model.params[dyn.P_MASS]:g} kg", t_payload)
        if contacts > ss.contacts:  # contacts slower than the crash speed
            ss.contacts = contacts
            what, speed = self.plant.last_contact()
            ev.emit("contact", f"contact {contacts}: the hull touched {what} at {speed:.2f} m/s "
                               f"(below the crash speed {af.hull_crash_speed:g} m/s): it stops "
                               f"moving into the surface and slides along it", sim_t + self.step)
        st = conn.stats
        bad = st.bad_frames + st.unknown + st.resyncs
        if bad > ss.reported_bad and n - ss.last_bad_report >= 250:
            ev.emit("malformed", f"received {st.bad_frames} malformed frames, {st.unknown} "
                                 f"unknown messages, {st.resyncs} resyncs so far (skipped)",
                    sim_t)
            ss.reported_bad = bad
            ss.last_bad_report = n
        if cmd.clamped and n - ss.last_clamp_report >= 250:
            a = self.actuators
            ev.emit("clamped", f"clamped {a.clamped_total - ss.reported_clamped} control values "
                               f"(total NaN {a.nan_count}, inf {a.inf_count}, out of [0, 1] "
                               f"{a.range_count}); latest controls {_fmt_controls(answer)}",
                    sim_t)
            ss.reported_clamped = a.clamped_total
            ss.last_clamp_report = n


def _fmt_controls(cmd: ActuatorCommand | None) -> str:
    if cmd is None:
        return "-"
    return "[" + ", ".join(f"{u:.3g}" for u in cmd.controls[:8]) + "]"
