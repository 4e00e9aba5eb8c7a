"""PX4 integration: airframe file generator and the `octo-sitl px4` launcher."""
