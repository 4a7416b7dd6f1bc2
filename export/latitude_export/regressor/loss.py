"""The regressor loss of the paper (eq. 6-7): ``L = L_real + beta * L_syn`` with

    L_x = mean_i ( ||x_hat_i - x_i||_2 + gamma * min_s ||q_hat_i - s * q_i / ||q_i|| ||_2 ),  s = +-1

over the real (x = real) and NeRF-rendered (x = syn) images of a batch. Positions are **metric
DRB metres** (what :class:`~.network.PoseRegressor` outputs), so ``gamma`` (paper: 250) trades
metres against the chord distance of unit quaternions (about half the rotation angle in radians
for small angles: 1 degree ~ 0.0087, i.e. ~2.2 m at gamma 250). ``q`` and ``-q`` are the same
rotation, hence the minimum over the sign (the paper's formula omits it).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


def position_distance(p_hat: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """Euclidean distance (N,) between (N, 3) positions (metres in, metres out)."""
    return torch.linalg.vector_norm(p_hat - p, dim=-1)


def quaternion_distance(q_hat: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """``min(||q_hat - q/|q| ||, ||q_hat + q/|q| ||)`` (N,) for (N, 4) quaternions (any sign)."""
    q_unit = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True).clamp_min(1e-12)
    return torch.minimum(torch.linalg.vector_norm(q_hat - q_unit, dim=-1), torch.linalg.vector_norm(q_hat + q_unit, dim=-1))


def pose_loss(p_hat: torch.Tensor, q_hat: torch.Tensor, p: torch.Tensor, q: torch.Tensor, gamma: float = 250.0) -> torch.Tensor:
    """Batch mean of ``||p_hat - p|| + gamma * quaternion_distance(q_hat, q)`` (a scalar)."""
    return (position_distance(p_hat, p) + gamma * quaternion_distance(q_hat, q)).mean()


@dataclass(frozen=True)
class LossTerms:
    """``total = real + beta * syn`` (scalars; ``syn`` is 0 without synthetic images)."""

    total: torch.Tensor
    real: torch.Tensor
    syn: torch.Tensor


@dataclass(frozen=True)
class RegressorLoss:
    """The paper's weights: ``gamma`` (orientation vs position, 250) and ``beta`` (syn, 0.8)."""

    gamma: float = 250.0
    beta: float = 0.8

    def __call__(
        self,
        real: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor],
        syn: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor] | None = None,
    ) -> LossTerms:
        """``real``/``syn``: ``(p_hat, q_hat, p, q)`` with shapes (N, 3), (N, 4), (N, 3), (N, 4)."""
        l_real = pose_loss(*real, gamma=self.gamma)
        l_syn = pose_loss(*syn, gamma=self.gamma) if syn is not None else torch.zeros_like(l_real)
        return LossTerms(l_real + self.beta * l_syn, l_real, l_syn)
