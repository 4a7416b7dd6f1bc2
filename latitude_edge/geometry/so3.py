"""SO(3) exponential and logarithm maps.

A rotation vector ``w`` (shape ``(..., 3)``, radians) is the axis times the angle; ``hat(w)`` is
its skew-symmetric matrix so that ``hat(w) @ p == cross(w, p)``. Small angles use Taylor
expansions so that values and gradients stay finite at zero.
"""

from __future__ import annotations

import torch

_SMALL = 1e-4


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
    """Return ``theta, A = sin t / t, B = (1 - cos t) / t^2, C = (t - sin t) / t^3`` (..., 1, 1)."""
    theta2 = (w * w).sum(-1)
    small = theta2 < _SMALL**2
    # Keep the argument of sqrt away from 0 on the small branch so gradients stay finite.
    theta = torch.sqrt(torch.where(small, torch.ones_like(theta2), theta2))
    a_big = torch.sin(theta) / theta
    b_big = (1 - torch.cos(theta)) / theta**2
    c_big = (theta - torch.sin(theta)) / theta**3
    a = torch.where(small, 1 - theta2 / 6 + theta2**2 / 120, a_big)
    b = torch.where(small, 0.5 - theta2 / 24 + theta2**2 / 720, b_big)
    c = torch.where(small, 1 / 6 - theta2 / 120 + theta2**2 / 5040, c_big)
    theta = torch.where(small, torch.sqrt(theta2 + 1e-30), theta)
    u = lambda t: t[..., None, None]  # noqa: E731
    return u(theta), u(a), u(b), u(c)


def so3_exp(w: torch.Tensor) -> torch.Tensor:
    """Rodrigues: rotation vector (..., 3) -> rotation matrix (..., 3, 3)."""
    _, a, b, _ = _theta_coeffs(w)
    k = hat(w)
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand(k.shape)
    return eye + a * k + b * (k @ k)


def so3_left_jacobian(w: torch.Tensor) -> torch.Tensor:
    """Left Jacobian J(w) = I + B hat(w) + C hat(w)^2, (..., 3) -> (..., 3, 3)."""
    _, _, b, c = _theta_coeffs(w)
    k = hat(w)
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand(k.shape)
    return eye + b * k + c * (k @ k)


def so3_left_jacobian_inv(w: torch.Tensor) -> torch.Tensor:
    """Inverse left Jacobian, (..., 3) -> (..., 3, 3)."""
    theta, a, b, _ = _theta_coeffs(w)
    k = hat(w)
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand(k.shape)
    t2 = theta**2
    small = t2 < _SMALL**2
    # (1 - A / (2B)) / theta^2 -> 1/12 + theta^2/720 as theta -> 0.
    d = torch.where(small, 1 / 12 + t2 / 720, (1 - a / (2 * b)) / torch.where(small, torch.ones_like(t2), t2))
    return eye - 0.5 * k + d * (k @ k)


def so3_log(r: torch.Tensor) -> torch.Tensor:
    """Rotation matrix (..., 3, 3) -> rotation vector (..., 3) with angle in [0, pi].

    Near pi the axis is taken from the symmetric part ``(R + I) / 2 = a a^T``, where the
    antisymmetric part vanishes.
    """
    trace = r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2]
    cos = ((trace - 1) / 2).clamp(-1.0, 1.0)
    theta = torch.acos(cos)
    axis_anti = vee(r - r.transpose(-1, -2)) / 2  # = sin(theta) * axis
    sin = torch.sin(theta)
    small = theta < _SMALL
    near_pi = theta > torch.pi - 1e-3
    safe_sin = torch.where(small | near_pi, torch.ones_like(sin), sin)
    w_general = axis_anti * (theta / safe_sin)[..., None]
    w_small = axis_anti * (1 + theta**2 / 6)[..., None]
    # Near pi: column of (R + I)/2 with the largest diagonal gives the axis up to sign.
    sym = (r + torch.eye(3, dtype=r.dtype, device=r.device)) / 2
    diag = torch.diagonal(sym, dim1=-2, dim2=-1)
    idx = diag.argmax(-1)
    col = torch.gather(sym, -1, idx[..., None, None].expand(*idx.shape, 3, 1))[..., 0]
    axis_pi = col / col.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    sign = torch.sign((axis_pi * axis_anti).sum(-1, keepdim=True))
    sign = torch.where(sign == 0, torch.ones_like(sign), sign)
    w_pi = axis_pi * sign * theta[..., None]
    out = torch.where(small[..., None], w_small, w_general)
    return torch.where(near_pi[..., None], w_pi, out)
