# outdoor: the default world (what octo-sitl flew before worlds existed): open sky, GPS, the
# flat ground z = 0 and nothing else. Schema: docs/worlds.md.
name: outdoor
description: open field, GPS, floor only
positioning: [gps]
floor: {height_m: 0.0}
