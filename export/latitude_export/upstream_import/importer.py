"""Upstream Mega-NeRF / LATITUDE model files -> our map (description + cells) -> a tile pack.

What upstream keeps where (``docs/upstream.md`` §1-§3, §9) and where each piece of our
:class:`~latitude_edge.maps.description.MapDescription` comes from:

- cell weights and architecture: the container (or raw checkpoints), shapes decide
  (:mod:`.architecture`);
- normalisation: ``coordinates.pt`` (``params.pt``, when given, must agree);
- layout: the container's ``centroids`` (down coordinate 0), ``grid_dim`` and ``cluster_2d``
  (raw checkpoints: ``params.pt``; one checkpoint alone: one cell at the origin), with the
  training options' ``boundary_margin`` (default 1.15);
- sampling: ``near = near_m / scale``; ``far = far_m / scale``, or 2 (foreground only);
  ``ray_altitude_range`` (metres, required) normalised with ``origin_drb[0]`` and the scale;
  ``coarse_samples`` + ``fine_samples`` (default 256 + 512);
- appearance row names: ``image_indices.txt`` when given.

Background sub-modules (upstream's default NeRF++ background with ellipse bounds) are refused:
our renderer implements the foreground path only, which is what LATITUDE's configs train.
"""

from __future__ import annotations

import dataclasses
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from latitude_edge.frames import GeoReference, Normalisation
from latitude_edge.maps.checkpoint import save_map_checkpoint
from latitude_edge.maps.description import MapDescription
from latitude_edge.maps.manifest import TilePackManifest
from latitude_edge.nerf.config import CellLayout, FieldConfig, SamplingConfig
from latitude_edge.nerf.field import MegaNeRFField
from latitude_edge.nerf.mega_nerf import MegaNeRF

from ..pack import pack_checkpoint
from .architecture import cell_field
from .checkpoints import read_training_checkpoints
from .config_files import TrainingSettings, read_config_file, read_hparams, read_image_indices, training_settings
from .container import read_container
from .errors import UpstreamImportError, UpstreamImportWarning
from .params import ClusterParams, read_coordinates, read_params
from .source import UpstreamCells

#: Default far bound (normalised) without a background NeRF, as upstream.
FOREGROUND_FAR = 2.0
#: Agreement required between the same value stored in two upstream files (normalised / metres).
_SAME = 1e-5


@dataclass(frozen=True)
class UpstreamFiles:
    """The upstream files of one map: exactly one of ``container`` or ``checkpoints`` (raw
    ``<iter>.pt``, one per cell in centroid order, read only with ``trust_pickle``);
    ``params`` is required for several raw checkpoints and cross-checked otherwise."""

    coordinates: Path
    config: Path
    container: Path | None = None
    checkpoints: tuple[Path, ...] = ()
    params: Path | None = None
    hparams: Path | None = None
    image_indices: Path | None = None
    trust_pickle: bool = False


def build_map(files: UpstreamFiles, geo: GeoReference | None) -> tuple[MapDescription, MegaNeRF]:
    """Read ``files`` into a description (with ``geo``) and a CPU float32 :class:`MegaNeRF`.

    Raises :class:`UpstreamImportError` naming the file and key at fault; warns
    (:class:`UpstreamImportWarning`) about doubtful but importable input.
    """
    cells = _read_cells(files)
    if cells.background:
        raise UpstreamImportError(
            f"{cells.source}: the model has {len(cells.background)} background NeRF(s) (bg_sub_module_* / "
            "bg_model_state_dict, upstream's default NeRF++ background with ellipse bounds); our renderer implements the "
            "foreground path only (inverted-sphere [p_sphere, 1/r] background, ellipse bounds and bg_lambda compositing "
            "are not implemented), so such maps cannot be imported; train with no_bg_nerf: True as LATITUDE's configs do"
        )
    if cells.need_viewdir is False:
        raise UpstreamImportError(f"{cells.source}: attribute 'need_viewdir' is False (pos_dir_dim 0); NeRFs without view directions are not supported")
    normalisation = read_coordinates(files.coordinates)
    params = read_params(files.params) if files.params is not None else None
    if params is not None:
        _check_same_normalisation(params, normalisation, files.coordinates)
    settings = training_settings(read_config_file(files.config), str(files.config),
                                 None if files.hparams is None else read_hparams(files.hparams), str(files.hparams))
    layout = _layout(cells, params, settings)
    fields, weights = _fields(cells, settings)
    names = _image_names(files.image_indices, fields, cells)
    fields = [dataclasses.replace(f, appearance_count=len(names)) if f.appearance_dim == 0 else f for f in fields]
    sampling = _sampling(settings, normalisation, params, files.config)
    model = MegaNeRF(layout, [_load_field(f, w) for f, w in zip(fields, weights)])
    return MapDescription(normalisation, geo, sampling, layout, fields, names), model


def import_upstream(files: UpstreamFiles, geo: GeoReference, out_dir: str | Path, tile_size_m: float,
                    progress: bool = True) -> tuple[MapDescription, TilePackManifest]:
    """:func:`build_map`, then write a tile pack at ``out_dir`` (new or empty) with tiles of
    ``tile_size_m`` metres, through a temporary map checkpoint and :func:`pack_checkpoint`."""
    description, model = build_map(files, geo)
    with tempfile.TemporaryDirectory(prefix="latitude-import-") as tmp:
        checkpoint = Path(tmp) / "checkpoint"
        save_map_checkpoint(checkpoint, description, model)
        manifest = pack_checkpoint(checkpoint, out_dir, tile_size_m, progress=progress)
    return description, manifest


def _read_cells(files: UpstreamFiles) -> UpstreamCells:
    if (files.container is None) == (not files.checkpoints):
        raise UpstreamImportError("give either a container or raw training checkpoints (exactly one of the two)")
    if files.container is not None:
        return read_container(files.container)
    if len(files.checkpoints) > 1 and files.params is None:
        raise UpstreamImportError(f"{len(files.checkpoints)} training checkpoints need params.pt for the cell centroids and grid")
    return read_training_checkpoints(files.checkpoints, files.trust_pickle)


def _check_same_normalisation(params: ClusterParams, normalisation: Normalisation, coordinates: Path) -> None:
    p = params.normalisation
    if not (np.allclose(p.origin_drb, normalisation.origin_drb, rtol=0, atol=1e-4)
            and abs(p.pose_scale_factor - normalisation.pose_scale_factor) <= 1e-6 * normalisation.pose_scale_factor):
        raise UpstreamImportError(
            f"{params.path}: origin_drb {p.origin_drb.tolist()} / pose_scale_factor {p.pose_scale_factor} differ from {coordinates}'s "
            f"{normalisation.origin_drb.tolist()} / {normalisation.pose_scale_factor}; the two files belong to different datasets"
        )


def _layout(cells: UpstreamCells, params: ClusterParams | None, settings: TrainingSettings) -> CellLayout:
    if cells.centroids is not None:
        centroids, grid_dim, cluster_2d = cells.centroids, cells.grid_dim, cells.cluster_2d
        if params is not None:
            _check_params_layout(cells, params)
    elif params is not None:
        if params.centroids.shape[0] != cells.cell_count:
            raise UpstreamImportError(f"{params.path}: {params.centroids.shape[0]} centroids (grid_dim {list(params.grid_dim)}) "
                                      f"but {cells.cell_count} training checkpoints were given; expected one per centroid")
        centroids, grid_dim, cluster_2d = params.centroids, params.grid_dim, params.cluster_2d
    else:  # one raw checkpoint: one cell, as convert_to_container.py lays it out
        centroids, grid_dim, cluster_2d = np.zeros((1, 3)), (1, 1), settings.cluster_2d
    if "cluster_2d" in settings.explicit and settings.cluster_2d != cluster_2d:
        warnings.warn(f"{settings.where('cluster_2d')} = {settings.cluster_2d} but the model's layout says {cluster_2d}; "
                      "using the layout's (as upstream does)", UpstreamImportWarning, stacklevel=3)
    try:
        return CellLayout(centroids, grid_dim, settings.boundary_margin, bool(cluster_2d))
    except ValueError as e:
        raise UpstreamImportError(f"{settings.where('boundary_margin')}: {e}") from None


def _check_params_layout(cells: UpstreamCells, params: ClusterParams) -> None:
    if params.grid_dim != cells.grid_dim:
        raise UpstreamImportError(f"{params.path}: grid_dim {list(params.grid_dim)} does not match the container's "
                                  f"{list(cells.grid_dim)} ({cells.cell_count} sub-modules)")
    if params.cluster_2d != cells.cluster_2d:
        raise UpstreamImportError(f"{params.path}: cluster_2d {params.cluster_2d} does not match the container's {cells.cluster_2d}")
    if not cells.placeholder_layout and not np.allclose(params.centroids, cells.centroids, rtol=0, atol=_SAME):
        raise UpstreamImportError(f"{params.path}: centroids differ from the container's (largest difference "
                                  f"{np.abs(params.centroids - cells.centroids).max():.3g}); the files belong to different maps")


def _fields(cells: UpstreamCells, settings: TrainingSettings) -> tuple[list[FieldConfig], list[dict[str, torch.Tensor]]]:
    fields, weights = [], []
    for i, (state, name) in enumerate(zip(cells.foreground, cells.cell_names)):
        bands = {k.split(".", 1)[1]: v for k, v in cells.freq_bands.items() if k.split(".", 1)[0] == f"sub_module_{i}"}
        config, w = cell_field(state, name, settings, 3, bands)
        if cells.need_appearance_embedding is not None and cells.need_appearance_embedding != (config.appearance_dim > 0):
            raise UpstreamImportError(f"{cells.source}: attribute 'need_appearance_embedding' is {cells.need_appearance_embedding} "
                                      f"but {name} has {'an' if config.appearance_dim else 'no'} embedding_a")
        if fields and (config.appearance_count, config.appearance_dim) != (fields[0].appearance_count, fields[0].appearance_dim):
            raise UpstreamImportError(
                f"{name}: embedding_a.weight has shape {(config.appearance_count, config.appearance_dim)} but "
                f"{cells.cell_names[0]} has {(fields[0].appearance_count, fields[0].appearance_dim)}; every cell needs one "
                "appearance row per train + val image"
            )
        fields.append(config)
        weights.append(w)
    return fields, weights


def _image_names(path: Path | None, fields: list[FieldConfig], cells: UpstreamCells) -> list[str]:
    rows = fields[0].appearance_count
    if path is None:
        if rows:
            warnings.warn(f"no image_indices.txt given: the {rows} appearance rows are named appearance_0 .. appearance_{rows - 1}, "
                          "which match no dataset image; pass the experiment's image_indices.txt to name them",
                          UpstreamImportWarning, stacklevel=3)
        return [f"appearance_{k}" for k in range(rows)]
    names = read_image_indices(path)
    if fields[0].appearance_dim and len(names) != rows:
        raise UpstreamImportError(f"{path}: names {len(names)} images but {cells.cell_names[0]}.embedding_a.weight has {rows} rows")
    return names


def _sampling(settings: TrainingSettings, normalisation: Normalisation, params: ClusterParams | None,
              config: Path) -> SamplingConfig:
    if settings.ray_altitude_range is None:
        raise UpstreamImportError(
            f"{config}: no ray_altitude_range (the training run's [top, ground] in metres, DRB down coordinate) in the "
            "training config or hparams.txt; the imported map bounds its rays by that slab, so add the value training used"
        )
    if settings.bg_nerf:  # background models were refused before
        warnings.warn(f"{settings.where('bg_nerf')} is on (no 'no_bg_nerf: True') but the model has no background NeRF; "
                      f"importing it foreground-only (far {FOREGROUND_FAR} normalised unless far is set)",
                      UpstreamImportWarning, stacklevel=3)
    if not settings.center_pixels:
        warnings.warn(f"{settings.where('center_pixels')} is off: the cells were trained with rays through pixel corners; "
                      "our renderer casts rays through pixel centres (+0.5), half a pixel away", UpstreamImportWarning, stacklevel=3)
    scale = normalisation.pose_scale_factor
    near = settings.near / scale
    far = FOREGROUND_FAR if settings.far is None else settings.far / scale
    altitude = tuple(float(normalisation.altitude_to_normalised(a)) for a in settings.ray_altitude_range)
    try:
        sampling = SamplingConfig(settings.coarse_samples, settings.fine_samples, near, far, altitude)
    except ValueError as e:
        sources = ", ".join(sorted(set(settings.origin.values())))
        raise UpstreamImportError(f"{sources}: near {settings.near} m, far {settings.far} m, ray_altitude_range "
                                  f"{list(settings.ray_altitude_range)} m, samples {settings.coarse_samples} + {settings.fine_samples}: {e}") from None
    if params is not None:
        for key, ours, theirs in (("near", near, params.near), ("far", far, params.far), ("ray_altitude_range", altitude, params.altitude_range)):
            if theirs is not None and not np.allclose(ours, theirs, rtol=0, atol=_SAME):
                warnings.warn(f"{params.path}: {key} = {np.round(theirs, 6).tolist()} (normalised) but the training options give "
                              f"{np.round(ours, 6).tolist()}; the cluster masks were built with other bounds; rendering uses "
                              "the training options'", UpstreamImportWarning, stacklevel=3)
    return sampling


def _load_field(config: FieldConfig, weights: dict[str, torch.Tensor]) -> MegaNeRFField:
    with torch.device("meta"):  # no random init: the file's tensors become the parameters
        field = MegaNeRFField(config)
    field.load_state_dict(weights, strict=True, assign=True)
    return field
