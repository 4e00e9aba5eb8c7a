"""The estimator's health as PX4 v1.15's EKF2 reports it in estimator_status (streamed as
ESTIMATOR_STATUS by src/modules/mavlink/streams/ESTIMATOR_STATUS.hpp): the solution flags
(EKF2 ekf_helper.cpp get_ekf_soln_status) and the innovation test ratios
(get_innovation_test_status), from `Estimator`'s state.

Flags (MAVLink ESTIMATOR_STATUS_FLAGS):
  ATTITUDE the attitude is aligned; VELOCITY_HORIZ and POS_HORIZ_REL a local horizontal
  position is valid (`Estimator.position_valid`); VELOCITY_VERT the height is valid;
  POS_HORIZ_ABS and a geodetic origin (GPS home or SET_GPS_GLOBAL_ORIGIN); POS_VERT_ABS a
  height source is fused (barometer readings, vision z, the range height); POS_VERT_AGL the
  terrain estimate is valid (a downward range within 1 s; without a range finder EKF2 v1.15
  keeps its terrain state valid: measured on the ground with GPS, flags 895); CONST_POS_MODE
  no horizontal aiding (EKF2's fake position); PRED_POS_HORIZ_REL horizontal aiding is active
  (GPS, vision or flow fused within 0.5 s, or flow aiding); PRED_POS_HORIZ_ABS GPS is fused;
  GPS_GLITCH a GPS test ratio above 1; ACCEL_ERROR never (no clipping is modelled).

Test ratios: |innovation| / (gate x sigma), EKF2's sqrt(innov^2 / (gate^2 innov_var)) with the
measurement's sigma for the innovation's (the filter is not a Kalman filter: EKF2 adds the
state's variance, so these read higher than PX4's for the same innovation); NaN where the source
is not fused (as EKF2: vel and pos NaN without GPS, vision or flow, hagl without a range
height). PX4 v1.15 defaults: EKF2_GPS_P_GATE 5 / EKF2_GPS_P_NOISE 0.5 m, EKF2_GPS_V_GATE 5 /
EKF2_GPS_V_NOISE 0.3 m/s, EKF2_EVP_GATE 5 / EKF2_EVP_NOISE 0.1 m, EKF2_OF_GATE 3 (the flow's
noise, EKF2_OF_N_MIN..N_MAX by quality, times the range), EKF2_BARO_GATE 5 / EKF2_BARO_NOISE
3.5 m, EKF2_MAG_GATE 3 / EKF2_HEAD_NOISE 0.3 rad, EKF2_RNG_GATE 5 / EKF2_RNG_NOISE 0.1 m;
tas_ratio 0 (no airspeed; PX4 sends 0). The accuracies (m, 1 sigma) are a model, not a
covariance: the horizontal source's sigma (GPS: the fix's eph; vision 0.01 m; flow 0.1 m)
plus 0.1 m/s of dead reckoning since its last fusion; vertical: vision 0.01, range 0.05,
barometer 0.03 m (PX4 reported 0.025 m on the ground with GPS).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from octo_sitl.autopilot.ins import X_BARO_INN, X_MAG_INN

# MAVLink ESTIMATOR_STATUS_FLAGS
ATTITUDE, VELOCITY_HORIZ, VELOCITY_VERT, POS_HORIZ_REL = 1, 2, 4, 8
POS_HORIZ_ABS, POS_VERT_ABS, POS_VERT_AGL, CONST_POS_MODE = 16, 32, 64, 128
PRED_POS_HORIZ_REL, PRED_POS_HORIZ_ABS, GPS_GLITCH, ACCEL_ERROR = 256, 512, 1024, 2048

GPS_P_GATE, GPS_P_NOISE, GPS_V_GATE, GPS_V_NOISE = 5.0, 0.5, 5.0, 0.3
EVP_GATE, EVP_NOISE, OF_GATE = 5.0, 0.1, 3.0
BARO_GATE, BARO_NOISE, MAG_GATE, HEAD_NOISE = 5.0, 3.5, 3.0, 0.3
RNG_GATE, RNG_NOISE = 5.0, 0.1
RECENT_US = 500_000  # a source fused within this long is active
DEAD_RECKONING_M_S = 0.1  # m/s, the accuracy's growth without horizontal aiding


@dataclass(frozen=True)
class EstimatorStatus:
    """What ESTIMATOR_STATUS carries (ratios dimensionless, accuracies m)."""

    time_usec: int
    flags: int
    vel_ratio: float
    pos_horiz_ratio: float
    pos_vert_ratio: float
    mag_ratio: float
    hagl_ratio: float
    tas_ratio: float
    pos_horiz_accuracy: float
    pos_vert_accuracy: float


def _recent(t: int, last: int | None) -> bool:
    return last is not None and t - last <= RECENT_US


def estimator_status(est) -> EstimatorStatus:
    """The status of `est` (an `estimator.Estimator`) now."""
    t = est.time_usec
    x = est.x
    flow = est.flow
    gps = est.gps_fused and not est.origin_set and _recent(t, est.last_good_gps_usec)
    ev = est.ev_started and est.vision_recent
    of = flow.active and _recent(t, flow.last_fuse_usec)
    vision_z = est.aiding.hgt_ref == 3 and ev
    rng_z = bool(flow.rng_height) and _recent(t, flow.last_range_usec)
    baro_z = not vision_z and not rng_z and est.height_valid and \
        _recent(t, est.last_baro_usec)
    horizontal = gps or ev or of
    valid = est.position_valid
    has_range = flow.last_range_usec is not None

    vel = pos = math.nan
    glitch = False
    if gps:
        vel = est.gps_vel_innovation / (GPS_V_GATE * GPS_V_NOISE)
        pos = est.gps_innovation / (GPS_P_GATE * GPS_P_NOISE)
        glitch = vel > 1.0 or pos > 1.0
    if ev and est.aiding.ev_ctrl & 1:
        r = est.ev_innovation / (EVP_GATE * EVP_NOISE)
        pos = r if math.isnan(pos) else max(pos, r)
    if of and not gps and not ev and flow.innovation_noise > 0.0:
        vel = flow.innovation / (OF_GATE * flow.innovation_noise)
    hgt = []
    if baro_z:
        hgt.append(abs(float(x[X_BARO_INN])) / (BARO_GATE * BARO_NOISE))
    if vision_z or rng_z:
        inn = flow.rng_innovation if rng_z else math.nan
        if inn == inn:
            hgt.append(abs(inn) / (RNG_GATE * RNG_NOISE))
        elif vision_z:
            hgt.append(0.0)
    vert = sum(hgt) / len(hgt) if hgt else math.nan
    mag = abs(float(x[X_MAG_INN])) / (MAG_GATE * HEAD_NOISE) \
        if est.aiding.mag_type != 5 and est.last_mag_usec is not None else 0.0
    hagl = abs(flow.rng_innovation) / (RNG_GATE * RNG_NOISE) if rng_z else math.nan

    if gps and est.last_gps is not None:
        h_acc = float(est.last_gps.eph)
        last_h = est.last_good_gps_usec
    elif ev:
        h_acc, last_h = 0.01, est.last_ev_usec
    else:
        h_acc, last_h = 0.1, flow.last_fuse_usec
    if last_h is not None:
        h_acc += DEAD_RECKONING_M_S * max(0.0, (t - last_h) * 1e-6)
    v_acc = 0.01 if vision_z else 0.05 if rng_z else 0.03

    flags = 0
    if est.aligned:
        flags |= ATTITUDE
    if valid:
        flags |= VELOCITY_HORIZ | POS_HORIZ_REL
        if est.projection is not None:
            flags |= POS_HORIZ_ABS
    if est.height_valid or vision_z or rng_z:
        flags |= VELOCITY_VERT
    if baro_z or vision_z or rng_z:
        flags |= POS_VERT_ABS
    if (flow.terrain_valid(t) if has_range else est.height_valid):
        flags |= POS_VERT_AGL
    if not horizontal:
        flags |= CONST_POS_MODE
    else:
        flags |= PRED_POS_HORIZ_REL
    if gps:
        flags |= PRED_POS_HORIZ_ABS
    if glitch:
        flags |= GPS_GLITCH
    return EstimatorStatus(int(t), flags, vel, pos, vert, mag, hagl, 0.0, h_acc, v_acc)
