"""Levenberg-Marquardt polish of a refined pose (and appearance vector) on fixed pixels.

Adam scales each coordinate on its own, so along a low-curvature combination of them (a camera
looking down from 55-75 m barely sees a sideways shift paired with the turn that keeps the optical
axis on the same ground point) it creeps: on the demo map the thorough preset's iterates stop
0.2-0.4 m off along that line, short of where the map's error is least. Second-order steps on
the photometric least-squares problem (eq. 5 over a fixed pixel set) solve that conditioning.

Variables: a twist ``xi = (v, w)`` (``v`` metres, ``w`` radians, world DRB axes about the current
camera centre, the left update of :class:`~latitude_edge.refine.parametrisation.TangentPose`),
re-linearised at ``xi = 0`` after every accepted step, plus the appearance vector when it is
optimised. Step: ``(J^T J + lambda diag(J^T J)) delta = -J^T r`` (Marquardt's scaling, so
metres, radians and latent units need no weights); accepted when the cost (the MSE, or the
robust cost below) falls (lambda / 3), else retried with lambda x 4; the polish ends when no
damping lowers the cost or after the iteration budget.

Robust variant (``robust_scale`` c, colour units): the per-pixel squared colour error
``s = |r|^2`` enters through Cauchy's ``rho(s) = c^2 log(1 + s / c^2)`` instead of ``s``, solved
by iteratively reweighted least squares (each pixel's rows weighted by ``1 / (1 + s / c^2)`` at
the linearisation point), so pixels the map renders badly (moved edges, facades it blurred) pull
less on the pose. The cost is reported per channel (divided by 3), so for errors well below
``c`` it equals the MSE.

Jacobian: a pixel's colour depends only on its own ray (normalised origin ``o``, unit direction
``d``) and the appearance vector, so three reverse passes (one per colour channel) of the
*sum* of all pixels' colours, with the appearance expanded to one leaf per ray, give every
pixel's full Jacobian w.r.t. ``(o, d, a)`` (forward-mode AD would need 6 passes and is not
implemented for the ``cdist`` of the cell routing). Chained to the twist at ``xi = 0``:
``do/dv = I / pose_scale_factor``, ``do/dw = 0``, ``dd/dw = -[d]_x``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from ..camera import PinholeCamera
from ..nerf.renderer import MapRenderer, render_rays
from .metrics import photometric_residuals
from .parametrisation import TangentPose

#: Rays per Jacobian chunk (bounds the autograd graph kept for the three reverse passes) and per
#: cost chunk (bounds the time between polls).
_CHUNK_RAYS = 1024
_LAMBDA_START, _LAMBDA_MIN, _RETRIES = 1e-3, 1e-6, 8


@dataclass
class PolishResult:
    """The polished metric c2w (3, 4) float64 and appearance vector (``None`` when not
    optimised); ``losses``: the cost (MSE, or the robust cost) on the polish pixels before the
    first and after every accepted iteration; ``iterations``: normal equations solved."""

    c2w: np.ndarray
    appearance: torch.Tensor | None
    losses: list[float] = field(default_factory=list)
    iterations: int = 0

    @property
    def accepted(self) -> int:
        """Steps taken (each accepted step adds one loss)."""
        return len(self.losses) - 1


def polish_pose(renderer: MapRenderer, camera: PinholeCamera, c2w: np.ndarray, uv: torch.Tensor,
                observed: torch.Tensor, appearance: torch.Tensor, cells: list[int], iterations: int,
                appearance_iterations: int = 0, robust_scale: float | None = None,
                poll: Callable[[], None] | None = None) -> PolishResult:
    """Polish metric DRB ``c2w`` (3, 4) so that ``renderer``'s colours at pixels ``uv`` (N, 2)
    (centres at +0.5) match ``observed`` (N, 3) in [0, 1], at full bandwidth through ``cells``.

    ``appearance``: a 0-d embedding index (kept) or a float vector (appearance_dim,) (polished
    too). The first ``appearance_iterations`` of the ``iterations`` move the vector alone, so
    that a lighting error is not absorbed by the pose. The field must be frozen (no gradients to
    its weights); the renderer's own samples per ray are used. ``robust_scale``: ``None`` for
    least squares (eq. 5), else Cauchy's scale on the per-pixel colour error (module docstring).
    ``poll()``, when given, runs before each chunk of rays of a cost evaluation or a Jacobian (it
    may raise to abort).
    """
    optimise_a = appearance.is_floating_point()
    a = appearance.detach().clone() if optimise_a else appearance
    c2w = np.asarray(c2w, np.float64)
    poll = poll if poll is not None else (lambda: None)
    cost = _Cost(renderer, camera, uv, observed, cells, robust_scale, poll)
    loss = cost(c2w, a)
    losses, solved = [loss], 0
    lam = _LAMBDA_START
    appearance_left = appearance_iterations if optimise_a else 0
    for _ in range(iterations):
        pose_moves = appearance_left == 0
        jtj, jtr = _normal_equations(renderer, camera, c2w, uv, observed, a, cells, optimise_a, robust_scale, poll)
        free = torch.ones(jtr.numel(), dtype=torch.bool)
        free[:6] = pose_moves
        solved += 1
        accepted = False
        for _ in range(_RETRIES):
            delta = _damped_step(jtj, jtr, free, lam)
            c2w_new, a_new = _apply(c2w, a, delta, optimise_a)
            loss_new = cost(c2w_new, a_new)
            if loss_new < loss:
                c2w, a, loss, lam = c2w_new, a_new, loss_new, max(lam / 3, _LAMBDA_MIN)
                losses.append(loss)
                accepted = True
                break
            lam *= 4
        if pose_moves and not accepted:
            break  # no damping lowers the error: converged on these pixels
        # an appearance-only step that no damping improves would be recomputed identically
        appearance_left = appearance_left - 1 if accepted and appearance_left else 0
    return PolishResult(c2w=c2w, appearance=a if optimise_a else None, losses=losses, iterations=solved)


def twist_jacobian(renderer: MapRenderer, camera: PinholeCamera, c2w: np.ndarray, uv: torch.Tensor,
                   appearance: torch.Tensor, cells: list[int],
                   with_appearance: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """Colours ``rgb`` (N, 3) at metric ``c2w`` and their Jacobian (N, 3, P) float64 w.r.t.
    ``(v, w[, a])`` at ``xi = 0`` (``v`` metres, ``w`` radians, world DRB axes about the camera
    centre; ``a`` the appearance vector when ``with_appearance``: P = 6 + appearance_dim)."""
    scale = renderer.normalisation.pose_scale_factor
    origins, dirs = renderer.rays(camera, torch.as_tensor(c2w), uv)
    n = origins.shape[0]
    o = origins.detach().requires_grad_(True)
    d = dirs.detach().requires_grad_(True)
    leaves = [o, d]
    a = appearance
    if with_appearance:
        a = appearance.detach().expand(n, appearance.numel()).clone().requires_grad_(True)
        leaves.append(a)
    rgb = render_rays(renderer.model, o, d, a, renderer.sampling, cells=cells, chunk=renderer.chunk).rgb
    rows = []
    for c in range(3):
        grads = [g.double() for g in torch.autograd.grad(rgb[:, c].sum(), leaves, retain_graph=c < 2)]
        # g_d^T (-[d]_x) = (d x g_d)^T
        parts = [grads[0] / scale, torch.cross(d.detach().double(), grads[1], dim=1)] + grads[2:]
        rows.append(torch.cat(parts, 1))
    return rgb.detach(), torch.stack(rows, 1)


def _normal_equations(renderer: MapRenderer, camera: PinholeCamera, c2w: np.ndarray, uv: torch.Tensor,
                      observed: torch.Tensor, a: torch.Tensor, cells: list[int], with_appearance: bool,
                      robust_scale: float | None, poll: Callable[[], None]) -> tuple[torch.Tensor, torch.Tensor]:
    """``J^T W J`` (P, P) and ``J^T W r`` (P,) float64 over all pixels, in chunks of rays (``W``
    the identity, or the Cauchy weights of each pixel's three rows), ``poll()`` before each."""
    jtj, jtr = None, None
    for k in range(0, uv.shape[0], _CHUNK_RAYS):
        poll()
        rgb, jac = twist_jacobian(renderer, camera, c2w, uv[k:k + _CHUNK_RAYS], a, cells, with_appearance)
        r = (rgb - observed[k:k + _CHUNK_RAYS]).double()
        j = jac.reshape(-1, jac.shape[-1])
        jw = j if robust_scale is None else j * _cauchy_weights(r, robust_scale).repeat_interleave(3)[:, None]
        r = r.reshape(-1)
        jtj = jw.T @ j if jtj is None else jtj + jw.T @ j
        jtr = jw.T @ r if jtr is None else jtr + jw.T @ r
    return jtj, jtr


def _cauchy_weights(r: torch.Tensor, scale: float) -> torch.Tensor:
    """IRLS weight (N,) of each pixel's residual ``r`` (N, 3) under Cauchy's rho: rho'(s)."""
    return 1.0 / (1.0 + (r ** 2).sum(1) / scale ** 2)


@dataclass
class _Cost:
    """The polish's objective at a pose and appearance: the MSE over the fixed pixels, or with
    ``robust_scale`` the mean Cauchy cost per channel (module docstring)."""

    renderer: MapRenderer
    camera: PinholeCamera
    uv: torch.Tensor
    observed: torch.Tensor
    cells: list[int]
    robust_scale: float | None
    poll: Callable[[], None]

    def __call__(self, c2w: np.ndarray, a: torch.Tensor) -> float:
        chunks = []
        for k in range(0, self.uv.shape[0], _CHUNK_RAYS):  # rays render independently: chunking changes no bit
            self.poll()
            chunks.append(photometric_residuals(self.renderer, self.camera, c2w, self.uv[k:k + _CHUNK_RAYS],
                                                self.observed[k:k + _CHUNK_RAYS], a, self.cells))
        r = torch.cat(chunks)
        if self.robust_scale is None:
            return float(torch.mean(r ** 2))
        c2 = self.robust_scale ** 2
        return float(torch.mean(c2 * torch.log1p((r.double() ** 2).sum(1) / c2)) / 3)


def _damped_step(jtj: torch.Tensor, jtr: torch.Tensor, free: torch.Tensor, lam: float) -> torch.Tensor:
    """Marquardt step on the ``free`` variables (the others stay 0)."""
    idx = torch.nonzero(free).flatten()
    h = jtj[idx][:, idx]
    h = h + lam * torch.diag(torch.diagonal(h).clamp_min(1e-12))
    delta = torch.zeros_like(jtr)
    delta[idx] = -torch.linalg.solve(h, jtr[idx])
    return delta


def _apply(c2w: np.ndarray, a: torch.Tensor, delta: torch.Tensor, optimise_a: bool) -> tuple[np.ndarray, torch.Tensor]:
    pose = TangentPose(c2w, 1.0)
    with torch.no_grad():
        pose.xi.copy_(delta[:6])
    a_new = (a.double() + delta[6:]).to(a.dtype) if optimise_a else a
    return pose.c2w_final(), a_new

