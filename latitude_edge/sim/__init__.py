"""The synthetic world: a procedural city, its lighting and its RGB-D renderer.

Everything is in the metric DRB map frame (x down, y right = east, z back = south), metres.
"""

from .city import Box, Building, City, Tree
from .city_renderer import look_at, render_rays, render_rgbd, render_top_view, save_preview
from .lighting import Lighting

__all__ = ["Box", "Building", "City", "Tree", "Lighting", "look_at", "render_rays", "render_rgbd", "render_top_view", "save_preview"]
