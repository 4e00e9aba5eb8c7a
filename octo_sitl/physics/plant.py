"""The plant: an airframe's rigid body, motors and ground, stepped from Python.

`PhysicsModel` packs an Airframe into the flat arrays the compiled kernels take; `Plant` is
the object the PX4 bridge and the tests drive (one call per actuator message), and the
in-process flight loop runs the same kernels compiled together with the controller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from octo_sitl.errors import ConfigError
from octo_sitl.physics import collision as col
from octo_sitl.physics import dynamics as dyn
from octo_sitl.physics.disturbance import Disturbance
from octo_sitl.physics.environment import isa_density
from octo_sitl.physics.faults import RotorFault, write_faults
from octo_sitl.physics.payload import Payload, write_payload
from octo_sitl.physics.world import World
from octo_sitl.vehicle.airframe import Airframe
from octo_sitl.vehicle.geometry import effectiveness


@dataclass(frozen=True)
class PhysicsModel:
    """Arrays for the compiled dynamics (SI, body FRD, world NED)."""

    params: np.ndarray  # (N_PARAMS,) indexed by dynamics.P_*
    inertia: np.ndarray  # J, (3, 3)
    inertia_inv: np.ndarray  # J^-1, (3, 3)
    torque_map: np.ndarray  # rows 2..4 of C_A: (tau_phi, tau_theta, tau_psi) = M u, (3, 8)
    world: np.ndarray  # the geometry (physics/collision.py), (n, W_FIELDS); 0 rows: outdoor
    world_names: tuple[str, ...] = ()  # the geometry's primitives, by row

    @classmethod
    def build(
        cls,
        airframe: Airframe,
        *,
        motor_time_constant: float | None = None,
        wind_force: tuple[float, float, float] = (0.0, 0.0, 0.0),
        disturbance: Disturbance | None = None,
        rotor_faults: tuple[RotorFault, ...] = (),
        drag: bool = False,
        world: World | None = None,
        payload: Payload | None = None,
    ) -> PhysicsModel:
        """Model of `airframe`; the disturbance acts here only when placed in the body.
        `rotor_faults` start at their times (the params array then holds the fault state:
        build one model per flight). `drag`: the airframe's aerodynamic drag against the air
        velocity in params[P_AIR:P_AIR+3] (the `dryden` wind model). `world`: the walls, pipes
        and ceiling the hull meets (None: the outdoor world, the ground only). `payload`: heavy
        cargo picked up or dropped at its time (physics/payload.py; the inertia arrays then
        change in place during the flight: build one model per flight, or `Plant.reset`)."""
        p = np.zeros(dyn.N_PARAMS)
        p[dyn.P_MASS] = airframe.mass
        p[dyn.P_G] = airframe.gravity
        p[dyn.P_CT] = airframe.thrust_coefficient
        tau_m = airframe.motor_time_constant if motor_time_constant is None else motor_time_constant
        if not (tau_m >= 0.0 and math.isfinite(tau_m)):
            raise ConfigError(f"motor time constant must be >= 0 s, got {tau_m}")
        p[dyn.P_MOTOR_TAU] = tau_m
        if not all(math.isfinite(f) for f in wind_force):
            raise ConfigError(f"wind force must be finite, got {wind_force}")
        p[dyn.P_WIND : dyn.P_WIND + 3] = wind_force
        d = disturbance or Disturbance(placement="off")
        p[dyn.P_DIST_A] = d.amplitude
        p[dyn.P_DIST_B] = d.peak_time
        p[dyn.P_DIST_C] = d.width
        p[dyn.P_DIST_BODY] = 1.0 if d.placement == "body" else 0.0
        p[dyn.P_CRASH_SPEED] = airframe.crash_speed
        p[dyn.P_CRASH_COS_TILT] = math.cos(airframe.crash_tilt)
        write_faults(tuple(rotor_faults), p)
        if drag:
            p[dyn.P_DRAG] = 0.5 * isa_density(0.0) * airframe.drag_area
        p[dyn.P_HULL_RADIUS] = airframe.hull_radius
        p[dyn.P_HULL_CRASH_SPEED] = airframe.hull_crash_speed
        p[dyn.P_HIT_INDEX] = -1.0
        p[dyn.P_FIRST_CONTACT_T] = math.inf
        inertia = np.ascontiguousarray(
            write_payload(payload, airframe.mass, np.asarray(airframe.inertia, float), p),
            dtype=np.float64)
        return cls(
            params=p,
            inertia=inertia,
            inertia_inv=np.linalg.inv(inertia),
            torque_map=np.ascontiguousarray(effectiveness(airframe)[1:4]),
            world=col.no_world() if world is None else world.array(),
            world_names=() if world is None else tuple(world.primitive_names()),
        )


@dataclass(frozen=True)
class VehicleState:
    """A snapshot of the vehicle, SI: NED position/velocity, body rates, ZYX Euler angles."""

    t: float  # s
    position: np.ndarray  # (3,) m, NED
    velocity: np.ndarray  # (3,) m/s, NED
    quaternion: np.ndarray  # (4,) (w, x, y, z), body -> NED
    euler: np.ndarray  # (3,) phi, theta, psi, rad
    body_rates: np.ndarray  # (3,) p, q, r, rad/s, FRD
    rotor_speed: np.ndarray  # (8,) rad/s
    specific_force: np.ndarray  # (3,) m/s^2, FRD (what an accelerometer measures)
    on_ground: bool


def initial_state(position: tuple[float, float, float] = (0.0, 0.0, 0.0),
                  yaw: float = 0.0) -> np.ndarray:
    """State at rest, level, at `position` (NED, m) with heading `yaw` (rad)."""
    s = np.zeros(dyn.N_STATE)
    s[dyn.POS : dyn.POS + 3] = position
    dyn.quat_from_euler(0.0, 0.0, yaw, s[dyn.QUAT : dyn.QUAT + 4])
    return s


class Plant:
    """The octorotor stepped in fixed physics steps with rotor speeds held over each call."""

    def __init__(self, airframe: Airframe, model: PhysicsModel, *, physics_rate: float = 1000.0,
                 state: np.ndarray | None = None) -> None:
        if not (physics_rate > 0 and math.isfinite(physics_rate)):
            raise ValueError(f"physics rate must be > 0 Hz, got {physics_rate}")
        self.airframe = airframe
        self.model = model
        self.physics_dt = 1.0 / physics_rate
        self._initial = initial_state() if state is None else np.array(state, dtype=np.float64)
        self._params0 = model.params.copy()  # the fault state lives in params: reset restores
        self._inertia0 = (model.inertia.copy(), model.inertia_inv.copy())  # and the payload's
        self._work = np.zeros((6, dyn.N_STATE))
        self._u_mean = np.zeros(dyn.N_ROTORS)
        self._u_sum = np.zeros(dyn.N_ROTORS)
        self._w_cmd = np.zeros(dyn.N_ROTORS)
        self._n_last = 1
        self._acc = np.zeros(6)
        self._f = np.zeros(3)
        self.crashed = False
        self.reset()

    def reset(self) -> None:
        """Back to the initial state at t = 0."""
        self.s = self._initial.copy()
        self.model.params[:] = self._params0
        self.model.inertia[:], self.model.inertia_inv[:] = self._inertia0
        self.t = 0.0
        self.crashed = False
        self.crashes = 0
        self.impact = (0.0, 0.0)
        self.wall_crash = False  # the last crash was the hull against the world's geometry
        self._wall_crashes = 0.0

    def step(self, rotor_speed_cmd: np.ndarray, duration: float) -> int:
        """Advance `duration` s in whole physics steps holding the commands (rad/s, clipped to
        the airframe's limits; NaN -> minimum). Returns the dynamics STEP_* code of this call:
        STEP_CRASH for the step in which a crash (a ground contact faster than crash_speed or
        more tilted than crash_tilt) happened, once per impact. The simulation goes on after
        a crash (the vehicle lies where it hit and can fly again); `crashed` says whether any
        crash happened since reset, `crashes` counts them, `impact` is the (vertical speed
        m/s, tilt rad) at the start of the step of the last crash; `wall_crash` whether that
        crash was the hull against the world's geometry (faster than the hull's crash speed
        into it: `last_contact`). Slower contacts count in `contacts`."""
        w = np.asarray(rotor_speed_cmd, dtype=np.float64)
        if w.shape != (dyn.N_ROTORS,):
            raise ValueError(f"expected {dyn.N_ROTORS} rotor speeds, got shape {w.shape}")
        dyn.sanitize_commands(w, self.airframe.rotor_speed_min, self.airframe.rotor_speed_max,
                              self._w_cmd)
        n = max(1, round(duration / self.physics_dt))
        self._n_last = n
        m = self.model
        self._u_sum[:] = 0.0
        s = self.s
        vz, qx, qy = s[dyn.VEL + 2], s[dyn.QUAT + 1], s[dyn.QUAT + 2]
        code = dyn.physics_steps(self.t, s, self._w_cmd, duration / n, n, m.params,
                                 m.inertia, m.inertia_inv, m.torque_map, self._work,
                                 self._u_mean, self._u_sum, m.world)
        self.t += duration
        if code == dyn.STEP_CRASH:
            p = m.params
            self.wall_crash = p[dyn.P_WALL_CRASHES] > self._wall_crashes
            self._wall_crashes = p[dyn.P_WALL_CRASHES]
            self.crashed = True
            self.crashes += 1
            self.impact = (float(vz), math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (qx * qx
                                                                             + qy * qy)))))
        return code

    @property
    def contacts(self) -> int:
        """Contacts of the hull with the world's geometry since reset (crashes included)."""
        return int(self.model.params[dyn.P_CONTACTS])

    def last_contact(self) -> tuple[str, float]:
        """(primitive name, speed into its surface m/s) of the last contact."""
        p = self.model.params
        i = int(p[dyn.P_HIT_INDEX])
        names = self.model.world_names
        return (names[i] if 0 <= i < len(names) else "?"), float(p[dyn.P_HIT_SPEED])

    @property
    def mean_u(self) -> np.ndarray:
        """Mean omega_k^2 per rotor over the last `step` call, (rad/s)^2 (exact for forces)."""
        return self._u_sum / self._n_last

    @property
    def rotor_command(self) -> np.ndarray:
        """The rotor speed commands of the last `step` call after clipping, rad/s."""
        return self._w_cmd

    def snapshot(self) -> VehicleState:
        """The current state as a VehicleState."""
        s = self.s
        m = self.model
        dyn.specific_force(self.t, s, m.params, m.inertia, m.inertia_inv, m.torque_map,
                           self._acc, self._f)
        q = s[dyn.QUAT : dyn.QUAT + 4].copy()
        return VehicleState(
            t=self.t,
            position=s[dyn.POS : dyn.POS + 3].copy(),
            velocity=s[dyn.VEL : dyn.VEL + 3].copy(),
            quaternion=q,
            euler=np.array(dyn.euler_from_quat(q)),
            body_rates=s[dyn.OMEGA : dyn.OMEGA + 3].copy(),
            rotor_speed=s[dyn.ROTOR : dyn.ROTOR + 8].copy(),
            specific_force=self._f.copy(),
            on_ground=bool(s[dyn.POS + 2] >= 0.0 and np.all(s[dyn.VEL : dyn.VEL + 3] == 0.0)),
        )
