"""What the plant reads out of its state each lockstep step: the truth (NED, body FRD, SI), the
HIL_STATE_QUATERNION sample and the rows of log.csv. Mixed into PlantRunner."""

from __future__ import annotations

import math

import numpy as np

from octo_sitl.actuators import RotorCommand
from octo_sitl.mavlink.simulator_link import StateSample
from octo_sitl.physics import dynamics as dyn
from octo_sitl.physics.faults import rotor_health
from octo_sitl.physics.sensors import Truth
from octo_sitl.sim.plant_log import CsvLog as _CsvLog
from octo_sitl.sim.plant_log import LogRow as _Row


class PlantReadoutMixin:
    """PlantRunner's truth, state sample and log rows (uses its plant, model, sensors, _c_a)."""

    # -- state helpers

    def _truth(self) -> Truth:
        p = self.plant
        m = self.model
        dyn.specific_force(p.t, p.s, m.params, m.inertia, m.inertia_inv, m.torque_map,
                           self._acc, self._f)
        s = p.s.tolist()
        f = self._f.tolist()
        return Truth((s[0], s[1], s[2]), (s[3], s[4], s[5]), (s[6], s[7], s[8], s[9]),
                     (s[10], s[11], s[12]), (f[0], f[1], f[2]))

    def _state(self, t_us: int, tr: Truth) -> StateSample:
        lat, lon, alt = self.sensors.projection.to_geodetic(*tr.position)
        qw, qx, qy, qz = tr.quaternion
        fx, fy, fz = tr.specific_force
        g = self.airframe.gravity
        # NED acceleration a = R f + g e3
        ax = ((1 - 2 * (qy * qy + qz * qz)) * fx + 2 * (qx * qy - qw * qz) * fy
              + 2 * (qx * qz + qw * qy) * fz)
        ay = (2 * (qx * qy + qw * qz) * fx + (1 - 2 * (qx * qx + qz * qz)) * fy
              + 2 * (qy * qz - qw * qx) * fz)
        az = (2 * (qx * qz - qw * qy) * fx + 2 * (qy * qz + qw * qx) * fy
              + (1 - 2 * (qx * qx + qy * qy)) * fz) + g
        v = tr.velocity
        return StateSample(t_us, tr.quaternion, tr.body_rates, lat, lon, alt, v, (ax, ay, az),
                           math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]))

    def _log_row(self, log: _CsvLog, row: _Row, per_row: int, tr: Truth, sim_t: float,
                 t_us: int, cmd: RotorCommand, c_a: np.ndarray) -> None:
        """Add one lockstep step to the current row (after `_advance`)."""
        if per_row == 1:  # a row per step: the means of one step, without the accumulators
            phi, theta, psi = dyn.euler_from_quat(self.plant.s[dyn.QUAT:dyn.QUAT + 4])
            p, v, w = tr.position, tr.velocity, tr.body_rates
            wc = self.plant.rotor_command
            # as _flush_row with n = 1 (0 + x: a -0.0 control is logged as 0, as there)
            log.append((sim_t, p[0], p[1], p[2], v[0], v[1], v[2], phi, theta, psi,
                        w[0], w[1], w[2], *(self._c_a @ (wc * wc)).tolist(),
                        *np.sqrt(self.plant.mean_u).tolist(), t_us, int(cmd.armed),
                        *[0.0 + c for c in cmd.controls], cmd.clamped,
                        *rotor_health(self.model.params).tolist()))
            return
        if row.n == 0:
            phi, theta, psi = dyn.euler_from_quat(self.plant.s[dyn.QUAT:dyn.QUAT + 4])
            p, v, w = tr.position, tr.velocity, tr.body_rates
            row.start((sim_t, p[0], p[1], p[2], v[0], v[1], v[2], phi, theta, psi,
                       w[0], w[1], w[2]))
            row.head += (t_us,)
        row.u += self.plant.mean_u  # mean omega^2 over the step
        wc = self.plant.rotor_command  # the command applied (clipped to the rotor limits)
        row.w2 += wc * wc
        row.c += cmd.controls
        row.clamped += cmd.clamped
        row.armed = int(cmd.armed)
        row.n += 1
        if row.n >= per_row:
            self._flush_row(log, row)

    def _flush_row(self, log: _CsvLog, row: _Row) -> None:
        n = row.n
        w = np.sqrt(row.u / n).tolist()  # rms rotor speed over the row
        gamma = (self._c_a @ (row.w2 / n)).tolist()  # mean commanded (f_T, tau)
        h = row.head
        log.append(h[:13] + tuple(gamma) + tuple(w) + (h[13], row.armed)
                   + tuple((row.c / n).tolist()) + (row.clamped,)
                   + tuple(rotor_health(self.model.params).tolist()))
        row.n = 0
