"""FLOPs of a TDLF pose refinement and of a tracked frame.

Field MLP (one cell, one sample): the multiply-adds of its linear layers, 2 FLOPs each. Two
countings of the same architecture (:class:`~latitude_edge.nerf.config.FieldConfig`):

- ``as_upstream=True``: upstream's layers as written: trunk, sigma, ``xyz_encoding_final``
  (layer_dim x layer_dim), ``dir_a_encoding`` over ``[feature, PE(dir), appearance]``, rgb.
  The paper's 8 x 256 field gives 605,696 MACs (performance.md §4.1).
- ``as_upstream=False`` (this code, :class:`~latitude_edge.nerf.field.MegaNeRFField`):
  ``xyz_encoding_final`` has no activation and is folded into ``dir_a_encoding`` (layer_dim x
  colour_dim per sample instead of layer_dim^2 + layer_dim x colour_dim), and an appearance
  shared by every sample is a bias.

Positional encodings, activations, routing and compositing are elementwise and not counted
(a few percent); so are a hash grid's lookups (``grid_levels`` x 8 gathers per sample), whose
features only widen the trunk's input here. A refinement step evaluates ``rays x (coarse +
fine)`` samples forward and back: the field is frozen in
:func:`~latitude_edge.refine.refine_pose`, so backward computes input gradients only, about 1x
the forward (:data:`PASSES_FROZEN` = 2 passes in all); autograd
with weight gradients (upstream's pose optimisation, which never freezes the NeRF) is about 2x
(:data:`PASSES_AUTOGRAD` = 3). Each pose also renders ``eval_rays`` forward only before and
after (residuals), plus the appearance candidates in ``best`` mode.

:class:`FieldEvaluationCounter` counts what a run really evaluated (every cell call, points in
blend margins counted once per cell, backward passes counted when they happen), so a measured
time can be turned into an achieved FLOP rate. The tracker's count is
:func:`latitude_edge.tracking.flops.flops_per_frame`, wrapped by :func:`tracked_frame_flops`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from ..nerf.config import FieldConfig, SamplingConfig
from ..nerf.encoding import encoded_dim
from ..nerf.field import MegaNeRFField, xyz_encoding_dim
from ..refine import RefineConfig
from ..tracking.flops import flops_per_frame
from ..tracking.keyframe import Keyframe
from ..tracking.tracker import TrackResult

PASSES_FROZEN = 2
PASSES_AUTOGRAD = 3


def field_macs_per_sample(config: FieldConfig, as_upstream: bool = False, shared_appearance: bool = True) -> int:
    """Multiply-adds of one cell's MLP for one sample (see the module docstring).

    ``shared_appearance`` (this code only): one appearance for all samples (an index or one
    vector, as refinement and keyframes use) is folded into a bias; per-sample vectors are not.
    """
    c = config
    xyz_pe, dir_pe = xyz_encoding_dim(c), encoded_dim(3, c.dir_bands)
    trunk = sum((xyz_pe if i == 0 else c.layer_dim + (xyz_pe if i in c.skip_layers else 0)) * c.layer_dim
                for i in range(c.layers))
    sigma, rgb = c.layer_dim, c.colour_dim * 3
    if as_upstream:
        colour = c.layer_dim * c.layer_dim + (c.layer_dim + dir_pe + c.appearance_dim) * c.colour_dim
    else:
        appearance = 0 if shared_appearance else c.appearance_dim
        colour = (c.layer_dim + dir_pe + appearance) * c.colour_dim
    return trunk + sigma + colour + rgb


def field_flops_per_sample(config: FieldConfig, as_upstream: bool = False, shared_appearance: bool = True) -> int:
    """Forward FLOPs of one sample: 2 x :func:`field_macs_per_sample`."""
    return 2 * field_macs_per_sample(config, as_upstream, shared_appearance)


@dataclass(frozen=True)
class RefinementCost:
    """Nominal cost of one refinement: ``flops_per_sample`` forward, ``samples_per_ray``,
    ``rays_per_step``, ``steps``, ``passes`` (forward + backward, in forwards), the last
    ``precise_steps`` of them at ``precise_samples_per_ray``, and the forward-only samples of the
    residual renders (``eval_samples``) and of the appearance warm-up (``warmup_samples``: its
    backward reaches the appearance vector only, not the samples' positions, and is not counted)."""

    flops_per_sample: int
    samples_per_ray: int
    rays_per_step: int
    steps: int
    passes: int
    eval_samples: int
    precise_samples_per_ray: int = 0
    precise_steps: int = 0
    warmup_samples: int = 0

    @property
    def flops_per_step(self) -> float:
        """FLOPs of one Adam step (render, backward) before the precise phase."""
        return float(self.rays_per_step * self.samples_per_ray * self.flops_per_sample * self.passes)

    @property
    def flops_per_pose(self) -> float:
        """FLOPs of the whole refinement: the steps of both phases, the warm-up and the residual renders."""
        precise_step = float(self.rays_per_step * self.precise_samples_per_ray * self.flops_per_sample * self.passes)
        return ((self.steps - self.precise_steps) * self.flops_per_step + self.precise_steps * precise_step
                + float((self.eval_samples + self.warmup_samples) * self.flops_per_sample))

    def to_dict(self) -> dict:
        """JSON-ready form, with ``flops_per_step`` and ``flops_per_pose``."""
        return {**asdict(self), "flops_per_step": self.flops_per_step, "flops_per_pose": self.flops_per_pose}


def refinement_cost(field: FieldConfig, config: RefineConfig, sampling: SamplingConfig, steps: int | None = None,
                    passes: int = PASSES_FROZEN, as_upstream: bool = False) -> RefinementCost:
    """Cost of refining one pose with ``config`` through cells of architecture ``field``.

    Samples per ray are the config's, else the map's ``sampling`` (the map's from
    ``config.precise_from_step`` on, and for the residual renders then); ``steps`` (default
    ``config.steps``, the budget; an early stop takes fewer). One cell per sample.
    """
    coarse = config.coarse_samples or sampling.coarse_samples
    fine = sampling.fine_samples if config.fine_samples is None else config.fine_samples
    samples = coarse + fine
    steps = config.steps if steps is None else int(steps)
    precise = config.precise_from_step is not None
    precise_samples = sampling.coarse_samples + sampling.fine_samples if precise else 0
    precise_steps = max(0, steps - config.precise_from_step) if precise else 0
    renders = 2 + (config.appearance_candidates if config.appearance == "best" else 0)
    warmup = config.appearance_warmup_steps if config.appearance == "optimise" and field.appearance_dim > 0 else 0
    return RefinementCost(field_flops_per_sample(field, as_upstream), samples, config.rays_per_step, steps, passes,
                          renders * (config.eval_rays or config.rays_per_step) * (precise_samples if precise else samples),
                          precise_samples, precise_steps, warmup * config.rays_per_step * samples)


class FieldEvaluationCounter:
    """Counts the field FLOPs a model really evaluates while the context is open.

    Every :class:`MegaNeRFField` in ``model`` gets a forward hook: its points times
    :func:`field_flops_per_sample` (this code's counting, shared appearance or not as called)
    go to :attr:`forward_flops`; when the points carry gradients, a hook on them adds the
    backward (1x forward with frozen weights, 2x with trainable ones) to
    :attr:`backward_flops` once the gradient actually reaches them.
    """

    def __init__(self, model: nn.Module) -> None:
        self._cells = [m for m in model.modules() if isinstance(m, MegaNeRFField)]
        self._handles: list = []
        self.forward_flops = 0.0
        self.backward_flops = 0.0
        self.samples = 0

    @property
    def flops(self) -> float:
        """Forward plus backward FLOPs so far."""
        return self.forward_flops + self.backward_flops

    def __enter__(self) -> "FieldEvaluationCounter":
        self._handles = [cell.register_forward_hook(self._hook) for cell in self._cells]
        return self

    def __exit__(self, *exc: object) -> None:
        for h in self._handles:
            h.remove()
        self._handles = []

    def _hook(self, cell: MegaNeRFField, args: tuple, output: object) -> None:
        xyz, appearance = args[0], args[2]
        n = int(xyz.shape[0])
        dim = cell.config.appearance_dim
        shared = appearance.numel() == (dim if appearance.is_floating_point() else 1)
        flops = float(n * field_flops_per_sample(cell.config, shared_appearance=shared or n == 1))
        self.samples += n
        self.forward_flops += flops
        if torch.is_grad_enabled() and xyz.requires_grad:
            backward = flops * (2 if any(p.requires_grad for p in cell.parameters()) else 1)
            xyz.register_hook(lambda grad: self._add_backward(backward))

    def _add_backward(self, flops: float) -> None:
        self.backward_flops += flops


def tracked_frame_flops(keyframe: Keyframe, result: TrackResult, image_size: tuple[int, int]) -> float:
    """FLOPs of one tracked frame of ``(width, height)`` aligned to ``keyframe`` with the LM
    iterations ``result`` reports (:func:`~latitude_edge.tracking.flops.flops_per_frame`), its
    second view's included (counted at ``keyframe``'s point counts: the previous keyframe was
    rendered with the same patch budget)."""
    alignments = [result.alignment] + ([result.second_view] if result.second_view is not None else [])
    return sum(flops_per_frame(keyframe.point_counts, a.iterations, image_size) for a in alignments)
