"""Test helpers: a PX4-like autopilot over a real TCP socket, and a plant in a thread.

`FakePX4` behaves as PX4's simulator_mavlink module does (SPEC §7): it connects as the TCP
client, sends one HEARTBEAT and one COMMAND_LONG SET_MESSAGE_INTERVAL(115, 5000 us), then
answers every HIL_SENSOR with exactly one HIL_ACTUATOR_CONTROLS. Its time_usec is that
HIL_SENSOR's time, or with `px4_clock=True` PX4's lockstep clock hrt_absolute_time(): the
HIL_SENSOR time minus the first HIL_SENSOR time (posix drv_hrt.cpp, lockstep build).
"""

from __future__ import annotations

import os
import socket
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from octo_sitl.control.airframe_tables import load_airframe  # noqa: E402
from octo_sitl.sim.plant_runner import EventLog, PlantConfig, PlantRunner  # noqa: E402

ARMED = 129  # mode: custom | armed
DISARMED = 1
TIMEOUT = 10.0  # generous bound for anything that should take milliseconds

_AIRFRAME = None


def airframe():
    """The repository's airframe (loaded once)."""
    global _AIRFRAME
    if _AIRFRAME is None:
        _AIRFRAME = load_airframe()
    return _AIRFRAME


@dataclass
class Step:
    """What the autopilot received for one lockstep step."""

    sensor: mavlink.MAVLink_hil_sensor_message
    gps: list = field(default_factory=list)
    state: list = field(default_factory=list)
    other: list = field(default_factory=list)


class FakePX4:
    """A lockstep autopilot client speaking PX4's simulator protocol."""

    def __init__(self, port: int, host: str = "127.0.0.1", sysid: int = 1, compid: int = 1,
                 timeout: float = TIMEOUT, px4_clock: bool = False) -> None:
        self.sock = socket.create_connection((host, port), timeout=timeout)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock.settimeout(timeout)
        self.enc = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.dec = mavlink.MAVLink(None)
        self.dec.robust_parsing = True
        self.queue: list = []
        self.raw = bytearray()  # every byte received, for determinism checks
        self.acks: list = []
        self.timeout = timeout
        self.last_sensor = None
        self.px4_clock = px4_clock
        self.first_time: int | None = None  # time_usec of the first HIL_SENSOR

    # -- sending

    def send(self, msg) -> None:
        buf = msg.pack(self.enc)
        self.enc.seq = (self.enc.seq + 1) & 0xFF
        self.sock.sendall(buf)

    def send_raw(self, data: bytes) -> None:
        self.sock.sendall(data)

    def handshake(self, interval_us: float = 5000.0) -> None:
        """PX4's opening: one HEARTBEAT, one SET_MESSAGE_INTERVAL(HIL_STATE_QUATERNION)."""
        self.send(mavlink.MAVLink_heartbeat_message(0, 12, 0, 0, 0, 3))
        self.send(mavlink.MAVLink_command_long_message(
            0, 0, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
            mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, interval_us, 0, 0, 0, 0, 0))

    def actuator(self, time_usec: int, controls, mode: int = ARMED, flags: int = 1):
        """A HIL_ACTUATOR_CONTROLS message (controls padded to 16)."""
        c = list(controls) + [0.0] * (16 - len(controls))
        return mavlink.MAVLink_hil_actuator_controls_message(time_usec, c, mode, flags)

    # -- receiving

    def _fill(self, deadline: float) -> None:
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError("no data from the plant")
        self.sock.settimeout(left)
        data = self.sock.recv(65536)
        if not data:
            raise ConnectionError("plant closed the connection")
        self.raw += data
        msgs = self.dec.parse_buffer(data) or []
        self.queue.extend(m for m in msgs if m.get_type() != "BAD_DATA")

    def next_message(self, timeout: float | None = None):
        deadline = time.monotonic() + (timeout or self.timeout)
        while not self.queue:
            self._fill(deadline)
        return self.queue.pop(0)

    def next_step(self, timeout: float | None = None) -> Step:
        """Messages up to and including the next HIL_SENSOR."""
        gps, state, other = [], [], []
        while True:
            m = self.next_message(timeout)
            t = m.get_type()
            if t == "HIL_SENSOR":
                self.last_sensor = m
                if self.first_time is None:
                    self.first_time = m.time_usec
                return Step(m, gps, state, other)
            if t == "HIL_GPS":
                gps.append(m)
            elif t == "HIL_STATE_QUATERNION":
                state.append(m)
            elif t == "COMMAND_ACK":
                self.acks.append(m)
                other.append(m)
            else:
                other.append(m)

    def answer(self, step: Step, controls=(0.0,) * 8, mode: int = ARMED) -> None:
        """Answer `step`'s HIL_SENSOR (time_usec: its time, or PX4's clock)."""
        self.send(self.actuator(self.clock(step.sensor.time_usec), controls, mode))

    def clock(self, sensor_time_usec: int) -> int:
        """The time_usec this autopilot stamps on the answer to a HIL_SENSOR."""
        if self.px4_clock:
            assert self.first_time is not None
            return sensor_time_usec - self.first_time
        return sensor_time_usec

    def run(self, n: int, controls=(0.0,) * 8, mode: int = ARMED) -> list[Step]:
        """n lockstep steps with constant controls; returns the steps received."""
        steps = []
        for _ in range(n):
            s = self.next_step()
            steps.append(s)
            self.answer(s, controls, mode)
        return steps

    def close(self) -> None:
        try:
            self.sock.close()
        except OSError:
            pass


class PlantThread:
    """A PlantRunner serving in a background thread on a free port."""

    def __init__(self, config: PlantConfig | None = None, log_dir: Path | None = None,
                 airframe_=None) -> None:
        cfg = config or PlantConfig()
        cfg.port = 0
        if cfg.boot_wait is None:
            cfg.boot_wait = TIMEOUT  # the fake PX4 answers every HIL_SENSOR: no boot phase
        if log_dir is not None:
            cfg.log_dir = log_dir
        self.events = EventLog(None, echo=None)
        self.runner = PlantRunner(airframe_ or airframe(), cfg, self.events)
        self.port = self.runner.open()
        self.exit_code: int | None = None
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        try:
            self.exit_code = self.runner.serve()
        except BaseException as e:  # noqa: BLE001 - reported by stop()
            self.error = e

    def connect(self, **kw) -> FakePX4:
        return FakePX4(self.port, **kw)

    def stop(self) -> None:
        self.runner.stop()
        self.thread.join(TIMEOUT)
        assert not self.thread.is_alive(), "plant thread did not stop"
        if self.error is not None:
            raise self.error


@contextmanager
def running_plant(config: PlantConfig | None = None, log_dir: Path | None = None,
                  airframe_=None):
    """Context manager: a plant serving in a thread, stopped and checked on exit."""
    p = PlantThread(config, log_dir, airframe_)
    try:
        yield p
    finally:
        p.stop()
