"""Photometric pose refinement against a Mega-NeRF map (LATITUDE's optimiser and baselines).

Entry point :func:`refine_pose` (metric DRB c2w in, :class:`RefineResult` out) steered by a
:class:`RefineConfig` (presets ``paper`` / ``edge`` /
``thorough`` / ``polished`` / ``robust`` / ``searched`` via :func:`preset`; ablation methods via
:func:`method_config`). Twists are ``(v, w)``; the pose update is ``T = exp(xi) T0``.
"""

from .baselines import METHODS, method_config
from .config import PRESETS, RefineConfig, preset
from .metrics import pose_errors
from .optimiser import refine_pose
from .result import STOP_LOSS_PLATEAU, STOP_MAX_STEPS, STOP_POSE_CONVERGED, RefineHistory, RefineResult

__all__ = [
    "METHODS", "method_config", "PRESETS", "RefineConfig", "preset", "pose_errors", "refine_pose",
    "STOP_LOSS_PLATEAU", "STOP_MAX_STEPS", "STOP_POSE_CONVERGED", "RefineHistory", "RefineResult",
]
