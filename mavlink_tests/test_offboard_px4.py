"""Offboard position/velocity setpoints flown as PX4 v1.15 flies them, through real sockets: a
pymavlink companion on the API link (UDP) streams SET_POSITION_TARGET_LOCAL_NED as MAVSDK's
offboard plugin does (20 Hz, its type masks), our autopilot flies the real plant (TCP
lockstep, default sensor noise); the checks read the plant's ground truth.

PX4 sources (v1.15): src/modules/mavlink/mavlink_receiver.cpp
`handle_message_set_position_target_local_ned` (BODY_NED velocity rotated by the heading, yaw
rate bit 12), src/modules/mc_pos_control/PositionControl/PositionControl.cpp
`_positionControl` (velocity setpoint = MPC_XY_P x position error + velocity feedforward,
limited to MPC_XY_VEL_MAX by ControlMath::constrainXY with the position part first; vertical
limits MPC_Z_VEL_MAX_UP / _DN), and MulticopterPositionControl.cpp (the limits from the
parameters when no flight task constrains them, as in offboard).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink
from test_gcs_live import ACCEPTED, Live, plant  # noqa: F401  (the module fixture)

from octo_sitl.autopilot.flight_control import quaternion_to_euler
from octo_sitl.autopilot.interface import FlightMode
from octo_sitl.physics.environment import PX4_HOME, LocalProjection

# the type masks MAVSDK's offboard plugin sends
MASK_VELOCITY_BODY_YAWSPEED = 0x1C7 | 0x400  # pos, accel and yaw ignored: velocity + yaw rate
MASK_POSITION_VELOCITY_YAW = 0x1C0 | 0x800  # accel and yaw rate ignored
STREAM_STEPS = 12  # 250 Hz / 12: MAVSDK's ~20 Hz
PROJ = LocalProjection(PX4_HOME)


def _truth(v: Live) -> tuple[tuple[float, float, float], tuple[float, float, float], float]:
    """Plant truth: NED position from the plant's home, NED velocity, yaw (rad)."""
    s = v.runner.truth
    assert s is not None
    return (PROJ.to_ned(s.latitude_deg, s.longitude_deg, s.altitude_m), s.velocity,
            quaternion_to_euler(s.quaternion)[2])


def _target(v: Live, frame: int, mask: int, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0),
            yaw: float = 0.0, yaw_rate: float = 0.0) -> Callable[[], None]:
    def send() -> None:
        v.api.send(mavlink.MAVLink_set_position_target_local_ned_message(
            int(v.t * 1000) & 0xFFFFFFFF, 1, 1, frame, mask, *pos, *vel, 0.0, 0.0, 0.0, yaw,
            yaw_rate))
    return send


def _fly(v: Live, seconds: float, send: Callable[[], None],
         watch: Callable[[], bool | None] | None = None) -> bool:
    """Stream `send` at 20 Hz for up to `seconds` of sim time; True once `watch()` is True."""
    end, n = v.t + seconds, 0
    while v.t < end:
        if n % STREAM_STEPS == 0:
            send()
        n += 1
        v.step()
        if watch is not None and watch():
            return True
    return watch is None


def _set_mode(v: Live, main: int, sub: int = 0) -> None:
    v.api.send(mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, main, sub, 0, 0, 0, 0))


def test_body_velocity_with_yaw_rate_flies_a_circle(plant):  # noqa: F811
    """MAVSDK's offboard_velocity_body circle: 5 m/s forward (BODY_NED) with a 30 deg/s yaw
    rate. PX4 turns the heading at the commanded rate and the body velocity, re-rotated by
    the heading at every setpoint, bends the track into a circle of radius v / r = 9.5 m."""
    with Live(plant) as v:
        v.take_off(3.0)
        rate = math.radians(30.0)
        send = _target(v, mavlink.MAV_FRAME_BODY_NED, MASK_VELOCITY_BODY_YAWSPEED,
                       vel=(0.0, 0.0, 0.0), yaw_rate=0.0)
        _fly(v, 0.5, send)
        _set_mode(v, 6)  # OFFBOARD
        assert _fly(v, 2.0, send, lambda: v.core.status().mode == FlightMode.OFFBOARD)
        send = _target(v, mavlink.MAV_FRAME_BODY_NED, MASK_VELOCITY_BODY_YAWSPEED,
                       vel=(5.0, 0.0, 0.0), yaw_rate=rate)
        track: list[tuple[float, tuple, tuple, float]] = []

        def record() -> None:
            p, vel, yaw = _truth(v)
            track.append((v.t, p, vel, yaw))
        _fly(v, 15.0, send, lambda: record())
        t = np.array([s[0] for s in track])
        yaw = np.unwrap([s[3] for s in track])
        p = np.array([s[1] for s in track])
        vel = np.array([s[2] for s in track])
        late = t > t[0] + 3.0  # after the spin-up
        yaw_rate = (yaw[late][-1] - yaw[late][0]) / (t[late][-1] - t[late][0])
        course = np.unwrap(np.arctan2(vel[late, 1], vel[late, 0]))
        turned = math.degrees(course[-1] - course[0])
        speed = np.hypot(vel[late, 0], vel[late, 1])
        spread = np.ptp(p[:, :2], axis=0)
        print(f"\nbody velocity + yaw rate: heading rate {math.degrees(yaw_rate):.1f} deg/s "
              f"(30), course turned {turned:.0f} deg in {t[late][-1] - t[late][0]:.1f} s, "
              f"speed {speed.mean():.2f} m/s, track extent {spread.round(1)} m")
        assert abs(yaw_rate - rate) < math.radians(3.0)
        assert turned > 250.0  # the track curves with the heading (a line: 0)
        assert np.all(spread < 2 * 5.0 / rate + 4.0)  # a circle's diameter, not 60 m of line
        assert 4.0 < speed.mean() < 5.5


MASK_VELOCITY_YAW = 0x1C7 | 0x800  # MAVSDK set_velocity_ned: velocity + yaw
# MAVSDK's offboard_velocity_ned legs: (north, east, down m/s, yaw deg), seconds
VELOCITY_NED_LEGS = [((0.0, 0.0, -2.0, 0.0), 4.0), ((2.0, 0.0, 0.0, 90.0), 4.0),
                     ((-2.0, 0.0, 0.0, 270.0), 4.0), ((0.0, -2.0, 0.0, 90.0), 4.0),
                     ((0.0, 2.0, 0.0, 90.0), 4.0), ((0.0, 0.0, 0.0, 180.0), 2.0),
                     ((0.0, 0.0, 1.0, 0.0), 4.0)]


def climb_stop(t: np.ndarray, up: np.ndarray) -> tuple[float, int, int]:
    """Where a ~2 m/s climb ends: from the last sample at >= 1.9 m/s before the climb rate
    `up` (m/s) first falls to <= 0.05 m/s, the time to that fall (s) and both indices."""
    first = int(np.argmax(up >= 1.9))
    stop = first + int(np.argmax(up[first:] <= 0.05))
    last = first + int(np.flatnonzero(up[first:stop] >= 1.9)[-1])
    return float(t[stop] - t[last]), last, stop


def test_velocity_ned_example_stops_its_climb_as_px4_and_ends_on_the_ground(plant):  # noqa: F811
    """MAVSDK's offboard_velocity_ned, its setpoints at its times (sim time here): arm on the
    ground, velocity 0, OFFBOARD, 2 m/s up for 4 s, the four 2 m/s horizontal legs with
    vz 0, a turn, 1 m/s down for 4 s, then Hold.

    PX4 v1.15 flies an offboard velocity setpoint raw: mavlink_receiver.cpp
    (handle_message_set_position_target_local_ned) publishes it as trajectory_setpoint, which
    MulticopterPositionControl.cpp hands to PositionControl with no flight task (no jerk or
    acceleration limit), clamped to MPC_Z_VEL_MAX_UP/DN and MPC_XY_VEL_MAX
    (PositionControl.cpp _positionControl); its velocity loop (MPC_Z_VEL_P_ACC 12.1 on our
    airframe) then brakes the climb at the thrust limit MPC_THR_MIN. Measured on real PX4
    v1.15.4 with our plant (`python tools/mavsdk_examples.py --only offboard_velocity_ned
    --against px4 --instance auto`, then `python tools/climb_stop.py` on the plant's
    log.csv): the climb rate falls from 1.9 to 0.05 m/s in 0.33 s, +0.29 m; the descent ends
    on the ground and PX4 holds there, armed (its land detector needs a descent setpoint).
    Ours smoothed the reference (MPC_ACC_DOWN_MAX, MPC_JERK_AUTO): 1.24 s, +1.46 m, and the
    descent ended 0.9 m up."""
    crashes = plant.events.count("crash")
    with Live(plant) as v:
        assert v.run(10.0, lambda: v.core.status().armable)
        assert v.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == ACCEPTED
        hold = _target(v, mavlink.MAV_FRAME_LOCAL_NED, MASK_VELOCITY_YAW)
        _fly(v, 0.3, hold)
        _set_mode(v, 6)  # OFFBOARD
        assert _fly(v, 2.0, hold, lambda: v.core.status().mode == FlightMode.OFFBOARD)
        rec: list[tuple[float, float, float]] = []

        def record() -> None:
            p, vel, _ = _truth(v)
            rec.append((v.t, -p[2], -vel[2]))
        for (n, e, d, yaw), seconds in VELOCITY_NED_LEGS:
            _fly(v, seconds, _target(v, mavlink.MAV_FRAME_LOCAL_NED, MASK_VELOCITY_YAW,
                                     vel=(n, e, d), yaw=math.radians(yaw)), record)
        t, h, up = (np.array(c) for c in zip(*rec, strict=True))
        took, last, stop = climb_stop(t, up)
        rise = h[stop] - h[last]
        end_h = h[-1]
        _set_mode(v, 4, 3)  # Hold, as the example's offboard.stop()
        assert v.run(2.0, lambda: v.core.status().mode == FlightMode.AUTO_LOITER)
        v.run(3.0)
        st = v.core.status()
        print(f"\nvelocity_ned: climb stopped in {took:.2f} s, +{rise:.2f} m (PX4 0.33 s, "
              f"+0.29 m); top {h.max():.2f} m; after the descent {end_h:.2f} m; Hold: armed "
              f"{st.armed}, {-_truth(v)[0][2]:.2f} m")
        assert took < 0.6 and rise < 0.6
        assert end_h < 0.3  # the 4 s at 1 m/s down reach (about) the ground, as on PX4
        assert st.armed and st.mode == FlightMode.AUTO_LOITER and -_truth(v)[0][2] < 0.15
    assert plant.events.count("crash") == crashes


def test_position_velocity_setpoint_50_m_away_flies_limited_and_holds(plant):  # noqa: F811
    """MAVSDK's offboard_position_velocity_ned: climb to 10 m with 1 m/s up as feedforward
    (PX4 settles 1 m higher: 1 m/s / MPC_Z_P), then position (50, 0, -10) with 1 m/s north
    as feedforward. PX4 limits the velocity setpoint to MPC_XY_VEL_MAX (position error
    first), arrives and settles where the feedforward balances the position loop
    (x = 50 + 1 / MPC_XY_P); Hold then holds within +-0.3 m."""
    crashes = plant.events.count("crash")
    with Live(plant) as v:
        vmax = v.core.params.get("MPC_XY_VEL_MAX")
        vup = v.core.params.get("MPC_Z_VEL_MAX_UP")
        v.take_off(3.0)
        climb = _target(v, mavlink.MAV_FRAME_LOCAL_NED, MASK_POSITION_VELOCITY_YAW,
                        pos=(0.0, 0.0, -10.0), vel=(0.0, 0.0, -1.0))
        _fly(v, 0.5, climb)
        _set_mode(v, 6)
        assert _fly(v, 2.0, climb, lambda: v.core.status().mode == FlightMode.OFFBOARD)
        peak = {"h": 0.0, "up": 0.0}

        def watch_speed() -> None:
            _, vel, _ = _truth(v)
            peak["h"] = max(peak["h"], math.hypot(vel[0], vel[1]))
            peak["up"] = max(peak["up"], -vel[2])
        _fly(v, 10.0, climb, watch_speed)
        # PX4 settles where the 1 m/s up feedforward balances MPC_Z_P (1.5 on our airframe:
        # 0.67 m above -10 m; real PX4 v1.15.4, tools/mavsdk_examples.py: 10.67 m up)
        z_p, xy_p = v.core.params.get("MPC_Z_P"), v.core.params.get("MPC_XY_P")
        assert abs(v.core.status().position[2] + 10.0 + 1.0 / z_p) < 0.3
        go = _target(v, mavlink.MAV_FRAME_LOCAL_NED, MASK_POSITION_VELOCITY_YAW,
                     pos=(50.0, 0.0, -10.0), vel=(1.0, 0.0, 0.0))
        settle_x = 50.0 + 1.0 / xy_p  # PX4: 1 m/s against MPC_XY_P (0.835: 51.2 m)

        def arrived() -> bool:
            watch_speed()
            p = v.core.status().position
            return abs(p[0] - settle_x) < 0.3 and abs(p[1]) < 0.5
        assert _fly(v, 40.0, go, arrived), v.core.status().position
        _fly(v, 3.0, go, watch_speed)
        p_arr = v.core.status().position
        print(f"\nposition + velocity 50 m: peak horizontal speed {peak['h']:.2f} m/s "
              f"(MPC_XY_VEL_MAX {vmax:g}), peak climb {peak['up']:.2f} m/s, settled at "
              f"{np.round(p_arr, 2)} (PX4: x = {settle_x:.2f})")
        assert peak["h"] < vmax + 0.5
        assert abs(p_arr[0] - settle_x) < 0.3 and abs(p_arr[2] + 10.0) < 0.3
        # PX4 v1.15 PositionControl.cpp: the velocity setpoint is constrained to
        # MPC_Z_VEL_MAX_UP; our reference stays within it (3.59 m/s when it did not)
        assert peak["up"] < vup + 0.5
        _set_mode(v, 4, 3)  # AUTO.LOITER (Hold)
        assert v.run(2.0, lambda: v.core.status().mode == FlightMode.AUTO_LOITER)
        v.run(3.0)
        held = []
        v.run(10.0, lambda: held.append(_truth(v)[0]) and False)
        held_a = np.array(held)
        dev = np.abs(held_a - held_a.mean(axis=0)).max(axis=0)
        print(f"Hold: truth within {dev.round(3)} m of its mean over 10 s")
        assert np.all(dev < 0.3)
    assert plant.events.count("crash") == crashes



def test_hold_after_an_attitude_climb_brakes_at_minimum_thrust(plant):  # noqa: F811
    """After MAVSDK's offboard_attitude (thrust 0.7: a climb far over MPC_Z_VEL_MAX_UP) the
    switch to Hold brakes as PX4 v1.15 does: PositionControl.cpp constrains the velocity
    setpoint to MPC_Z_VEL_MAX_UP whatever the trajectory (FlightTaskAuto, started at the
    vehicle's velocity) holds, so the velocity loop saturates at its minimum thrust
    (MPC_THR_MIN 0.12 of 51 N: g (1 - 0.12 / 0.34) = 6.3 m/s^2) until the climb is within
    the limit; ours braked along the trajectory's 3 m/s^2 before."""
    crashes = plant.events.count("crash")
    with Live(plant) as v:
        vup = v.core.params.get("MPC_Z_VEL_MAX_UP")
        v.take_off(3.0)

        def attitude(thrust: float) -> Callable[[], None]:
            def send() -> None:
                v.api.send(mavlink.MAVLink_set_attitude_target_message(
                    int(v.t * 1000) & 0xFFFFFFFF, 1, 1, 0b111, [1.0, 0.0, 0.0, 0.0],
                    0.0, 0.0, 0.0, thrust))
            return send
        _fly(v, 0.5, attitude(0.34))
        _set_mode(v, 6)
        assert _fly(v, 2.0, attitude(0.34), lambda: v.core.status().mode == FlightMode.OFFBOARD)
        _fly(v, 1.5, attitude(0.7))
        climb0 = -_truth(v)[1][2]
        (pn, pe), (vn, ve) = v.core.estimator.position[:2], v.core.estimator.velocity[:2]
        _set_mode(v, 4, 3)  # Hold, as MAVSDK's offboard.stop(): handled after the next step
        assert v.run(1.0, lambda: v.core.status().mode == FlightMode.AUTO_LOITER)
        pn, pe = pn + vn * 0.004, pe + ve * 0.004  # that control step
        reach = math.hypot(vn, ve) / (2.0 * v.core.params.get("MPC_ACC_HOR")) + 0.6
        target = v.core.commander.tp
        assert math.hypot(target[0] - (pn + vn * reach), target[1] - (pe + ve * reach)) < 0.1
        t0, thrust = v.t, []
        v.run(1.0, lambda: thrust.append(v.core.fc.commanded_thrust) and False)
        climb1 = -_truth(v)[1][2]
        brake = (climb0 - climb1) / (v.t - t0)
        peak_after = []
        v.run(3.0)
        v.run(2.0, lambda: peak_after.append(-_truth(v)[1][2]) and False)
        tmax = v.core.fc.thrust_max
        print(f"\nHold after a climb at {climb0:.1f} m/s: braked {brake:.1f} m/s^2 at "
              f"{max(thrust) / tmax:.2f} of full thrust; climb 3 s later "
              f"{max(peak_after):.2f} m/s (MPC_Z_VEL_MAX_UP {vup:g})")
        assert climb0 > vup + 5.0  # the climb was well over the limit
        assert brake > 5.0  # PX4: ~6.3 m/s^2 at minimum thrust; the trajectory's 3 before
        assert max(thrust) < 0.2 * tmax
        assert max(peak_after) < vup + 0.5
    assert plant.events.count("crash") == crashes


def test_hold_entered_faster_than_mpc_xy_vel_max_brakes_to_it_at_once(plant):  # noqa: F811
    """Hold entered at a horizontal speed over MPC_XY_VEL_MAX (after MAVSDK-style offboard
    attitude, pitched 15 deg forward): PX4 v1.15 PositionControl.cpp `_positionControl`
    constrains the velocity setpoint to MPC_XY_VEL_MAX (ControlMath::constrainXY) whatever
    the trajectory (FlightTaskAuto, started at the vehicle's velocity) holds, so the velocity
    loop brakes to the limit at once; ours kept the entry speed in its reference and braked
    along MPC_ACC_HOR. Then Hold holds. Its point is PX4's stop point (navigator_main.cpp
    preproject_stop_point, Loiter): the estimate plus, along its velocity v,
    computeBrakingDistanceFromVelocity(v, MPC_JERK_AUTO, MPC_ACC_HOR, 0.6 MPC_JERK_AUTO) =
    v^2 / (2 MPC_ACC_HOR) + 0.6 s v (lib/mathlib/math/TrajMath.hpp)."""
    crashes = plant.events.count("crash")
    with Live(plant, MPC_XY_VEL_MAX=3.0) as v:
        vmax = v.core.params.get("MPC_XY_VEL_MAX")
        v.take_off(3.0)

        def attitude(pitch_deg: float, thrust: float) -> Callable[[], None]:
            half = math.radians(pitch_deg) / 2.0

            def send() -> None:
                v.api.send(mavlink.MAVLink_set_attitude_target_message(
                    int(v.t * 1000) & 0xFFFFFFFF, 1, 1, 0b111,
                    [math.cos(half), 0.0, math.sin(half), 0.0], 0.0, 0.0, 0.0, thrust))
            return send

        def speed() -> float:
            vel = _truth(v)[1]
            return math.hypot(vel[0], vel[1])
        _fly(v, 0.5, attitude(0.0, 0.34))
        _set_mode(v, 6)
        assert _fly(v, 2.0, attitude(0.0, 0.34),
                    lambda: v.core.status().mode == FlightMode.OFFBOARD)
        assert _fly(v, 6.0, attitude(-15.0, 0.355), lambda: speed() > vmax + 3.0)
        speed0 = speed()
        (pn, pe), (vn, ve) = v.core.estimator.position[:2], v.core.estimator.velocity[:2]
        _set_mode(v, 4, 3)  # Hold, as MAVSDK's offboard.stop(): handled after the next step
        assert v.run(1.0, lambda: v.core.status().mode == FlightMode.AUTO_LOITER)
        pn, pe = pn + vn * 0.004, pe + ve * 0.004  # that control step
        reach = math.hypot(vn, ve) / (2.0 * v.core.params.get("MPC_ACC_HOR")) + 0.6
        target = v.core.commander.tp
        assert math.hypot(target[0] - (pn + vn * reach), target[1] - (pe + ve * reach)) < 0.1
        t0, ref, under = v.t, [], []

        def watch() -> bool:
            ref.append(math.hypot(v.core.fc.ref[4], v.core.fc.ref[5]))
            if not under and speed() < vmax + 0.5:
                under.append(v.t - t0)
            return False
        v.run(3.0, watch)
        v.run(6.0)
        print(f"\nHold entered at {speed0:.1f} m/s (MPC_XY_VEL_MAX {vmax:g}): reference at most "
              f"{max(ref):.2f} m/s, the vehicle within {vmax + 0.5:g} m/s after "
              f"{under[0] if under else float('nan'):.2f} s; 6 s later {speed():.2f} m/s")
        assert max(ref) <= vmax + 1e-3  # ours: the entry speed, braked at MPC_ACC_HOR
        assert under and under[0] < 1.5
        assert speed() < 0.3
        p = v.core.estimator.position
        assert math.hypot(p[0] - target[0], p[1] - target[1]) < 0.5  # held at that point
    assert plant.events.count("crash") == crashes
