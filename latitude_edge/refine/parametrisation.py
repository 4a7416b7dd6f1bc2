"""Pose parametrisations optimised by the refiner.

Both build a metric c2w (3x4 DRB, camera x right / y up / z back) from their variables,
differentiably, in float64. Translation variables are in units of ``translation_unit_m``
metres so that one learning rate fits maps of any scale.

- :class:`TangentPose` (LATITUDE, paper eq. 3-4): a twist ``xi = (v, w)`` (``v`` in
  translation units, ``w`` radians) and ``T = exp(xi) T0`` with world-frame (DRB) axes, taken
  about the initial camera centre ``c0``: ``T = C exp(xi) C^-1 T0`` with ``C`` the translation
  by ``c0``. This is the paper's left update with the twist expressed at ``c0`` instead of at
  the map origin (the same family of poses, ``exp(Ad_C xi) T0``), so that rotating does not
  swing the camera about a far-away origin: ``R = exp(w) R0`` and ``t = t0 + J(w) v``.
- :class:`MatrixPose` (the iNeRF baseline, as upstream ``--inerf``): the 12 raw entries of the
  3x4 c2w are the variables; nothing keeps the rotation block orthonormal while optimising,
  and :meth:`MatrixPose.c2w_final` projects it onto SO(3) (SVD, det +1).
"""

from __future__ import annotations

import numpy as np
import torch

from ..geometry import left_update, matrix_to_quat, quat_mean, quat_to_matrix


class TangentPose:
    """``T = exp(xi) T0`` about the initial camera centre; ``xi`` (6,) starts at zero."""

    name = "tangent"

    def __init__(self, c2w0: np.ndarray, translation_unit_m: float):
        self._r0 = torch.as_tensor(np.asarray(c2w0)[:, :3], dtype=torch.float64)
        self._t0 = torch.as_tensor(np.asarray(c2w0)[:, 3], dtype=torch.float64)
        self._unit = float(translation_unit_m)
        self.xi = torch.zeros(6, dtype=torch.float64, requires_grad=True)

    def parameters(self) -> list[torch.Tensor]:
        """The optimised tensors."""
        return [self.xi]

    def twist(self) -> np.ndarray:
        """Current ``(v, w)`` with ``v`` in metres (about the initial camera centre), ``w`` radians."""
        xi = self.xi.detach().numpy().copy()
        xi[:3] *= self._unit
        return xi

    def c2w(self) -> torch.Tensor:
        """Metric c2w (3, 4) float64, differentiable w.r.t. ``xi``."""
        xi_m = torch.cat([self.xi[:3] * self._unit, self.xi[3:]])
        centred = torch.cat([self._r0, torch.zeros(3, 1, dtype=torch.float64)], 1)
        out = left_update(xi_m, centred)
        return torch.cat([out[:, :3], (out[:, 3] + self._t0)[:, None]], 1)

    def c2w_final(self) -> np.ndarray:
        """Current metric c2w (3, 4) float64 (already a proper rigid pose)."""
        return self.c2w().detach().numpy()


class MatrixPose:
    """Raw 3x4 entries ``[R | t / unit]`` as variables, initialised at ``c2w0``."""

    name = "matrix"

    def __init__(self, c2w0: np.ndarray, translation_unit_m: float):
        m = torch.as_tensor(np.asarray(c2w0), dtype=torch.float64).clone()
        self._unit = float(translation_unit_m)
        m[:, 3] /= self._unit
        self.entries = m.requires_grad_(True)

    def parameters(self) -> list[torch.Tensor]:
        """The optimised tensors."""
        return [self.entries]

    def c2w(self) -> torch.Tensor:
        """Metric "c2w" (3, 4) float64 with an unconstrained rotation block, differentiable."""
        return torch.cat([self.entries[:, :3], self.entries[:, 3:] * self._unit], 1)

    def c2w_final(self) -> np.ndarray:
        """Current pose with the rotation block projected onto SO(3): metric (3, 4) float64."""
        m = self.c2w().detach().numpy()
        return np.concatenate([project_to_so3(m[:, :3]), m[:, 3:]], 1)


def project_to_so3(m: np.ndarray) -> np.ndarray:
    """Nearest rotation (Frobenius) to a 3x3 matrix: ``U diag(1, 1, det(U V^T)) V^T``."""
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt)) or 1.0
    return u @ np.diag([1.0, 1.0, d]) @ vt


def mean_pose(c2ws: list[np.ndarray]) -> np.ndarray:
    """Mean of metric c2w poses (each (3, 4)): the mean camera centre and the average rotation
    (:func:`~latitude_edge.geometry.quat_mean`, the rotation nearest to all the rotation blocks)."""
    if not c2ws:
        raise ValueError("mean_pose: expected at least one pose")
    stack = torch.as_tensor(np.stack([np.asarray(c, np.float64) for c in c2ws]))
    rotation = quat_to_matrix(quat_mean(matrix_to_quat(stack[:, :, :3])))
    return torch.cat([rotation, stack[:, :, 3:].mean(0)], 1).numpy()


def make_parametrisation(name: str, c2w0: np.ndarray, translation_unit_m: float) -> TangentPose | MatrixPose:
    """``"tangent"`` -> :class:`TangentPose`, ``"matrix"`` -> :class:`MatrixPose`."""
    if name == "tangent":
        return TangentPose(c2w0, translation_unit_m)
    if name == "matrix":
        return MatrixPose(c2w0, translation_unit_m)
    raise ValueError(f"refine.parametrisation: expected 'tangent' or 'matrix', got {name!r}")
