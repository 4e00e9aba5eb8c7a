"""The public entry point of the GCS/API endpoints (kept for existing imports): the
implementation is the `octo_sitl.mavlink.gcs` package, one module per microservice."""

from octo_sitl.mavlink.gcs import *  # noqa: F403 - the package's public names
from octo_sitl.mavlink.gcs import __all__  # noqa: F401
from octo_sitl.mavlink.gcs.ids import (  # noqa: F401 - message ids, for callers and tests
    ATTITUDE,
    ATTITUDE_QUATERNION,
    GLOBAL_POSITION_INT,
    HEARTBEAT,
    LOCAL_POSITION_NED,
)
