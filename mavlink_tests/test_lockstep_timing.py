"""The swarm plant's lockstep helpers: SimulatorConnection.hold/flush (every vehicle's
HIL_SENSOR sampled before any is written) on a real loopback TCP link, and the step-timing
accounting of sim/lockstep_timing.py (which flight steps are late, by how much, and which
vehicle answered last).

Why hold/flush: PX4 v1.15's simulator receiver thread runs at SCHED_PRIORITY_MAX
(src/modules/simulation/simulator_mavlink/SimulatorMavlink.cpp, simulator_mavlink_main) and
answers only after every lockstep component has run (SimulatorMavlink::send,
px4_lockstep_wait_for_components), so a PX4 woken by its HIL_SENSOR can take the CPU before
the plant writes the next vehicle's.
"""

from __future__ import annotations

import socket

import pytest
from pymavlink.dialects.v20 import common as mavlink

from octo_sitl.mavlink.simulator_link import LinkClosed, SimulatorConnection, SimulatorServer
from octo_sitl.physics.sensors import SensorSample
from octo_sitl.sim.lockstep_timing import LockstepTiming


def _sample(t_us: int) -> SensorSample:
    return SensorSample(t_us, (0.0, 0.0, -9.8), (0.0, 0.0, 0.0), (2e-5, 0.0, 4e-5), 95460.0,
                        488.0, 285.0, True, True)


def _pair() -> tuple[SimulatorServer, SimulatorConnection, socket.socket]:
    server = SimulatorServer("127.0.0.1", 0)
    peer = socket.create_connection(("127.0.0.1", server.port), timeout=5.0)
    conn = server.accept(5.0)
    assert conn is not None
    return server, conn, peer


def _messages(peer: socket.socket, timeout: float) -> list:
    """What the peer can read within `timeout` s (HIL_SENSOR messages decoded)."""
    dec = mavlink.MAVLink(None)
    peer.settimeout(timeout)
    out = []
    try:
        while True:
            data = peer.recv(65536)
            if not data:
                break
            out += dec.parse_buffer(data) or []
    except TimeoutError:
        pass
    return out


def test_held_steps_are_written_only_at_flush_in_order_and_a_closed_peer_is_linkclosed():
    server, conn, peer = _pair()
    try:
        conn.hold()
        conn.send_step(_sample(2000))
        conn.send_step(_sample(6000))
        assert _messages(peer, 0.2) == []  # nothing on the wire while held
        assert conn.stats.bytes_sent == 0
        conn.flush()
        got = _messages(peer, 0.5)
        assert [m.get_type() for m in got] == ["HIL_SENSOR", "HIL_SENSOR"]
        assert [m.time_usec for m in got] == [2000, 6000]
        assert conn.stats.bytes_sent > 0
        conn.send_step(_sample(10000))  # not held any more: written at once
        assert [m.time_usec for m in _messages(peer, 0.5)] == [10000]
        conn.flush()  # nothing held: a no-op
        conn.close()
        conn.hold()
        with pytest.raises(LinkClosed):
            conn.send_step(_sample(14000))
    finally:
        peer.close()
        conn.close()
        server.close()
    assert conn.fileno() == -1


def test_timing_counts_flight_steps_only_late_ones_and_the_last_to_answer():
    t = LockstepTiming(0.004, 2)
    clock = 0.0

    def step(answer_ms: tuple[float, float], work_ms: float, flight: bool) -> None:
        nonlocal clock
        t0 = clock
        t.start(t0)
        t.sent(0, t0 + 0.0001)
        t.sent(1, t0 + 0.0002)
        t.all_sent(t0 + 0.0002)
        for i, a in enumerate(answer_ms):
            t.answered(i, t0 + a / 1e3)
        t.all_answered(t0 + max(answer_ms) / 1e3)
        t.stepped(t0 + work_ms / 1e3 - 0.0001)
        t.finished(t0 + work_ms / 1e3)
        clock = t0 + max(work_ms / 1e3, 0.004)
        t.paced(clock, flight)

    step((1.0, 2.0), 3.0, flight=False)  # start-up: not counted
    for _ in range(6):
        step((1.0, 2.0), 3.0, flight=True)
    for _ in range(2):
        step((4.5, 1.0), 6.0, flight=True)  # late by 2 ms, vehicle 0 answered last
    assert t.steps == 9 and t.phases["work"].n == 8
    assert t.late == 2 and t.late_s == pytest.approx(0.004)
    assert t.last_answer == [2, 6]
    assert t.phases["work"].worst == pytest.approx(0.006)
    assert t.answers[0].mean() == pytest.approx((6 * 0.0009 + 2 * 0.0044) / 8)
    line = t.summary()
    assert "8 flight steps" in line and "over the 4 ms budget 2 (25.0%" in line, line
    d = t.as_dict()
    assert d["late"] == 2 and d["flight_steps"] == 8 and sum(
        d["phases"]["work"]["hist_0p25ms"]) == 8
    assert "no flight steps" in LockstepTiming(0.004, 1).summary()


def test_realtime_thread_is_fifo_where_allowed_one_event_in_every_case_and_restored(monkeypatch):
    """The paced world's thread (sim/pacing.realtime_thread), in a thread of its own."""
    import os
    import threading

    from octo_sitl.sim.event_log import EventLog
    from octo_sitl.sim.pacing import PLANT_SCHED_ENV, realtime_thread

    seen: dict = {}

    def run() -> None:
        ev = EventLog(None, echo=None)
        before = os.sched_getscheduler(0)
        restore = realtime_thread(ev)
        seen["during"] = os.sched_getscheduler(0)
        if restore is not None:
            restore()
        seen.update(before=before, after=os.sched_getscheduler(0), restored=restore is not None,
                    events=[(k, t) for k, t, _ in ev.records])

    for want in ("fifo", "normal", "realtime"):  # the last one unknown
        monkeypatch.setenv(PLANT_SCHED_ENV, want)
        th = threading.Thread(target=run)
        th.start()
        th.join(10.0)
        assert seen["after"] == seen["before"]
        if want != "fifo":
            assert not seen["restored"] and seen["during"] == seen["before"]
            assert [k for k, _ in seen["events"]] == ["realtime"]
            text = seen["events"][0][1]
            assert ("neither fifo nor normal" in text) == (want == "realtime"), text
            assert "normal scheduling" in text, text
        elif seen["restored"]:
            assert seen["during"] == os.SCHED_FIFO
            assert [k for k, _ in seen["events"]] == ["realtime"]
            assert "SCHED_FIFO" in seen["events"][0][1]
        else:  # unprivileged: one line saying why
            assert [k for k, _ in seen["events"]] == ["realtime"]
            assert "not real-time" in seen["events"][0][1]
