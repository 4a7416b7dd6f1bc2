"""The demo mission as the replay scripts see it (`replay.py`, `relock.py`): the committed demo config, its
tracker settings for an offline run, the camera's true poses, the map's keyframe source and the
simulated autopilot. Frames: metric DRB c2w (3, 4); ticks of the 15 Hz camera (FRAME_US apart)."""
import dataclasses, tomllib, sys
from pathlib import Path
import numpy as np
ROOT = Path(__file__).resolve().parents[4]
sys.path.insert(0, str(ROOT))
from latitude_edge.config import load_config
from latitude_edge.sim.mission import mission
from latitude_edge.sim.vehicle import fly
from latitude_edge.sim.camera_publisher import camera_c2w
from latitude_edge.maps.tile_pack import TileStore
from latitude_edge.pipeline.map_view import MapView
from latitude_edge.pipeline.options import parse_options
from latitude_edge.tracking import render_keyframe, Tracker
from latitude_edge.benchmark.autopilot_feed import TrackAutopilot, AutopilotNoise

FRAME_US = 66_667
ASSETS = ROOT / "latitude_edge" / "assets" / "demo"


class DemoScene:
    """The demo config (``patches`` keyframe patches, ``tracker`` overrides of its tracker table, renewals
    off line) over the demo mission's flight."""

    def __init__(self, patches: int = 28, tracker: dict | None = None) -> None:
        self.cfg = load_config(ASSETS / "latitude-edge.toml")
        self.options = parse_options(tomllib.loads((ASSETS / "latitude-edge.toml").read_text())["localiser"]["options"], ASSETS.resolve())
        po = self.options
        self.tracker_config = dataclasses.replace(po.tracker, renew_inline=False,
                                                  keyframe=dataclasses.replace(po.tracker.keyframe, patches=patches), **(tracker or {}))
        self.camera = self.cfg.camera.to_camera()
        self._geo = self.cfg.geo_reference.to_geo_reference()
        self._trajectory = fly(mission("demo"))
        r = po.refine
        self.view = MapView(TileStore(po.map_dir, po.tile_cache_bytes), po.max_footprint_m,
                            po.keyframe_samples or (r.coarse_samples, r.fine_samples))

    def c2w(self, tick: int) -> np.ndarray:
        """The camera's true pose at camera tick ``tick``."""
        s = self._trajectory.state(tick * FRAME_US)
        return camera_c2w(s.position_ned_m, s.r_ned_body, self.cfg.mount, self._geo)

    def source(self, appearance):
        """The tracker's keyframe source: the map's cells near the pose, rendered with ``appearance``."""
        tc = self.tracker_config

        def render(camera, pose, guide):
            _, renderer = self.view.renderers(self.view.tiles_near(camera, pose, tc.renew_translation_m))
            return render_keyframe(renderer, camera, pose, guide, appearance, tc.keyframe)
        return render

    def autopilot(self, noise: AutopilotNoise = AutopilotNoise()) -> TrackAutopilot:
        """The simulated autopilot (``noise``: the demo emulator's errors by default)."""
        return TrackAutopilot(np.asarray(self.cfg.geo_reference.r_ned_drb), np.asarray(self.cfg.mount.r_body_camera), noise)

    def tracker(self, appearance) -> Tracker:
        """A tracker on this scene's settings, its motion model fed by :meth:`autopilot` streams."""
        return Tracker(self.camera, self.source(appearance), self.tracker_config, self.autopilot().motion_model())
