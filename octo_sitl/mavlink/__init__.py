"""MAVLink protocol code (pymavlink-based endpoints); `simulator_link`: PX4's simulator
interface used by `octo-sitl plant`."""
