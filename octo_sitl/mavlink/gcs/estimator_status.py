"""ESTIMATOR_STATUS (230), as PX4 v1.15.4 streams it (src/modules/mavlink/streams/
ESTIMATOR_STATUS.hpp: estimator_status's test ratios, accuracies and solution_status_flags):
1 Hz by default on an onboard (API) link (measured on real PX4 v1.15.4,
mavlink_tests/test_estimator_status.py) and 0.5 Hz on a normal (GCS) link (mavlink_main.cpp
`configure_streams_to_default`, MAVLINK_MODE_NORMAL); SET_MESSAGE_INTERVAL and
REQUEST_MESSAGE as for every stream. The fields are `autopilot.estimator_status`'s: the flags
from the estimator's state, the ratios from its innovations (NaN where a source is not
fused, as PX4), time_usec the estimate's sim time."""

from __future__ import annotations

from octo_sitl.autopilot.estimator_status import estimator_status
from octo_sitl.autopilot.interface import VehicleStatus
from octo_sitl.mavlink.gcs.core import Dispatch, f32
from octo_sitl.mavlink.gcs.ids import mavlink
from octo_sitl.mavlink.gcs.telemetry import Telemetry

ESTIMATOR_STATUS = mavlink.MAVLINK_MSG_ID_ESTIMATOR_STATUS
RATES = {"api": 1.0, "gcs": 0.5}  # Hz, PX4 v1.15.4 (onboard measured / normal in its source)


class EstimatorStatusStream:
    """Adds the ESTIMATOR_STATUS stream to the telemetry."""

    def __init__(self, ep: Dispatch, telemetry: Telemetry) -> None:
        self.ep = ep
        telemetry.add_stream(ESTIMATOR_STATUS, self.message, RATES, needs_status=False)

    def message(self, s: VehicleStatus | None = None) -> mavlink.MAVLink_message | None:
        """The estimator's status now (None without an estimator or before its first
        sample)."""
        est = getattr(self.ep.core, "estimator", None)
        if est is None or not getattr(est, "samples", 0):
            return None
        st = estimator_status(est)
        return mavlink.MAVLink_estimator_status_message(
            st.time_usec, st.flags, f32(st.vel_ratio), f32(st.pos_horiz_ratio),
            f32(st.pos_vert_ratio), f32(st.mag_ratio), f32(st.hagl_ratio), f32(st.tas_ratio),
            f32(st.pos_horiz_accuracy), f32(st.pos_vert_accuracy))
