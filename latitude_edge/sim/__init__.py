"""The synthetic world, in the metric DRB map frame (x down, y right = east, z back = south).

Import from the modules (this package imports nothing itself, so that a light module such as
the flight simulator does not pull in the renderer):

- :mod:`.city`: ``City.generate(seed, preset)``, the procedural city (buildings, trees, props);
- :mod:`.lighting`: ``Lighting`` (sun, exposure, white balance, shadows) and ``Lighting.sample``;
- :mod:`.city_renderer`: ``render_rgbd``, ``render_rays``, ``render_top_view``, ``look_at``,
  ``save_preview``; built on :mod:`.city_raycast` (grid ray caster) and :mod:`.city_textures`.
"""
