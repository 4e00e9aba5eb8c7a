"""`octo-sitl plant` against a PX4-like autopilot over real TCP sockets on 127.0.0.1."""

from __future__ import annotations

import math
import os
import random
import socket
import struct
import subprocess
import sys
import time
from collections import deque
from pathlib import Path

import numpy as np
import pytest
from px4_helpers import ARMED, DISARMED, TIMEOUT, FakePX4, airframe, mavlink, running_plant

from octo_sitl.actuators import ActuatorCommand, ActuatorMap
from octo_sitl.log import LOG_COLUMNS, FlightLog
from octo_sitl.mavlink import simulator_link as link
from octo_sitl.physics import environment as env
from octo_sitl.physics.sensors import GpsSample, SensorSample
from octo_sitl.sim.plant_runner import (
    EXIT_STALL,
    PLANT_LOG_COLUMNS,
    PlantConfig,
    classify_clock,
    sample_time_us,
)

REPO = Path(__file__).resolve().parents[1]
HOME_ALT_MM = 488000


def hover_control() -> float:
    af = airframe()
    return ActuatorMap.from_airframe(af).control(af.hover_rotor_speed)


# ---------------------------------------------------------------------------- protocol


def test_handshake_and_message_interval():
    with running_plant(PlantConfig(noise=False)) as p:
        c = p.connect()
        c.handshake()
        steps = c.run(200)
        acks = [a for a in c.acks if a.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL]
        assert len(acks) == 1 and acks[0].result == mavlink.MAV_RESULT_ACCEPTED
        assert (acks[0].target_system, acks[0].target_component) == (1, 1)
        states = [m for s in steps for m in s.state]
        # requested while the first HIL_SENSOR was pending: from step 2 on, every 5000 us
        t = np.array([m.time_usec for m in states])
        assert t[0] == sample_time_us(1)
        assert len(states) == pytest.approx((steps[-1].sensor.time_usec - t[0]) / 5000 + 1,
                                            abs=1)
        assert np.all(np.diff(t) >= 4000) and np.all(np.diff(t) <= 8000)
        assert abs(np.mean(np.diff(t)) - 5000) < 60
        # only HIL_STATE_QUATERNION is configurable; other commands are unsupported
        c.send(mavlink.MAVLink_command_long_message(
            0, 0, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 107, 1000, 0, 0, 0, 0, 0))
        c.send(mavlink.MAVLink_command_long_message(0, 0, 400, 0, 1, 0, 0, 0, 0, 0, 0))
        c.send(mavlink.MAVLink_command_long_message(
            0, 0, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 115, -1, 0, 0, 0, 0, 0))
        later = c.run(50)
        results = {(a.command, a.result) for a in c.acks[1:]}
        assert results == {(511, mavlink.MAV_RESULT_DENIED),
                           (400, mavlink.MAV_RESULT_UNSUPPORTED),
                           (511, mavlink.MAV_RESULT_ACCEPTED)}
        assert not any(s.state for s in later[5:])  # interval -1 switched it off
        c.close()
    assert p.events.count("heartbeat") == 1


@pytest.mark.parametrize("px4_clock", [True, False], ids=["px4-clock", "exact-clock"])
def test_strict_lockstep_and_stall_report(px4_clock):
    # 1 s: a loaded machine can delay a normal answer by a few hundred ms; the stall that
    # counts is the one of the withheld step (matched by its time below)
    cfg = PlantConfig(noise=False, stall_timeout=1.0)
    with running_plant(cfg) as p:
        c = p.connect(px4_clock=px4_clock)
        c.handshake()
        steps = c.run(300)
        times = [s.sensor.time_usec for s in steps]
        assert times[0] == sample_time_us(0) == 2000
        assert set(np.diff(times).tolist()) == {4000}
        assert all(s.sensor.id == 0 for s in steps)
        # withhold the answer: the plant must report a stall and send nothing else
        pending = c.next_step()
        mark = f"time_usec={pending.sensor.time_usec}"

        def stalled_here() -> bool:
            return any(r[0] == "stall" and mark in r[1] for r in p.events.records)

        deadline = time.monotonic() + TIMEOUT
        while not stalled_here() and time.monotonic() < deadline:
            p.events.wait_for("stall", 1.0, count=1 + sum(
                r[0] == "stall" for r in p.events.records))
        kind, text, sim_t = [r for r in p.events.records if r[0] == "stall" and mark in r[1]][0]
        assert sim_t == pytest.approx((pending.sensor.time_usec - 2000) * 1e-6)
        assert "HIL_ACTUATOR_CONTROLS" in text  # the last message it got
        assert not c.queue
        c.sock.setblocking(False)
        with pytest.raises(BlockingIOError):
            c.sock.recv(1)  # no HIL_SENSOR ran ahead while it waited
        c.sock.setblocking(True)
        c.answer(pending)
        nxt = c.next_step()
        assert nxt.sensor.time_usec == pending.sensor.time_usec + 4000
        assert p.events.wait_for("resumed", TIMEOUT)
        c.answer(nxt)
        c.close()


def test_values_at_rest():
    with running_plant(PlantConfig(seed=2)) as p:
        c = p.connect()
        c.handshake()
        steps = c.run(500, mode=DISARMED)
        c.close()
    field = p.runner.field  # WMM at home (or its stored value without pygeomag)
    assert field.strength * 1e4 == pytest.approx(0.4834, abs=0.002)
    s = [x.sensor for x in steps[50:]]
    acc = np.array([[m.xacc, m.yacc, m.zacc] for m in s])
    assert acc[:, 2].mean() == pytest.approx(-9.81, abs=0.1)
    assert np.abs(acc[:, :2].mean(axis=0)).max() < 0.2
    gyro = np.array([[m.xgyro, m.ygyro, m.zgyro] for m in s])
    assert np.abs(gyro.mean(axis=0)).max() < 0.005
    baro = [m for m in s if m.fields_updated & link.FIELDS_BARO == link.FIELDS_BARO]
    mag = [m for m in s if m.fields_updated & link.FIELDS_MAG == link.FIELDS_MAG]
    assert len(baro) == pytest.approx(len(s) / 5, abs=2)
    assert len(mag) == pytest.approx(len(s) * 0.4, abs=2)
    assert all(m.fields_updated & 0x3F == 0x3F and m.fields_updated & 0x400 == 0 for m in s)
    assert {m.fields_updated for m in s} <= {0x3F, 0x3F | 0x1C0, 0x3F | 0x1A00, 0x1BFF}
    p_hpa = np.mean([m.abs_pressure for m in baro])
    assert p_hpa == pytest.approx(env.isa_pressure(488.0) / 100.0, abs=0.01)
    assert np.mean([m.temperature for m in baro]) == pytest.approx(288.15 - 0.0065 * 488 - 273.15,
                                                                   abs=0.01)
    strength = np.mean([math.sqrt(m.xmag ** 2 + m.ymag ** 2 + m.zmag ** 2) for m in mag])
    assert strength == pytest.approx(field.strength * 1e4, rel=0.02)
    gps = [g for x in steps for g in x.gps]
    assert len(gps) == pytest.approx(500 / 25, abs=1)
    for g in gps:
        assert g.fix_type == 3 and g.satellites_visible >= 6
        assert (g.eph, g.epv) == (50, 80)  # cm
        assert abs(g.lat - 473977420) < 150 and abs(g.lon - 85455940) < 200  # ~1.5 m
        assert abs(g.alt - HOME_ALT_MM) < 2000
        assert abs(g.vn) < 30 and abs(g.ve) < 30 and abs(g.vd) < 30  # cm/s
    states = [m for x in steps for m in x.state]
    assert states and all(m.alt == HOME_ALT_MM and m.lat == 473977420 for m in states)
    assert states[-1].zacc == 0  # at rest: no NED acceleration (mG)


def test_hover_command_holds_altitude_for_10_s(tmp_path):
    """Spawned at 10 m with the rotors at hover speed, noise off: the airframe map's hover
    control keeps the altitude within 5 cm for 10 s (2500 lockstep steps)."""
    af = airframe()
    cfg = PlantConfig(noise=False, initial_position=(0.0, 0.0, -10.0),
                      initial_rotor_speed=af.hover_rotor_speed, log_rate=50.0)
    u = hover_control()
    with running_plant(cfg, log_dir=tmp_path) as p:
        c = p.connect()
        c.handshake(interval_us=20000)
        steps = c.run(2500, controls=[u] * 8)
        c.close()
        assert p.events.wait_for("session", TIMEOUT)
    alts = np.array([m.alt for s in steps for m in s.state])
    assert len(alts) >= 495
    assert np.abs(alts - (HOME_ALT_MM + 10000)).max() <= 50  # mm
    baro_alt = np.array([s.sensor.pressure_alt for s in steps])
    assert np.abs(baro_alt - 498.0).max() < 0.05
    log = FlightLog.read_csv(tmp_path / "log.csv")
    assert log.columns == PLANT_LOG_COLUMNS and log.columns[:len(LOG_COLUMNS)] == LOG_COLUMNS
    assert len(log) == 500  # 50 Hz for 10 s
    assert np.abs(log["z"] + 10.0).max() < 0.05
    assert log["t"][-1] == pytest.approx(9.98)
    assert log["thrust"] == pytest.approx(af.hover_thrust, rel=1e-6)
    assert log["w1"] == pytest.approx(af.hover_rotor_speed, rel=1e-6)
    assert np.isnan(log["kp_z"]).all() and np.isnan(log["z_ref"]).all()
    assert (log["armed"] == 1).all() and (log["clamped"] == 0).all()
    # and the map matters: 3 % more command climbs well beyond that band
    with running_plant(PlantConfig(noise=False, initial_position=(0.0, 0.0, -10.0),
                                   initial_rotor_speed=af.hover_rotor_speed)) as p:
        c = p.connect()
        c.handshake()
        steps = c.run(500, controls=[u * 1.03] * 8)
        c.close()
    assert steps[-1].state[-1].alt - (HOME_ALT_MM + 10000) > 500


def test_same_seed_gives_byte_identical_stream():
    def stream(seed: int) -> bytes:
        with running_plant(PlantConfig(seed=seed)) as p:
            c = p.connect()
            c.handshake()
            c.run(150, mode=DISARMED)
            c.run(150, controls=[hover_control() * 1.2] * 8)  # take off: moving truth
            c.close()
        return bytes(c.raw)

    a, b, other = stream(7), stream(7), stream(8)
    assert len(a) > 300 * 74
    assert a == b
    assert a != other


def test_reconnect_after_drop(tmp_path):
    with running_plant(PlantConfig(noise=False), log_dir=tmp_path) as p:
        c = p.connect()
        c.handshake()
        steps = c.run(250, controls=[1.0] * 8)  # full thrust: climbs
        assert steps[-1].state[-1].alt > HOME_ALT_MM + 1000
        c.close()  # PX4 killed
        assert p.events.wait_for("dropped", TIMEOUT)
        assert p.events.wait_for("reset", TIMEOUT)
        c2 = p.connect()
        c2.handshake()
        again = c2.run(20, mode=DISARMED)
        assert again[0].sensor.time_usec == sample_time_us(0)
        assert again[0].sensor.zacc == pytest.approx(-9.81, abs=2e-5)  # clean + dither
        assert again[-1].state[-1].alt == HOME_ALT_MM
        c2.close()
        assert p.events.wait_for("session", TIMEOUT, count=2)
    first, second = p.runner.sessions
    assert first.reason == second.reason == "dropped" and first.steps >= 250
    assert (tmp_path / "log.csv").is_file() and (tmp_path / "log_2.csv").is_file()
    assert p.events.count("connected") == 2


# ---------------------------------------------------------------------------- robustness


@pytest.mark.parametrize("px4_clock", [True, False], ids=["px4-clock", "exact-clock"])
def test_boot_phase_then_lockstep(px4_clock):
    """PX4 answers nothing for its first ~50 ms of sim time: the plant advances at the boot
    pace, then switches to strict lockstep at the first actuator message, whichever clock
    the autopilot stamps its answers with."""
    with running_plant(PlantConfig(noise=False, boot_wait=0.002)) as p:
        c = p.connect(px4_clock=px4_clock)
        c.handshake()
        silent = [c.next_step() for _ in range(15)]  # booting: no answers
        assert [s.sensor.time_usec for s in silent] == [sample_time_us(i) for i in range(15)]
        assert p.events.count("lockstep") == 0
        answers = 0
        steps = []
        for _ in range(60):  # from now on answer every HIL_SENSOR, as PX4 does
            s = c.next_step()
            steps.append(s)
            c.answer(s)
            answers += 1
        assert p.events.wait_for("lockstep", TIMEOUT)
        times = [s.sensor.time_usec for s in silent + steps]
        assert set(np.diff(times).tolist()) == {4000}  # one clock, no gaps, no repeats
        c.close()
        assert p.events.wait_for("session", TIMEOUT)
    clock = [t for k, t, _ in p.events.records if k == "clock"]
    assert len(clock) == 1 and clock[0].startswith("autopilot actuator clock: "
                                                   + ("offset" if px4_clock else "exact"))
    res = p.runner.sessions[0]
    # answers to HIL_SENSORs sent before the plant saw the first one are stale, all others
    # drove exactly one physics step each
    assert res.answered + res.stale == answers
    assert res.answered >= 50 and res.stale <= 10
    assert res.steps >= 15 + res.answered


def test_malformed_input_and_floods_never_stall():
    with running_plant(PlantConfig(noise=False)) as p:
        c = p.connect()
        c.handshake()
        steps = c.run(20)
        rng = random.Random(4)
        step = c.next_step()
        good = c.actuator(step.sensor.time_usec, [0.1] * 8).pack(c.enc)
        bad_crc = bytearray(good)
        bad_crc[-1] ^= 0xFF
        unknown = bytes([0xFD, 2, 0, 0, 9, 1, 1]) + struct.pack("<I", 60001)[:3] + b"\x01\x02"
        unknown += struct.pack("<H", link.x25_crc(unknown[1:]))
        forged = bytes([0xFD, 250, 0, 0, 3, 1, 1, 93, 0, 0])  # claims 250 bytes, never sent
        garbage = bytes(rng.getrandbits(8) for _ in range(3000))
        garbage = garbage.replace(b"\xfd", b"\x00").replace(b"\xfe", b"\x00")  # no frames
        c.send_raw(garbage + bytes(bad_crc) + unknown)
        for _ in range(300):  # flood: stale actuators, heartbeats, unrelated messages
            c.send(c.actuator(step.sensor.time_usec - 4000, [0.9] * 8))
            c.send(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3))
            c.send(mavlink.MAVLink_attitude_message(1, 0, 0, 0, 0, 0, 0))
        c.send_raw(good)
        nxt = c.next_step()
        assert nxt.sensor.time_usec == step.sensor.time_usec + 4000
        c.answer(nxt)
        c.send_raw(forged)  # an incomplete frame swallowing the next answer...
        nxt2 = c.next_step()
        c.answer(nxt2)  # ...is dropped after resync_after and the answer still counts
        steps = c.run(30)
        assert steps[0].sensor.time_usec == nxt2.sensor.time_usec + 4000
        assert set(np.diff([s.sensor.time_usec for s in steps]).tolist()) == {4000}
        c.close()
        assert p.events.wait_for("session", TIMEOUT)
    res = p.runner.sessions[0]
    assert res.stale == 300
    assert res.stats["bad_frames"] >= 2 and res.stats["unknown"] == 1
    assert res.stats["resyncs"] >= 1
    assert p.events.count("malformed") >= 1 and p.events.count("ignored") == 1  # ATTITUDE
    assert p.events.count("stale") == 1


def test_nan_inf_and_out_of_range_controls_are_clamped(tmp_path):
    inf, nan = float("inf"), float("nan")
    with running_plant(PlantConfig(noise=False), log_dir=tmp_path) as p:
        c = p.connect()
        c.handshake()
        steps = c.run(100, controls=[nan, inf, -inf, 2.0, -1.0, 1.0, 1.0, 1.0])
        last = steps[-1]
        c.close()
        assert p.events.wait_for("session", TIMEOUT)
    s = last.sensor
    assert all(math.isfinite(v) for v in (s.xacc, s.yacc, s.zacc, s.xgyro, s.ygyro, s.zgyro))
    res = p.runner.sessions[0]
    assert res.clamped == 5 * 100
    assert p.events.count("clamped") >= 1
    log = FlightLog.read_csv(tmp_path / "log.csv")
    assert (log["clamped"] == 5).all()
    assert log["c1"][-1] == 0.0 and log["c2"][-1] == 1.0 and log["c4"][-1] == 1.0
    assert np.isfinite(log.data[:, :13]).all()


def test_speed_paces_to_the_wall_clock():
    with running_plant(PlantConfig(noise=False, speed=2.0)) as p:
        c = p.connect()
        c.handshake()
        c.run(100)  # 0.4 s of sim time at 2x real time: at least 0.2 s of wall clock
        c.close()
        assert p.events.wait_for("session", TIMEOUT)
    res = p.runner.sessions[0]
    assert res.answered == 100
    assert res.wall_time >= (res.steps - 1) * 0.004 / 2.0


def test_disarmed_commands_are_zero():
    with running_plant(PlantConfig(noise=False)) as p:
        c = p.connect()
        c.handshake()
        off = c.run(250, controls=[1.0] * 8, mode=DISARMED)
        on = c.run(250, controls=[1.0] * 8, mode=ARMED)
        c.close()
    assert off[-1].state[-1].alt == HOME_ALT_MM  # never lifted off
    assert on[-1].state[-1].alt > HOME_ALT_MM + 1000


def test_stall_exit_option():
    cfg = PlantConfig(noise=False, stall_timeout=1.0, on_stall="exit")  # 1 s: load-proof
    with running_plant(cfg) as p:
        c = p.connect()
        c.handshake()
        c.run(10)
        c.next_step()  # and never answer
        p.thread.join(TIMEOUT)
        assert not p.thread.is_alive()
        assert p.exit_code == EXIT_STALL
        assert p.runner.sessions[0].reason == "stall"
        c.close()


def test_client_garbage_then_close_is_a_drop():
    with running_plant(PlantConfig(noise=False)) as p:
        c = p.connect()
        c.send_raw(os.urandom(5000))
        c.close()
        assert p.events.wait_for("dropped", TIMEOUT)
        c2 = p.connect()  # still serving
        c2.handshake()
        assert len(c2.run(5)) == 5
        c2.close()


def test_clock_classification():
    assert classify_clock(4000) == classify_clock(123 * 4000) == "offset"
    assert classify_clock(2000) == classify_clock(sample_time_us(77)) == "exact"
    assert classify_clock(1234567) == "any"


# ---------------------------------------------------------------------------- codec


def _random_sensor(rng: random.Random) -> SensorSample:
    f = [rng.uniform(-50, 50) for _ in range(9)]
    special = [float("nan"), float("inf"), -0.0, 1e30]
    if rng.random() < 0.2:
        f[rng.randrange(9)] = rng.choice(special)
    return SensorSample(rng.randrange(0, 2**40), tuple(f[0:3]), tuple(f[3:6]),
                        tuple(x * 1e-5 for x in f[6:9]), rng.uniform(0, 2e5),
                        rng.uniform(-500, 9000), rng.uniform(200, 320),
                        rng.random() < 0.5, rng.random() < 0.5)


def test_fast_encoder_is_byte_identical_to_pymavlink():
    rng = random.Random(1)
    fast = mavlink.MAVLink(None, srcSystem=1, srcComponent=200)
    ref = mavlink.MAVLink(None, srcSystem=1, srcComponent=200)
    for i in range(400):
        s = _random_sensor(rng)
        a = link.FAST_HIL_SENSOR.pack(fast, link.hil_sensor_values(s))
        b = link.hil_sensor_message(s).pack(ref)
        ref.seq = (ref.seq + 1) & 0xFF
        assert a == b, i
        g = GpsSample(rng.randrange(0, 2**40), rng.uniform(-89, 89), rng.uniform(-180, 180),
                      rng.uniform(-1e7, 1e7), tuple(rng.uniform(-400, 400) for _ in range(3)),
                      rng.uniform(0, 1e3), rng.uniform(0, 1e3), rng.randrange(0, 300),
                      rng.randrange(-5, 300))
        assert link.FAST_HIL_GPS.pack(fast, link.hil_gps_values(g)) == \
            link.hil_gps_message(g).pack(ref)
        ref.seq = (ref.seq + 1) & 0xFF
        st = link.StateSample(rng.randrange(0, 2**40),
                              tuple(rng.uniform(-1, 1) for _ in range(4)),
                              tuple(rng.uniform(-10, 10) for _ in range(3)),
                              rng.uniform(-89, 89), rng.uniform(-180, 180),
                              rng.uniform(-1e3, 1e4),
                              tuple(rng.uniform(-500, 500) for _ in range(3)),
                              tuple(rng.uniform(-500, 500) for _ in range(3)),
                              rng.uniform(0, 1000))
        assert link.FAST_HIL_STATE.pack(fast, link.hil_state_values(st)) == \
            link.hil_state_message(st).pack(ref)
        ref.seq = (ref.seq + 1) & 0xFF
    assert fast.seq == ref.seq


def test_fast_actuator_decoder_equals_pymavlink():
    rng = random.Random(2)
    enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    stats = link.LinkStats()
    dec = link._Decoder(stats)
    frames, expect = [], []
    for i in range(300):
        c = [rng.choice([0.0, rng.random(), float("nan"), 1.0]) for _ in range(16)]
        if i % 7 == 0:
            c = [0.0] * 16  # heavy truncation
        msg = mavlink.MAVLink_hil_actuator_controls_message(rng.randrange(0, 2**63), c,
                                                            rng.randrange(256),
                                                            rng.randrange(2**40))
        buf = msg.pack(enc)
        enc.seq = (enc.seq + 1) & 0xFF
        ref = mavlink.MAVLink(None)
        m = ref.parse_char(buf)
        expect.append(ActuatorCommand(m.time_usec, tuple(m.controls), m.mode, m.flags))
        frames.append(buf)
    out: deque = deque()
    dec.feed(b"".join(frames), out)
    got = list(out)
    assert len(got) == len(expect)
    for g, e in zip(got, expect, strict=True):
        assert g.time_usec == e.time_usec and g.mode == e.mode and g.flags == e.flags
        assert np.array_equal(np.array(g.controls), np.array(e.controls), equal_nan=True)
    # a bad CRC falls through to pymavlink, which reports it and resynchronises
    bad = bytearray(frames[0])
    bad[12] ^= 0x55
    out.clear()
    dec.feed(bytes(bad) + frames[1], out)
    assert len(out) == 1 and stats.bad_frames == 1


def test_decoder_survives_exceptions_inside_pymavlink():
    enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    frames = []
    for i in range(3):
        frames.append(mavlink.MAVLink_heartbeat_message(2, 12, 0, i, 0, 3).pack(enc))
        enc.seq += 1
    stats = link.LinkStats()
    dec = link._Decoder(stats)
    calls = []
    real = dec.mav.decode

    def flaky(buf):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("decoder bug")
        return real(buf)

    dec.mav.decode = flaky
    out: deque = deque()
    dec.feed(b"".join(frames), out)
    assert [e.source_system for e in out] == [1, 1]  # the second frame was lost, not more
    assert stats.bad_frames == 1


def test_x25_crc_matches_pymavlink():
    from pymavlink.generator.mavcrc import x25crc_slow

    rng = random.Random(3)
    for n in (0, 1, 2, 17, 255, 300):
        data = bytes(rng.getrandbits(8) for _ in range(n))
        assert link.x25_crc(data) == x25crc_slow(data).crc


# ---------------------------------------------------------------------------- command line


def _free_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _connect_retry(port: int, deadline_s: float = 60.0) -> FakePX4:
    import time

    deadline = time.monotonic() + deadline_s
    while True:
        try:
            return FakePX4(port)
        except ConnectionRefusedError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)  # like PX4: retry until the simulator listens


def test_cli_plant_runs_a_session(tmp_path):
    """`octo-sitl plant` with no --speed paces to real time (like jMAVSim and Gazebo): 50
    lockstep steps (0.2 s of sim time) take at least 0.2 s of wall time (a lower bound only:
    a loaded machine may be slower, never faster)."""
    port = _free_port()
    cmd = [sys.executable, "-m", "octo_sitl.cli", "plant", "--port", str(port), "--once",
           "--duration", "0.2", "--log-dir", str(tmp_path), "--no-noise", "--boot-wait", "10",
           "--home", "47.397742,8.545594,488"]
    proc = subprocess.Popen(cmd, cwd=REPO, stderr=subprocess.PIPE, text=True)
    try:
        c = _connect_retry(port)
        c.handshake()
        c.run(1)
        wall0 = time.monotonic()
        steps = c.run(49)
        wall = time.monotonic() - wall0
        with pytest.raises((ConnectionError, TimeoutError)):
            c.next_step(timeout=TIMEOUT)  # the plant closed after 0.2 s of sim time
        c.close()
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert len(steps) == 49
    assert wall >= 40 * 0.004, f"49 steps in {wall:.3f} s wall: not paced to real time"
    assert len(FlightLog.read_csv(tmp_path / "log.csv")) == 50
    events = (tmp_path / "events.log").read_text()
    assert "connected" in events and "duration" in events and "connected" in err


def test_cli_plant_bad_options_exit_2(tmp_path):
    for args, msg in [(["--home", "47,8"], "--home"), (["--speed", "-1"], "--speed"),
                      (["--airframe", str(tmp_path / "nope.yaml")], "nope.yaml")]:
        r = subprocess.run([sys.executable, "-m", "octo_sitl.cli", "plant", "--port", "0",
                            "--log-dir", str(tmp_path), *args], cwd=REPO, capture_output=True,
                           text=True, timeout=60)
        assert r.returncode == 2, r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and msg in lines[0]
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen(1)
    try:
        r = subprocess.run([sys.executable, "-m", "octo_sitl.cli", "plant", "--port",
                            str(busy.getsockname()[1]), "--log-dir", str(tmp_path)], cwd=REPO,
                           capture_output=True, text=True, timeout=60)
    finally:
        busy.close()
    assert r.returncode == 2 and "cannot listen" in r.stderr
