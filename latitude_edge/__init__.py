"""latitude-edge: GPS-free global localisation of a drone in a city-scale Mega-NeRF.

Frames and units used throughout (see ``docs/design.md`` of the project notes):

- Map frame: upstream Mega-NeRF "DRB" world (x down, y right, z back), metres.
- Camera axes in a c2w matrix: x right, y up, z back (the camera looks along -z).
- Time: microseconds. Twists: 6-vectors ``(v, w)`` = (translation, rotation), T = exp(xi) T0.
"""

__version__ = "0.1.0"
