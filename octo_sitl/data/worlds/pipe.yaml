# pipe: a 1.5 m diameter, 30 m long pipe along north, open at both ends; optical flow and
# range finders, no GPS. Its axis is 0.5 m above the floor, which is the flat bed inside the
# pipe (a 1.1 m wide chord 0.25 m above the pipe's lowest line), so the vehicle can stand and
# take off inside it: it starts 1 m inside the south end (the pipe spans x = -1 .. 29 m).
# Coordinates: local NED (x north, y east, z down), m. Schema: docs/worlds.md.
name: pipe
description: 1.5 m diameter, 30 m long pipe, optical flow + range finders, no GPS
positioning: [flow, range]
floor: {height_m: 0.0}
pipes:
  - name: main
    centre_m: [14.0, 0.0, -0.5]
    axis: [1.0, 0.0, 0.0]
    radius_m: 0.75
    length_m: 30.0
    wall_thickness_m: 0.01
