# room: an 8 m x 8 m x 3 m motion-capture hall, no GPS. The vehicle starts in its centre
# (the origin); four 0.2 m walls close it and the ceiling is 3 m above the floor.
# Coordinates: local NED (x north, y east, z down), m, origin on the floor at the start point.
# Schema: docs/worlds.md.
name: room
description: 8 x 8 x 3 m motion-capture room, no GPS
positioning: [mocap]
floor: {height_m: 0.0}
ceiling: {height_m: 3.0}
walls:
  - {name: north, centre_m: [4.1, 0.0, -1.5], size_m: [0.2, 8.4, 3.0]}
  - {name: south, centre_m: [-4.1, 0.0, -1.5], size_m: [0.2, 8.4, 3.0]}
  - {name: east, centre_m: [0.0, 4.1, -1.5], size_m: [8.4, 0.2, 3.0]}
  - {name: west, centre_m: [0.0, -4.1, -1.5], size_m: [8.4, 0.2, 3.0]}
