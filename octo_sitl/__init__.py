"""octo-sitl: software-in-the-loop simulation of the paper's octorotor mini-UAV and its
fuzzy gain-scheduled PIV flight controller, with a bridge to PX4 SITL."""

__version__ = "0.1.0"
