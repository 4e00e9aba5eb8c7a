"""The commander's parameters (commander_params.TABLE) default to PX4 v1.15.4's: a stand-in
behaves like PX4, so with the same airframe ours and real PX4 fly the same.

Each value below is the one real PX4 v1.15.4 SITL answered (PARAM_REQUEST_READ) when started
with the project's airframe (`octo-sitl px4`, PX4_SYS_AUTOSTART 22800), with the PX4 source
that sets it: the parameter's definition (src/.../*_params.c, the default), or a start script
that overrides it for this vehicle class (ROMFS/px4fmu_common/init.d/rc.mc_defaults, sourced by
every multicopter airframe; init.d-posix/rcS for SITL), or the airframe file we generate
(octo_sitl/px4/airframe_files.py, from the airframe YAML). No test here starts PX4: the values
were read from the binary by `python tools/px4_defaults.py`, which reads them again."""

from __future__ import annotations

import re

import pytest

from octo_sitl.autopilot.commander_params import TABLE
from octo_sitl.autopilot.interface import ParamStore
from octo_sitl.control.airframe_tables import load_airframe
from octo_sitl.px4.airframe_files import sitl_airframe

CMD = "src/modules/commander/commander_params.c"
NAV = "src/modules/navigator/navigator_params.c"
MIS = "src/modules/navigator/mission_params.c"
RTL = "src/modules/navigator/rtl_params.c"
GEOFENCE = "src/modules/navigator/geofence_params.c"
LIMITS = "src/modules/mc_pos_control/multicopter_position_control_limits_params.c"
AUTO = "src/modules/mc_pos_control/multicopter_autonomous_params.c"
POSMODE = "src/modules/mc_pos_control/multicopter_position_mode_params.c"
STAB = "src/modules/mc_pos_control/multicopter_stabilized_mode_params.c"
TKO_LAND = "src/modules/mc_pos_control/multicopter_takeoff_land_params.c"
FOLLOW = "src/modules/flight_mode_manager/tasks/AutoFollowTarget/follow_target_params.c"
ORBIT = "src/modules/flight_mode_manager/tasks/Orbit/flight_task_orbit_params.c"
FD = "src/modules/commander/failure_detector/failure_detector_params.c"
MC_DEFAULTS = "ROMFS/px4fmu_common/init.d/rc.mc_defaults (overrides the default)"
SITL_RCS = "ROMFS/px4fmu_common/init.d-posix/rcS (SITL overrides the default 0)"
AIRFRAME = "our generated airframe file (octo_sitl/px4/tuning.py; PX4's default 4)"

# name: (PX4 v1.15.4 SITL's value on our airframe, where PX4 sets it)
PX4_V1_15_4: dict[str, tuple[float, str]] = {
    "MIS_TAKEOFF_ALT": (2.5, MIS),
    "MPC_TKO_SPEED": (1.5, TKO_LAND),
    "COM_SPOOLUP_TIME": (1.0, CMD),
    "MPC_TKO_RAMP_T": (3.0, TKO_LAND),
    "MPC_Z_VEL_P_ACC": (12.1, AIRFRAME),
    "MPC_XY_VEL_P_ACC": (2.52, AIRFRAME),
    "MPC_XY_P": (0.835, AIRFRAME),
    "MPC_Z_P": (1.5, AIRFRAME),
    "MPC_THR_MIN": (0.12, LIMITS),
    "MPC_THR_MAX": (1.0, LIMITS),
    "MPC_TILTMAX_AIR": (45.0, LIMITS),
    "SYS_FAILURE_EN": (1, SITL_RCS),
    "COM_OF_LOSS_T": (1.0, CMD),
    "COM_OBL_RC_ACT": (0, CMD),  # Position mode; without manual control: Hold
    "COM_DISARM_LAND": (2.0, CMD),
    "COM_DISARM_PRFLT": (10.0, CMD),
    "MIS_DIST_1WP": (900.0, MIS),
    "MIS_TKO_LAND_REQ": (0, MIS),
    "COM_RC_LOSS_T": (0.5, CMD),
    "NAV_RCL_ACT": (2, CMD),
    "COM_FAIL_ACT_T": (5.0, CMD),
    "COM_RCL_EXCEPT": (0, CMD),
    "MPC_VEL_MANUAL": (10.0, POSMODE),
    "MPC_MAN_Y_MAX": (150.0, STAB),
    "MPC_MAN_TILT_MAX": (35.0, STAB),
    "GF_ACTION": (2, GEOFENCE),
    "NAV_ACC_RAD": (2.0, MC_DEFAULTS),  # navigator_params.c: 10
    "NAV_MC_ALT_RAD": (0.8, NAV),
    "MPC_XY_VEL_MAX": (12.0, LIMITS),
    "MPC_XY_CRUISE": (5.0, AUTO),
    "MPC_Z_VEL_MAX_UP": (3.0, LIMITS),
    "MPC_Z_VEL_MAX_DN": (1.5, LIMITS),
    "MPC_ACC_HOR": (3.0, AUTO),
    "MPC_ACC_UP_MAX": (4.0, AUTO),
    "MPC_ACC_DOWN_MAX": (3.0, AUTO),
    "MPC_JERK_AUTO": (4.0, AUTO),
    "MC_ORBIT_RAD_MAX": (1000.0, ORBIT),
    "FLW_TGT_HT": (8.0, FOLLOW),
    "FLW_TGT_DST": (8.0, FOLLOW),
    "FLW_TGT_FA": (180.0, FOLLOW),
    "FLW_TGT_ALT_M": (0, FOLLOW),
    "FLW_TGT_MAX_VEL": (5.0, FOLLOW),
    "FLW_TGT_RS": (0.1, FOLLOW),
    "MPC_YAWRAUTO_MAX": (45.0, AUTO),
    "MPC_LAND_SPEED": (0.7, TKO_LAND),
    "MPC_LAND_ALT2": (5.0, TKO_LAND),
    "RTL_RETURN_ALT": (30.0, MC_DEFAULTS),  # rtl_params.c: 60
    "RTL_DESCEND_ALT": (10.0, MC_DEFAULTS),  # rtl_params.c: 30
    "RTL_MIN_DIST": (10.0, RTL),
    "RTL_CONE_ANG": (45, RTL),
    "FD_FAIL_R": (60, FD),
    "FD_FAIL_P": (60, FD),
    "FD_FAIL_R_TTRI": (0.3, FD),
    "FD_FAIL_P_TTRI": (0.3, FD),
    "COM_LKDOWN_TKO": (3.0, CMD),
    "CBRK_FLIGHTTERM": (121212, "src/lib/circuit_breaker/circuit_breaker_params.c"),
}
# Ours only (PX4 v1.15.4 answers no PARAM_VALUE for them): what they stand for in PX4.
OURS_ONLY = {"MAN_DEADZONE": "PX4 v1.15 has fixed stick dead zones (MPC_HOLD_DZ for hold)"}


def test_every_row_is_px4s_default_or_ours_only():
    """Each TABLE row is classified (a new row must say where PX4 sets it) and its default is
    PX4 v1.15.4's value on our airframe."""
    names = [row[0] for row in TABLE]
    assert len(set(names)) == len(names)
    unclassified = set(names) - set(PX4_V1_15_4) - set(OURS_ONLY)
    assert not unclassified, f"say where PX4 v1.15 sets {sorted(unclassified)}"
    assert not set(PX4_V1_15_4) - set(names) and not set(OURS_ONLY) & set(PX4_V1_15_4)
    wrong = {row[0]: (row[1], PX4_V1_15_4[row[0]][0]) for row in TABLE
             if row[0] in PX4_V1_15_4 and row[1] != pytest.approx(PX4_V1_15_4[row[0]][0])}
    assert not wrong, f"(ours, PX4 v1.15.4): {wrong}"


def test_the_defaults_lie_in_their_bounds_and_the_store_takes_them():
    store = ParamStore()
    for name, default, kind, lo, hi, _, text in TABLE:
        assert lo <= default <= hi, name
        store.define(name, default, kind=kind, minimum=lo, maximum=hi, description=text)
        assert store.get(name) == pytest.approx(default)


def test_the_generated_airframe_and_ours_agree_on_what_both_set():
    """A value both the generated PX4 airframe file and TABLE give (MPC_Z_VEL_P_ACC) is the
    airframe's: with the same airframe both autopilots fly the same."""
    generated = dict(re.findall(r"^param set-default (\w+) (\S+)$",
                                sitl_airframe(load_airframe()), re.M))
    shared = {row[0]: row[1] for row in TABLE if row[0] in generated}
    assert "MPC_Z_VEL_P_ACC" in shared
    for name, ours in shared.items():
        assert ours == pytest.approx(float(generated[name]), rel=1e-3), name
