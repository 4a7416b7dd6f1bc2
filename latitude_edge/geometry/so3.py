"""SO(3) exponential and logarithm maps.

A rotation vector ``w`` (shape ``(..., 3)``, radians) is the axis times the angle; ``hat(w)`` is
its skew-symmetric matrix so that ``hat(w) @ p == cross(w, p)``. Below a dtype-dependent angle
the coefficient functions use Taylor series, so that values and gradients stay finite at zero
and float32 keeps full precision (``1 - cos`` and ``t - sin t`` lose every digit in float32 at
small angles).
"""

from __future__ import annotations

import torch


def _series_limit(dtype: torch.dtype) -> float:
    """Angle (radians) below which the Taylor series are used: their truncation error stays
    below the dtype's epsilon, and the closed forms' cancellation error above it."""
    return 1e-4 if dtype == torch.float64 else 1e-1


def hat(w: torch.Tensor) -> torch.Tensor:
    """Skew-symmetric matrix of ``w`` (..., 3) -> (..., 3, 3)."""
    x, y, z = w.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack(
        [torch.stack([o, -z, y], -1), torch.stack([z, o, -x], -1), torch.stack([-y, x, o], -1)], -2
    )


def vee(m: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`hat`: (..., 3, 3) skew matrix -> (..., 3) vector."""
    return torch.stack([m[..., 2, 1], m[..., 0, 2], m[..., 1, 0]], -1)


def _theta_coeffs(w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Coefficients of ``hat(w)`` powers, each (..., 1, 1), for ``t = |w|``.

    ``A = sin t / t``, ``B = (1 - cos t) / t^2``, ``C = (t - sin t) / t^3`` and
    ``D = (1 - A / (2 B)) / t^2`` (the ``hat(w)^2`` coefficient of the inverse left Jacobian).
    """
    t2 = (w * w).sum(-1)
    small = t2 < _series_limit(w.dtype) ** 2
    # The closed forms see t = 1 on the series branch, so neither branch makes NaN gradients.
    t2_safe = torch.where(small, torch.ones_like(t2), t2)
    t = torch.sqrt(t2_safe)
    a_big = torch.sin(t) / t
    b_big = 0.5 * (torch.sin(t / 2) / (t / 2)) ** 2  # = (1 - cos t) / t^2 without cancellation
    c_big = (t - torch.sin(t)) / (t * t2_safe)
    d_big = (1 - a_big / (2 * b_big)) / t2_safe
    a = torch.where(small, 1 - t2 / 6 * (1 - t2 / 20 * (1 - t2 / 42)), a_big)
    b = torch.where(small, 0.5 - t2 / 24 * (1 - t2 / 30 * (1 - t2 / 56)), b_big)
    c = torch.where(small, 1 / 6 - t2 / 120 * (1 - t2 / 42 * (1 - t2 / 72)), c_big)
    d = torch.where(small, 1 / 12 + t2 / 720 + t2 * t2 / 30240 + t2**3 / 1209600, d_big)
    u = lambda x: x[..., None, None]  # noqa: E731
    return u(a), u(b), u(c), u(d)


def so3_exp(w: torch.Tensor) -> torch.Tensor:
    """Rodrigues: rotation vector (..., 3) -> rotation matrix (..., 3, 3)."""
    a, b, _, _ = _theta_coeffs(w)
    k = hat(w)
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand(k.shape)
    return eye + a * k + b * (k @ k)


def so3_left_jacobian(w: torch.Tensor) -> torch.Tensor:
    """Left Jacobian J(w) = I + B hat(w) + C hat(w)^2, (..., 3) -> (..., 3, 3)."""
    _, b, c, _ = _theta_coeffs(w)
    k = hat(w)
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand(k.shape)
    return eye + b * k + c * (k @ k)


def so3_left_jacobian_inv(w: torch.Tensor) -> torch.Tensor:
    """Inverse left Jacobian I - hat(w) / 2 + D hat(w)^2, (..., 3) -> (..., 3, 3); |w| < 2 pi."""
    _, _, _, d = _theta_coeffs(w)
    k = hat(w)
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand(k.shape)
    return eye - 0.5 * k + d * (k @ k)


def so3_log(r: torch.Tensor) -> torch.Tensor:
    """Rotation matrix (..., 3, 3) -> rotation vector (..., 3) with angle in [0, pi].

    The angle is ``atan2(sin, cos)`` of the antisymmetric part ``vee(R - R^T) / 2 = sin(t) a``
    and of the trace, accurate at every angle. For ``t <= pi / 2`` the vector is that
    antisymmetric part scaled by ``t / sin t`` (a series near zero, so gradients are finite at
    the identity). Beyond ``pi / 2`` the axis comes from the symmetric part,
    ``(R + R^T) / 2 - cos(t) I = (1 - cos t) a a^T``, which stays well conditioned up to pi
    where the antisymmetric part vanishes; its sign is that of the antisymmetric part.
    """
    eye = torch.eye(3, dtype=r.dtype, device=r.device)
    cos = ((r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2] - 1) / 2).clamp(-1.0, 1.0)
    s_vec = vee(r - r.transpose(-1, -2)) / 2
    s2 = (s_vec * s_vec).sum(-1)
    obtuse = cos < 0
    small = (s2 < _series_limit(r.dtype) ** 2) & ~obtuse
    sin = torch.sqrt(torch.where(small, torch.ones_like(s2), s2))
    theta = torch.atan2(sin, cos)
    # theta / sin t as a series in sin^2 t: asin(s) / s = 1 + s^2/6 + 3 s^4/40 + 5 s^6/112.
    ratio_small = 1 + s2 / 6 + 3 * s2 * s2 / 40 + 5 * s2**3 / 112
    ratio = torch.where(small, ratio_small, theta / sin)
    w_acute = s_vec * ratio[..., None]
    outer = (r + r.transpose(-1, -2)) / 2 - cos[..., None, None] * eye  # (1 - cos t) a a^T
    idx = torch.diagonal(outer, dim1=-2, dim2=-1).argmax(-1)
    col = torch.gather(outer, -1, idx[..., None, None].expand(*idx.shape, 3, 1))[..., 0]
    col2 = (col * col).sum(-1, keepdim=True)
    axis = col / torch.sqrt(torch.where(obtuse[..., None], col2, torch.ones_like(col2)))
    axis = torch.where((axis * s_vec).sum(-1, keepdim=True) < 0, -axis, axis)
    w_obtuse = axis * theta[..., None]
    return torch.where(obtuse[..., None], w_obtuse, w_acute)
