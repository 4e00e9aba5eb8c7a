"""The public entry point of the GCS/API endpoints (kept for existing imports): the
implementation is the `octo_sitl.mavlink.gcs` package, one module per microservice."""

from octo_sitl.mavlink.gcs import (
    API_LOCAL_PORT,
    API_PORT,
    CAPABILITIES,
    FLIGHT_SW_VERSION,
    GCS_LOCAL_PORT,
    GCS_PORT,
    NORMAL_RATES,
    ONBOARD_RATES,
    EndpointStats,
    GcsEndpoints,
    signing_key_from_text,
)
from octo_sitl.mavlink.gcs.ids import (  # noqa: F401 - message ids, for callers and tests
    ATTITUDE,
    ATTITUDE_QUATERNION,
    GLOBAL_POSITION_INT,
    HEARTBEAT,
    LOCAL_POSITION_NED,
)

__all__ = [
    "API_LOCAL_PORT", "API_PORT", "CAPABILITIES", "FLIGHT_SW_VERSION", "GCS_LOCAL_PORT",
    "GCS_PORT", "NORMAL_RATES", "ONBOARD_RATES", "EndpointStats", "GcsEndpoints",
    "signing_key_from_text",
]
