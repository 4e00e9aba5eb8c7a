"""Test helpers for the fake autopilot's MAVLink endpoints.

`FakeCore` is a small deterministic stand-in for the vehicle core (the `VehicleCore` seam of
`octo_sitl.autopilot.interface`): it keeps modes, arming, a mission and parameters, and moves
a point vehicle at fixed speeds so that takeoff, offboard, missions and landing complete. It
records every call for the tests to check.

`GcsClient` is a pymavlink ground station on a real UDP socket. `Harness` wires a FakeCore,
`GcsEndpoints` (free ports) and two clients (GCS link and API link) together and steps the
sim clock: loopback UDP delivers a datagram into the receiving socket during `sendto`, so a
request sent, one `service()` and a non-blocking read see the answer without any sleep.
"""

from __future__ import annotations

import math
import os
import socket
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from octo_sitl.autopilot.interface import (  # noqa: E402
    PARAM_INT32,
    CommandResult,
    FlightMode,
    LandedState,
    MissionItem,
    MissionReached,
    OffboardSetpoint,
    ParamStore,
    PositionSetpoint,
    StatusText,
    VehicleCore,
    VehicleStatus,
)
from octo_sitl.mavlink.gcs_endpoint import GcsEndpoints  # noqa: E402

HOME = (47.397742, 8.545594, 488.0)
STEP_US = 4000
_M_PER_DEG = 111_320.0


def define_params(store: ParamStore) -> None:
    """A PX4-like parameter set (more than one list batch, REAL32 and INT32)."""
    store.define("MIS_TAKEOFF_ALT", 2.5, minimum=0.0, maximum=100.0)
    store.define("MPC_XY_VEL_MAX", 12.0, minimum=0.0, maximum=20.0)
    store.define("MPC_Z_VEL_MAX_UP", 3.0, minimum=0.5, maximum=8.0)
    store.define("COM_OF_LOSS_T", 1.0, minimum=0.0, maximum=60.0)
    store.define("NAV_DLL_ACT", 0, kind=PARAM_INT32, minimum=0, maximum=6)
    store.define("COM_RC_IN_MODE", 4, kind=PARAM_INT32, minimum=0, maximum=4)
    store.define("SYS_AUTOSTART", 22001, kind=PARAM_INT32, minimum=0, maximum=9999999)
    store.define("TEST_NEG_INT", -5000000, kind=PARAM_INT32)  # a signalling-NaN bit pattern
    for i in range(24):
        store.define(f"OCTO_GAIN_{i:02d}", 0.1 * i, minimum=-100.0, maximum=100.0)


class FakeCore:
    """A deterministic VehicleCore: point-mass kinematics, PX4-like mode rules."""

    def __init__(self, param_path: Path | None = None, *, armable: bool = True) -> None:
        self.params = ParamStore(path=param_path)
        define_params(self.params)
        self.params.load()
        self.t = 0
        self.armed = False
        self.mode = FlightMode.POSCTL
        self.landed = LandedState.ON_GROUND
        self.pos = [0.0, 0.0, 0.0]
        self.vel = [0.0, 0.0, 0.0]
        self.yaw = 0.0
        self.armable = armable
        self.items: list[MissionItem] = []
        self.current = -1
        self.target: tuple[float, float, float] | None = None
        self.events: list = []
        self.calls: list[tuple] = []
        self.setpoints: list[OffboardSetpoint] = []
        self.last_setpoint_t = -10**12
        self._after_target: str | None = None
        self._arrived_at = -1

    # -- the seam

    def status(self) -> VehicleStatus:
        lat = HOME[0] + self.pos[0] / _M_PER_DEG
        lon = HOME[1] + self.pos[1] / (_M_PER_DEG * math.cos(math.radians(HOME[0])))
        alt = HOME[2] - self.pos[2]
        half = 0.5 * self.yaw
        return VehicleStatus(
            time_usec=self.t, armed=self.armed, mode=self.mode, landed_state=self.landed,
            position=tuple(self.pos), velocity=tuple(self.vel), attitude=(0.0, 0.0, self.yaw),
            quaternion=(math.cos(half), 0.0, 0.0, math.sin(half)), body_rates=(0.0, 0.0, 0.0),
            latitude_deg=lat, longitude_deg=lon, altitude_amsl_m=alt, home=HOME,
            gps_fix_type=3, gps_satellites=10, gps_eph_m=0.8, gps_epv_m=1.2,
            gps_latitude_deg=lat, gps_longitude_deg=lon, gps_altitude_m=alt,
            gps_velocity=tuple(self.vel),
            sensors_healthy={"gyro": True, "accel": True, "mag": True, "baro": True,
                             "gps": True},
            armable=self.armable and not self.armed,
            prearm_failure="" if self.armable else "Preflight Fail: test says no",
            battery_voltage=16.2, battery_remaining=0.87, mission_current=self.current,
            mission_count=len(self.items))

    def drain_events(self) -> list:
        ev, self.events = self.events, []
        return ev

    def arm(self, force: bool = False) -> tuple[CommandResult, str]:
        self.calls.append(("arm", force))
        if not (self.armable or force):
            return CommandResult.DENIED, "Arming denied: Preflight Fail: test says no"
        self.armed = True
        return CommandResult.ACCEPTED, ""

    def disarm(self, force: bool = False) -> tuple[CommandResult, str]:
        self.calls.append(("disarm", force))
        if self.landed != LandedState.ON_GROUND and not force:
            return CommandResult.DENIED, "Disarming denied: not landed"
        self.armed = False
        return CommandResult.ACCEPTED, ""

    def set_mode(self, custom_mode: int) -> tuple[CommandResult, str]:
        self.calls.append(("set_mode", custom_mode))
        mode = FlightMode(custom_mode)
        if mode == FlightMode.OFFBOARD and self.t - self.last_setpoint_t > 1_000_000:
            return CommandResult.DENIED, "Switching to Offboard denied: no setpoints"
        if mode == FlightMode.AUTO_MISSION:
            if not self.items:
                return CommandResult.DENIED, "Mission denied: no mission"
            return self.start_mission()
        if mode == FlightMode.AUTO_TAKEOFF:
            return self.takeoff(None)
        if mode == FlightMode.AUTO_LAND:
            return self.land()
        if mode == FlightMode.AUTO_RTL:
            return self.return_to_launch()
        self.mode = mode
        if mode == FlightMode.AUTO_LOITER:
            self.target = None
        return CommandResult.ACCEPTED, ""

    def takeoff(self, altitude_m: float | None = None) -> tuple[CommandResult, str]:
        self.calls.append(("takeoff", altitude_m))
        if not self.armed:
            return CommandResult.DENIED, "Takeoff denied: disarmed"
        alt = self.params.get("MIS_TAKEOFF_ALT") if altitude_m is None else altitude_m
        self.mode = FlightMode.AUTO_TAKEOFF
        self.landed = LandedState.TAKEOFF
        self._go((self.pos[0], self.pos[1], -alt), "hold")
        return CommandResult.ACCEPTED, ""

    def land(self) -> tuple[CommandResult, str]:
        self.calls.append(("land",))
        if not self.armed:
            return CommandResult.DENIED, "Land denied: disarmed"
        self.mode = FlightMode.AUTO_LAND
        self.landed = LandedState.LANDING
        self._go((self.pos[0], self.pos[1], 0.0), "landed")
        return CommandResult.ACCEPTED, ""

    def return_to_launch(self) -> tuple[CommandResult, str]:
        self.calls.append(("rtl",))
        if not self.armed:
            return CommandResult.DENIED, "RTL denied: disarmed"
        self.mode = FlightMode.AUTO_RTL
        self._go((0.0, 0.0, self.pos[2]), "land")
        return CommandResult.ACCEPTED, ""

    def set_mission(self, items: list[MissionItem]) -> tuple[CommandResult, str]:
        self.calls.append(("set_mission", len(items)))
        if self.mode == FlightMode.AUTO_MISSION and self.armed:
            return CommandResult.DENIED, "mission is running"
        self.items = list(items)
        self.current = 0 if items else -1
        return CommandResult.ACCEPTED, ""

    def mission(self) -> list[MissionItem]:
        return list(self.items)

    def set_current_mission_item(self, seq: int) -> tuple[CommandResult, str]:
        self.calls.append(("set_current", seq))
        if not 0 <= seq < len(self.items):
            return CommandResult.DENIED, f"mission item {seq} not in mission"
        self.current = seq
        return CommandResult.ACCEPTED, ""

    def start_mission(self) -> tuple[CommandResult, str]:
        self.calls.append(("start_mission",))
        if not self.items:
            return CommandResult.DENIED, "Mission denied: no mission"
        if not self.armed:
            return CommandResult.DENIED, "Mission denied: disarmed"
        self.mode = FlightMode.AUTO_MISSION
        self.current = max(0, self.current)
        self._next_item()
        return CommandResult.ACCEPTED, ""

    def offboard_setpoint(self, setpoint: OffboardSetpoint) -> None:
        self.setpoints.append(setpoint)
        self.last_setpoint_t = self.t
        if (self.mode == FlightMode.OFFBOARD and isinstance(setpoint, PositionSetpoint)
                and setpoint.position is not None):
            self._go(setpoint.position, None)

    # -- kinematics

    def _go(self, target: tuple[float, float, float], then: str | None) -> None:
        self.target = tuple(float(v) for v in target)
        self._after_target = then
        self._arrived_at = -1

    def _next_item(self) -> None:
        while self.items[self.current].command != mavlink.MAV_CMD_NAV_WAYPOINT:
            self.events.append(MissionReached(self.current))  # DO_* items: done at once
            if self.current + 1 >= len(self.items):
                self.mode = FlightMode.AUTO_LOITER
                self.target = None
                return
            self.current += 1
        it = self.items[self.current]
        n = (it.x * 1e-7 - HOME[0]) * _M_PER_DEG
        e = (it.y * 1e-7 - HOME[1]) * _M_PER_DEG * math.cos(math.radians(HOME[0]))
        self.landed = LandedState.IN_AIR
        self._go((n, e, -it.z), "item")

    def tick(self, t: int) -> None:
        """Advance to sim time t (us): move toward the target at 5 m/s."""
        dt = max(0, t - self.t) * 1e-6
        self.t = t
        if self.mode == FlightMode.OFFBOARD and t - self.last_setpoint_t > 1_000_000:
            self.mode = FlightMode.AUTO_LOITER
            self.events.append(StatusText(4, "Offboard lost, holding"))
        if self.target is None or not self.armed:
            self.vel = [0.0, 0.0, 0.0]
            return
        d = [self.target[k] - self.pos[k] for k in range(3)]
        dist = math.sqrt(sum(v * v for v in d))
        step = 5.0 * dt
        if dist <= step:
            self.pos = list(self.target)
            self.vel = [0.0, 0.0, 0.0]
            self._arrive()
        else:
            self.vel = [5.0 * v / dist for v in d]
            self.pos = [self.pos[k] + d[k] * step / dist for k in range(3)]

    def _arrive(self) -> None:
        then, self._after_target = self._after_target, None
        if then == "hold":
            self.mode = FlightMode.AUTO_LOITER
            self.landed = LandedState.IN_AIR
            self.target = None
        elif then == "landed":
            self.landed = LandedState.ON_GROUND
            self.armed = False
            self.mode = FlightMode.AUTO_LOITER
            self.target = None
            self.events.append(StatusText(6, "Landing detected"))
        elif then == "land":
            self.land()
        elif then == "item":
            self.events.append(MissionReached(self.current))
            if self.current + 1 < len(self.items):
                self.current += 1
                self._next_item()
            else:
                self.mode = FlightMode.AUTO_LOITER
                self.target = None
                self.events.append(StatusText(6, "Mission finished, loitering"))


class GcsClient:
    """A pymavlink ground station on a UDP socket bound to a free 127.0.0.1 port."""

    def __init__(self, sysid: int = 255, compid: int = 190, key: bytes | None = None,
                 link_id: int = 0) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.link_id = link_id
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 100_000)
        self.dest: tuple[str, int] | None = None
        self.inbox: list = []
        self.raw: list[bytes] = []
        self.closed = False

    def pack(self, msg: mavlink.MAVLink_message) -> bytes:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        return buf

    def send(self, msg: mavlink.MAVLink_message) -> bytes:
        buf = self.pack(msg)
        self.send_raw(buf)
        return buf

    def send_raw(self, data: bytes) -> None:
        assert self.dest is not None
        self.sock.sendto(data, self.dest)

    def poll(self) -> list:
        """Read every pending datagram; returns (and keeps in inbox) the new messages."""
        new: list = []
        while not self.closed:
            try:
                data = self.sock.recv(65536)
            except BlockingIOError:
                break
            self.raw.append(data)
            msgs = self.mav.parse_buffer(data) or []
            new.extend(m for m in msgs if m.get_type() != "BAD_DATA")
        self.inbox.extend(new)
        return new

    def of(self, kind: str) -> list:
        return [m for m in self.inbox if m.get_type() == kind]

    def close(self) -> None:
        self.closed = True
        self.sock.close()


class Harness:
    """FakeCore + GcsEndpoints + a GCS-link and an API-link client, stepped in sim time."""

    def __init__(self, core: VehicleCore | None = None, *, key: bytes | None = None,
                 client_key: bytes | None = None, **kwargs) -> None:
        self.core = core if core is not None else FakeCore()
        self.gcs = GcsClient(key=client_key)
        self.api = GcsClient(sysid=245, compid=191, key=client_key)
        try:
            self.ep = GcsEndpoints(self.core, gcs_port=self.gcs.port, api_port=self.api.port,
                                   gcs_local_port=0, api_local_port=0, signing_key=key,
                                   **kwargs)
        except Exception:
            self.gcs.close()
            self.api.close()
            raise
        self.gcs.dest = self.ep.local_address("gcs")
        self.api.dest = self.ep.local_address("api")
        self.t = 0
        self.mark = 0  # inbox length before the last command() sent

    def step(self, n: int = 1) -> None:
        tick = getattr(self.core, "tick", None)  # the real core steps with the plant only
        for _ in range(n):
            self.t += STEP_US
            if tick is not None:
                tick(self.t)
            self.ep.service(self.t)
            self.gcs.poll()
            self.api.poll()

    def wait(self, client: GcsClient, pred, max_steps: int = 2500, wall_s: float = 10.0,
             start: int | None = None):
        """Step until `client` got a message with pred(m) (among those from inbox index
        `start` on, default: arriving from now on); returns it (AssertionError when none came
        within `max_steps` steps or `wall_s` s)."""
        deadline = time.monotonic() + wall_s
        if start is None:
            start = len(client.inbox)
        for _ in range(max_steps):
            for m in client.inbox[start:]:
                if pred(m):
                    return m
            start = len(client.inbox)
            if time.monotonic() > deadline:
                break
            self.step()
        for m in client.inbox[start:]:
            if pred(m):
                return m
        raise AssertionError("expected message did not arrive")

    def command(self, client: GcsClient, cmd: int, *params: float, target: int = 1,
                max_steps: int = 50):
        """COMMAND_LONG to us; returns its COMMAND_ACK."""
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        self.mark = len(client.inbox)
        client.send(mavlink.MAVLink_command_long_message(target, 1, cmd, 0, *p))
        return self.wait(client, lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd,
                         max_steps=max_steps, start=self.mark)

    def close(self) -> None:
        self.ep.close()
        self.gcs.close()
        self.api.close()
