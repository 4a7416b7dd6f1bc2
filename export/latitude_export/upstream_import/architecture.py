"""A cell's :class:`~latitude_edge.nerf.config.FieldConfig` inferred from its upstream tensor shapes
(``docs/upstream.md`` §1.1, §1.5, §9.2-9.4).

Shapes decide: ``xyz_encodings.0.0.weight`` (W, 3 + 6 L) gives the width W and the xyz bands L;
a later trunk layer with W + 3 + 6 L inputs is a skip layer (``cat([PE, h])``);
``embedding_a.weight`` (N, A) the appearance rows and width; ``dir_a_encoding.0.weight``
(C, W + 3 + 6 L_dir + A) the direction bands and the colour width. Every other key is then
checked against :class:`~latitude_edge.nerf.field.MegaNeRFField` of that config. Options the
training config or ``hparams.txt`` state explicitly must agree (else the config belongs to
another model); unstated options fall back to the shapes. LATITUDE's scalar
``embedding_xyz.progress`` / ``embedding_dir.progress`` are accepted and dropped (the imported
map is full-bandwidth); a value below 0.3 warns. Layouts our field does not implement
(cascade, affine appearance, spherical harmonics, no colour branch, no view directions) are
refused by name.
"""

from __future__ import annotations

import functools
import warnings

import torch

from latitude_edge.nerf.band_schedules import UPSTREAM_OFFSET, cosine_window
from latitude_edge.nerf.config import FieldConfig
from latitude_edge.nerf.field import MegaNeRFField

from .config_files import TrainingSettings
from .errors import UpstreamImportError, UpstreamImportWarning

PROGRESS_KEYS = {"embedding_xyz.progress": "xyz", "embedding_dir.progress": "dir"}
#: LATITUDE's window is all ones from this progress on (``(p + 0.7) L - k >= 1`` for every band k).
FULL_BAND_PROGRESS = 0.3


def cell_field(state: dict[str, torch.Tensor], name: str, settings: TrainingSettings, xyz_dim: int = 3,
               freq_bands: dict[str, torch.Tensor] | None = None) -> tuple[FieldConfig, dict[str, torch.Tensor]]:
    """The architecture of upstream cell ``state`` and the float32 weights to load into it.

    ``name`` prefixes every message (e.g. ``merged.pt: sub_module_2``); ``xyz_dim`` is 3 for a
    foreground NeRF; ``freq_bands`` the container's ``{"embedding_xyz": (L,), "embedding_dir":
    (L_dir,)}`` attributes, checked to be ``2^k`` when given. Raises
    :class:`UpstreamImportError` naming the key and shape that fit no supported architecture.
    """
    _refuse_unsupported(state, name)
    weights = {k: v for k, v in state.items() if k not in PROGRESS_KEYS}
    layer_dim, xyz_pe = _shape(weights, "xyz_encodings.0.0.weight", name, 2)
    xyz_bands = _bands(xyz_pe, xyz_dim, "xyz_encodings.0.0.weight", weights, name)
    layers, skips = _trunk(weights, layer_dim, xyz_pe, name)
    appearance_count, appearance_dim = _shape(weights, "embedding_a.weight", name, 2) if "embedding_a.weight" in weights else (0, 0)
    colour_dim, colour_in = _shape(weights, "dir_a_encoding.0.weight", name, 2)
    dir_pe = colour_in - layer_dim - appearance_dim
    if dir_pe < 3 or dir_pe % 6 != 3:
        raise UpstreamImportError(
            f"{name}: dir_a_encoding.0.weight has shape {tuple(weights['dir_a_encoding.0.weight'].shape)}: "
            f"{colour_in} inputs - {layer_dim} trunk features - {appearance_dim} appearance = {dir_pe} is not 3 + 6 L "
            "for a direction encoding with L bands" + (" (NeRFs without view directions, pos_dir_dim 0, are not supported)" if dir_pe == 0 else "")
        )
    config = FieldConfig(xyz_bands=xyz_bands, dir_bands=(dir_pe - 3) // 6, layers=layers, layer_dim=layer_dim,
                         skip_layers=skips, colour_dim=colour_dim, appearance_dim=appearance_dim,
                         appearance_count=appearance_count, xyz_dim=xyz_dim, shifted_softplus=settings.shifted_softplus)
    _check_against_field(weights, config, name)
    _check_settings(config, settings, name)
    _check_freq_bands(freq_bands or {}, config, name)
    _check_progress(state, config, name)
    return config, {k: v.float().contiguous() for k, v in weights.items()}


def _refuse_unsupported(state: dict[str, torch.Tensor], name: str) -> None:
    if any(k.startswith(("coarse.", "fine.")) for k in state):
        raise UpstreamImportError(f"{name}: keys 'coarse.*'/'fine.*' are a use_cascade model (two NeRFs per cell); only the default non-cascade NeRF is supported")
    if "affine.weight" in state:
        raise UpstreamImportError(f"{name}: key 'affine.weight' is an affine_appearance model; it is not supported")
    for key in ("xyz_encoding_final.weight", "dir_a_encoding.0.weight"):
        if key not in state:
            raise UpstreamImportError(
                f"{name}: no {key!r}: a NeRF without the direction/appearance colour branch (appearance_dim 0 with "
                "pos_dir_dim 0) is not supported; expected the default layout with xyz_encoding_final, dir_a_encoding and rgb"
            )
    if "rgb.weight" in state and state["rgb.weight"].ndim == 2 and state["rgb.weight"].shape[0] != 3:
        raise UpstreamImportError(f"{name}: rgb.weight has shape {tuple(state['rgb.weight'].shape)}: {state['rgb.weight'].shape[0]} outputs "
                                  "are a spherical-harmonics (sh_deg) colour head, which is not supported; expected (3, colour width)")


def _shape(weights: dict[str, torch.Tensor], key: str, name: str, ndim: int) -> tuple[int, ...]:
    if key not in weights:
        raise UpstreamImportError(f"{name}: missing key {key!r}")
    shape = tuple(weights[key].shape)
    if len(shape) != ndim or not weights[key].is_floating_point():
        raise UpstreamImportError(f"{name}: {key} has shape {shape} ({weights[key].dtype}); expected a {ndim}-d float tensor")
    return shape


def _bands(width: int, dim: int, key: str, weights: dict[str, torch.Tensor], name: str) -> int:
    if width < dim or (width - dim) % (2 * dim):
        raise UpstreamImportError(
            f"{name}: {key} has shape {tuple(weights[key].shape)}: {width} inputs is not {dim} + {2 * dim} L "
            f"for an encoding of {dim}-d points with L bands"
        )
    return (width - dim) // (2 * dim)


def _trunk(weights: dict[str, torch.Tensor], layer_dim: int, xyz_pe: int, name: str) -> tuple[int, tuple[int, ...]]:
    layers, skips = 1, []
    while f"xyz_encodings.{layers}.0.weight" in weights:
        key = f"xyz_encodings.{layers}.0.weight"
        shape = _shape(weights, key, name, 2)
        if shape not in ((layer_dim, layer_dim), (layer_dim, layer_dim + xyz_pe)):
            raise UpstreamImportError(
                f"{name}: {key} has shape {shape}; expected ({layer_dim}, {layer_dim}) or, for a skip layer, "
                f"({layer_dim}, {layer_dim + xyz_pe}) (width {layer_dim} and {xyz_pe} encoded inputs from xyz_encodings.0.0.weight)"
            )
        if shape[1] != layer_dim:
            skips.append(layers)
        layers += 1
    return layers, tuple(skips)


@functools.lru_cache(maxsize=8)
def _field_shapes(config: FieldConfig) -> dict[str, tuple[int, ...]]:
    with torch.device("meta"):  # shapes only
        return {k: tuple(v.shape) for k, v in MegaNeRFField(config).state_dict().items()}


def _check_against_field(weights: dict[str, torch.Tensor], config: FieldConfig, name: str) -> None:
    expected = _field_shapes(config)
    unexpected = sorted(set(weights) - set(expected))
    if unexpected:
        raise UpstreamImportError(f"{name}: unexpected key(s) {unexpected} for the inferred architecture {config.to_dict()}")
    for key, shape in expected.items():
        got = _shape(weights, key, name, len(shape))
        if got != shape:
            raise UpstreamImportError(f"{name}: {key} has shape {got}; expected {shape} for the inferred architecture {config.to_dict()}")


def _check_settings(config: FieldConfig, settings: TrainingSettings, name: str) -> None:
    width_option = "layer_dim" if config.xyz_dim == 3 else "bg_layer_dim"
    pairs = (("pos_xyz_dim", config.xyz_bands), ("pos_dir_dim", config.dir_bands), ("layers", config.layers),
             (width_option, config.layer_dim), ("skip_layers", config.skip_layers), ("appearance_dim", config.appearance_dim))
    for dest, from_shapes in pairs:
        stated = getattr(settings, dest)
        if dest in settings.explicit and stated != from_shapes:
            raise UpstreamImportError(
                f"{name}: the weights have {dest} = {from_shapes!r} but {settings.where(dest)} = {stated!r}; "
                "the config does not belong to this model"
            )


def _check_freq_bands(freq_bands: dict[str, torch.Tensor], config: FieldConfig, name: str) -> None:
    for encoding, bands in (("embedding_xyz", config.xyz_bands), ("embedding_dir", config.dir_bands)):
        if encoding in freq_bands:
            expected = 2.0 ** torch.arange(bands, dtype=torch.float64)
            got = freq_bands[encoding].double().reshape(-1)
            if got.shape != expected.shape or not torch.allclose(got, expected):
                raise UpstreamImportError(f"{name}.{encoding}.freq_bands = {got.tolist()}; expected the log-scale frequencies {expected.tolist()}")


def _check_progress(state: dict[str, torch.Tensor], config: FieldConfig, name: str) -> None:
    for key, which in PROGRESS_KEYS.items():
        if key not in state:
            continue
        value = state[key]
        if value.numel() != 1 or not value.is_floating_point():
            raise UpstreamImportError(f"{name}: {key} has shape {tuple(value.shape)}; expected LATITUDE's scalar progress")
        progress = float(value)
        if progress < FULL_BAND_PROGRESS:
            bands = config.xyz_bands if which == "xyz" else config.dir_bands
            window = [round(w, 3) for w in cosine_window(bands, (progress + UPSTREAM_OFFSET) * bands).tolist()]
            warnings.warn(
                f"{name}: {key} = {progress:g} < {FULL_BAND_PROGRESS}: upstream's forward would weight the {bands} {which} "
                f"bands by {window}; the imported map uses the full bandwidth (every band weight 1), as the cells were "
                "trained (training sets progress to 1.0); refinement applies its own band schedule",
                UpstreamImportWarning, stacklevel=3,
            )
