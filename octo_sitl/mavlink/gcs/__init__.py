"""The fake autopilot's ground-station and API endpoints: MAVLink only, no physics, no control,
one module per microservice on a small dispatch core (as PX4's mavlink module and MAVSDK's
plugins are cut):

- `transport`: a UDP link, its peers, MAVLink 2 signing, the datagram parser, the batch
- `core`: `GcsEndpoints`, the dispatch core (handlers per message id, status cache, texts)
- `heartbeat`: HEARTBEAT, modes (SET_MODE, DO_SET_MODE), AUTOPILOT_VERSION, PROTOCOL_VERSION
- `commands`: COMMAND_LONG / COMMAND_INT dispatch and the vehicle commands
- `telemetry`: the streams and their commands (message intervals, REQUEST_MESSAGE)
- `highres_imu`: the HIGHRES_IMU stream from the core's sensor samples
- `params`: the parameter protocol
- `missions`: the mission protocol and mission commands
- `offboard`: offboard setpoints
- `manual`: MANUAL_CONTROL and RC_CHANNELS_OVERRIDE
- `ftp`: MAVLink FTP over a read-only in-memory file system
- `metadata`: COMPONENT_METADATA and the parameter metadata files it points to
- `log_transfer`: the log protocol (LOG_REQUEST_LIST / LOG_REQUEST_DATA), the ULog files

Two UDP links, as PX4 SITL has them (`px4-rc.mavlink`):

- GCS link ("normal" stream profile): binds 127.0.0.1:18570, sends to 127.0.0.1:14550
  (QGroundControl, MAVProxy).
- API link ("onboard" profile): binds 127.0.0.1:14580, sends to 127.0.0.1:14540 (MAVSDK,
  MAVROS, the companion).

We are system 1, component 1, autopilot MAV_AUTOPILOT_PX4, type octorotor.
"""

from octo_sitl.mavlink.gcs.endpoints import GcsEndpoints
from octo_sitl.mavlink.gcs.ids import (
    API_LOCAL_PORT,
    API_PORT,
    CAPABILITIES,
    FLIGHT_SW_VERSION,
    GCS_LOCAL_PORT,
    GCS_PORT,
)
from octo_sitl.mavlink.gcs.telemetry import NORMAL_RATES, ONBOARD_RATES
from octo_sitl.mavlink.gcs.transport import EndpointStats, signing_key_from_text

__all__ = [
    "API_LOCAL_PORT", "API_PORT", "CAPABILITIES", "FLIGHT_SW_VERSION", "GCS_LOCAL_PORT",
    "GCS_PORT", "NORMAL_RATES", "ONBOARD_RATES", "EndpointStats", "GcsEndpoints",
    "signing_key_from_text",
]
