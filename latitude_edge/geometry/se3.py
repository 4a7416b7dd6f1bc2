"""SE(3) exponential/logarithm and pose helpers.

Twist order: ``xi = (v, w)`` with shape ``(..., 6)``: ``v`` the translational part (the units of
the translation, e.g. metres), ``w`` the rotation vector (radians), as pypose's ``se3``.
``exp(xi) = [[R, J v], [0, 1]]`` with ``R = exp_so3(w)`` and ``J`` the SO(3) left Jacobian.

Poses are 3x4 ``[R | t]`` or 4x4 homogeneous matrices; :func:`left_update` applies the paper's
tangent-plane update ``T = exp(xi) @ T0`` (perturbation expressed in the world frame).
"""

from __future__ import annotations

import torch

from .so3 import so3_exp, so3_left_jacobian, so3_left_jacobian_inv, so3_log, vee


def to_homogeneous(t: torch.Tensor) -> torch.Tensor:
    """(..., 3, 4) or (..., 4, 4) pose -> (..., 4, 4)."""
    if t.shape[-2:] == (4, 4):
        return t
    if t.shape[-2:] != (3, 4):
        raise ValueError(f"expected a (..., 3, 4) or (..., 4, 4) pose, got shape {tuple(t.shape)}")
    bottom = torch.zeros(*t.shape[:-2], 1, 4, dtype=t.dtype, device=t.device)
    bottom[..., 0, 3] = 1
    return torch.cat([t, bottom], -2)


def se3_exp(xi: torch.Tensor) -> torch.Tensor:
    """Twist (..., 6) ordered (v, w) -> 4x4 pose (..., 4, 4)."""
    v, w = xi[..., :3], xi[..., 3:]
    r = so3_exp(w)
    t = (so3_left_jacobian(w) @ v[..., None])[..., 0]
    return to_homogeneous(torch.cat([r, t[..., None]], -1))


def se3_log(t: torch.Tensor) -> torch.Tensor:
    """Pose (..., 3|4, 4) -> twist (..., 6) ordered (v, w)."""
    r, p = t[..., :3, :3], t[..., :3, 3]
    w = so3_log(r)
    v = (so3_left_jacobian_inv(w) @ p[..., None])[..., 0]
    return torch.cat([v, w], -1)


def left_update(xi: torch.Tensor, t0: torch.Tensor) -> torch.Tensor:
    """Tangent-plane update ``exp(xi) @ T0``; keeps the shape (3x4 or 4x4) of ``t0``."""
    out = se3_exp(xi) @ to_homogeneous(t0)
    return out[..., : t0.shape[-2], :]


def invert_pose(t: torch.Tensor) -> torch.Tensor:
    """Inverse of a rigid pose; keeps the shape (3x4 or 4x4)."""
    r, p = t[..., :3, :3], t[..., :3, 3:]
    rt = r.transpose(-1, -2)
    out = torch.cat([rt, -rt @ p], -1)
    return to_homogeneous(out)[..., : t.shape[-2], :]


def geodesic_angle(r_a: torch.Tensor, r_b: torch.Tensor) -> torch.Tensor:
    """Geodesic rotation distance between (..., 3, 3) rotations, radians in [0, pi].

    ``atan2(sin, cos)`` of the relative rotation, accurate at small angles in float32 too (an
    ``acos`` of the trace cannot resolve angles below about 3e-4 rad there); the gradient is
    zero, not NaN, for equal rotations.
    """
    rel = r_a.transpose(-1, -2) @ r_b
    cos = (rel[..., 0, 0] + rel[..., 1, 1] + rel[..., 2, 2] - 1) / 2
    s2 = (vee(rel - rel.transpose(-1, -2)) ** 2).sum(-1) / 4
    nonzero = s2 > 0
    sin = torch.where(nonzero, torch.sqrt(torch.where(nonzero, s2, torch.ones_like(s2))), torch.zeros_like(s2))
    return torch.atan2(sin, cos)
