"""The localisation pipeline behind ``latitude-edge serve`` (the daemon's ``Localiser``).

``[localiser] factory = "latitude_edge.pipeline:build_localiser"`` in the daemon config;
``[localiser.options]`` is validated by :mod:`.options`.

- :mod:`.options`: the options table and its validation.
- :mod:`.map_view`: tiles around a camera (footprint + margin, memory budget) and renderers.
- :mod:`.global_fix`: prior pose -> TDLF refinement -> keyframe -> polished pose + covariance.
- :mod:`.keyframes`: interruptible keyframe rendering and the keyframe-renewal worker thread.
- :mod:`.render_process`: the child process that renders keyframe rays (no interpreter lock shared with tracking).
- :mod:`.autopilot`: ATTITUDE / LOCAL_POSITION_NED hand-over to the motion model.
- :mod:`.localiser`: :class:`PipelineLocaliser` (acquire, track, relocalise).
- :mod:`.factory`: :func:`build_localiser`.
"""

from .factory import build_localiser
from .localiser import PipelineLocaliser, PriorSource
from .options import PipelineOptions, parse_options

__all__ = ["build_localiser", "PipelineLocaliser", "PriorSource", "PipelineOptions", "parse_options"]
