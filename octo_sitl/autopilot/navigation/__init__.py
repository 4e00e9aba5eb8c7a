"""The navigation modes, one module each on the `base.NavigationMode` interface, as PX4 v1.15
keeps its navigator (src/modules/navigator: navigator_mode.h, takeoff.cpp, loiter.cpp,
land.cpp, rtl.cpp, mission.cpp); the commander arms, switches modes and fails safe."""
