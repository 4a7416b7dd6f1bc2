"""The methods compared in the paper's ablation, as configurations of one refinement loop.

- ``latitude``: tangent-plane twist + TDLF (paper eq. 9-10, alpha0 = 40 % of L).
- ``manifold``: tangent-plane twist at full bandwidth ("manifold optimisation without TDLF").
- ``inerf``: the iNeRF baseline as upstream ``--inerf`` runs it: the raw 3x4 c2w entries
  optimised directly (rotation unconstrained, projected onto SO(3) at the end), full bandwidth.
- ``upstream``: tangent-plane twist + the released code's cosine window (+0.7 offset).
- ``barf``: tangent-plane twist + BARF's window (the TDLF with alpha0 = 0).

Budget, sampling, appearance and stopping come from the base configuration (a preset).
"""

from __future__ import annotations

from .config import RefineConfig

#: method name -> (parametrisation, band schedule kind)
METHODS: dict[str, tuple[str, str]] = {
    "latitude": ("tangent", "tdlf"),
    "manifold": ("tangent", "full"),
    "inerf": ("matrix", "full"),
    "upstream": ("tangent", "upstream"),
    "barf": ("tangent", "barf"),
}


def method_config(method: str, base: RefineConfig) -> RefineConfig:
    """``base`` switched to ``method`` (a key of :data:`METHODS`); alpha0 reset to the schedule default."""
    if method not in METHODS:
        raise ValueError(f"refine method: expected one of {sorted(METHODS)}, got {method!r}")
    parametrisation, schedule = METHODS[method]
    alpha0 = base.alpha0 if schedule == base.schedule else None
    return base.replace(parametrisation=parametrisation, schedule=schedule, alpha0=alpha0)
