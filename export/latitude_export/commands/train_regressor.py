"""``latitude-export train-regressor``: train the pose regressor, with NeRF-rendered views."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Sequence
from pathlib import Path

import torch

from latitude_edge.cli_common import UserError, size_argument
from latitude_edge.dataset.reader import ImageRecord, load_dataset
from latitude_edge.maps.description import MapDescription
from latitude_edge.maps.tile_pack import load_map
from latitude_edge.nerf.renderer import MapRenderer

from ..regressor.augmentation import AugmentationConfig, Synthesiser, camera_at_size
from ..regressor.backbones import NORMS
from ..regressor.map_views import MapViewRenderer, check_appearance_rows
from ..regressor.network import HEADS, PoseRegressor, RegressorConfig
from ..regressor.report import write_training_report
from ..regressor.roll_augmentation import RollAugmentation
from ..regressor.train import TrainConfig, load_pose_images, mean_pose, train_regressor

HELP = "Train the pose regressor on a dataset, augmented with views rendered from a Mega-NeRF map."

PROFILES = {"edge": RegressorConfig.edge, "paper": RegressorConfig.paper}



def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options: data, map, output, network, optimisation and augmentation settings."""
    t, a = TrainConfig(), AugmentationConfig()
    parser.add_argument("--data", required=True, type=Path, help="dataset root (upstream Mega-NeRF layout, train + val)")
    parser.add_argument("--map", type=Path, help="tile pack of the Mega-NeRF map (required unless --no-augmentation)")
    parser.add_argument("--out", required=True, type=Path, help="output directory (regressor.*, checkpoints/, report.*)")
    parser.add_argument("--profile", choices=sorted(PROFILES), default="edge", help="network: edge (MobileNet-like) or paper (VGG16)")
    parser.add_argument("--head", choices=HEADS, default="gap",
                        help="pooling before the FC layers: gap (global average) or flatten (keeps the feature map's layout)")
    parser.add_argument("--norm", choices=NORMS, help="normalisation layers of the mobile backbone (edge default: group; "
                        "batch reproduces regressors trained before GroupNorm, see regressor/backbones.py)")
    parser.add_argument("--input-size", type=size_argument, default=(480, 240), metavar="WxH", help="network input size (paper 480x240)")
    parser.add_argument("--epochs", type=int, default=t.epochs)
    parser.add_argument("--batch-size", type=int, default=t.batch_size)
    parser.add_argument("--lr", type=float, default=t.lr, help="initial Adam learning rate")
    parser.add_argument("--lr-final", type=float, default=t.lr_final, help="learning rate at the last step (exponential decay)")
    parser.add_argument("--gamma", type=float, default=t.gamma, help="quaternion weight of the loss (metres per unit chord)")
    parser.add_argument("--beta", type=float, default=t.beta, help="weight of the synthetic-image loss")
    parser.add_argument("--seed", type=int, default=t.seed)
    parser.add_argument("--val-every", type=int, default=t.val_every, metavar="EPOCHS")
    parser.add_argument("--checkpoint-every", type=int, default=t.checkpoint_every, metavar="EPOCHS", help="0: only the best")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--no-augmentation", action="store_true", help="train on the real images only (to measure the effect)")
    parser.add_argument("--roll-deg", type=float, default=0.0, metavar="DEG",
                        help="roll every training image by U(-DEG, DEG) about its optical axis (exact labels; "
                             "180 = every heading for nadir views; 0 = off)")
    g = parser.add_argument_group("augmentation (paper section IV-B)")
    g.add_argument("--aug-height-m", type=float, default=a.height_m, help="rectangle extent along DRB z (back), metres")
    g.add_argument("--aug-width-m", type=float, default=a.width_m, help="rectangle extent along DRB y (right), metres")
    g.add_argument("--aug-theta-deg", type=float, default=a.theta_deg, help="max rotation perturbation per axis, degrees")
    g.add_argument("--aug-views-per-pose", type=int, default=a.views_per_pose)
    g.add_argument("--aug-refresh-every", type=int, default=a.refresh_every, metavar="EPOCHS", help="re-render at epochs 0, k, 2k, ...")
    g.add_argument("--aug-memory-mb", type=float, default=a.memory_budget_bytes / 2**20, help="memory budget of the rendered views, MiB")
    g.add_argument("--aug-render-scale", type=float, default=a.render_scale, help="render at this fraction of the input size, then upsample")


def run(args: argparse.Namespace) -> int:
    """Load data (and map), train, write checkpoints and the report; print a summary."""
    if args.map is None and not args.no_augmentation:
        raise UserError("--map is required unless --no-augmentation is given")
    try:
        train_cfg = TrainConfig(args.epochs, args.batch_size, args.lr, args.lr_final, args.gamma, args.beta, args.seed,
                                args.val_every, args.checkpoint_every)
        aug_cfg = None if args.no_augmentation else AugmentationConfig(
            args.aug_height_m, args.aug_width_m, args.aug_theta_deg, args.aug_views_per_pose, args.aug_refresh_every,
            int(args.aug_memory_mb * 2**20), args.aug_render_scale)
    except ValueError as e:
        raise UserError(str(e)) from None
    torch.set_num_threads(args.threads)
    progress = lambda line: print(line, file=sys.stderr, flush=True)  # noqa: E731
    try:
        loaded_map = None if aug_cfg is None else load_map(args.map)
        # a map with one appearance row per capture group indexes the dataset by its groups
        dataset = load_dataset(args.data, appearance_groups=None if loaded_map is None else loaded_map[0].appearance_groups)
    except ValueError as e:  # TilePackError / DatasetError name the file
        raise UserError(str(e)) from None
    train_records, val_records = dataset.split("train"), dataset.split("val")
    if not train_records:
        raise UserError(f"{args.data}: the train split has no images")
    width, height = args.input_size
    norm = dataset.normalisation
    norm_layers = {} if args.norm is None else {"backbone_norm": args.norm}
    config = PROFILES[args.profile](input_height=height, input_width=width, head=args.head, **norm_layers,
                                    position_origin_m=tuple(float(x) for x in norm.origin_drb), position_scale_m=norm.pose_scale_factor)
    try:
        train = load_pose_images(dataset, train_records, height, width, progress)
        val = load_pose_images(dataset, val_records, height, width, progress) if val_records else None
    except ValueError as e:  # DatasetError names the image file
        raise UserError(str(e)) from None
    synthesiser = None if loaded_map is None else _synthesiser(args.map, loaded_map, aug_cfg, train_records, height, width, args.seed)
    roll = _roll(args.roll_deg, train_records, height, width) if args.roll_deg else None
    torch.manual_seed(args.seed)
    try:
        model = PoseRegressor(config)
    except ValueError as e:  # e.g. --norm group with the VGG16 backbone
        raise UserError(str(e)) from None
    model.init_output(*mean_pose(train))
    args.out.mkdir(parents=True, exist_ok=True)
    result = train_regressor(model, train, val, train_cfg, synthesiser, args.out, progress, roll)
    settings = {"data": str(args.data), "map": None if args.map is None else str(args.map), "profile": args.profile,
                "network": config.to_dict(), "train": dataclasses.asdict(train_cfg),
                "augmentation": None if aug_cfg is None else dataclasses.asdict(aug_cfg),
                "roll_deg": args.roll_deg, "train_images": len(train), "val_images": 0 if val is None else len(val), "threads": args.threads}
    write_training_report(args.out, result, settings)
    summary = f"trained {result.history[-1]['epoch'] + 1} epochs in {result.wall_s:.0f} s"
    if result.best_val is not None:
        v = result.best_val
        summary += (f"; best val (epoch {result.best_epoch + 1}): position {v['position_m_median']:.2f} m median / "
                    f"{v['position_m_mean']:.2f} m mean, rotation {v['rotation_deg_median']:.2f} deg median")
    print(f"{summary} -> {args.out / 'regressor.safetensors'}")
    return 0


def _synthesiser(map_dir: Path, loaded_map: tuple[MapDescription, MapRenderer], config: AugmentationConfig,
                 records: Sequence[ImageRecord], height: int, width: int, seed: int) -> Synthesiser:
    description, renderer = loaded_map
    try:
        check_appearance_rows(description, records, str(map_dir))
        c2w = torch.stack([torch.as_tensor(r.c2w_metric) for r in records])
        return Synthesiser(config, MapViewRenderer(renderer), c2w, [r.camera for r in records],
                           [r.appearance_index for r in records], height, width, seed + 1)
    except ValueError as e:
        raise UserError(str(e)) from None


def _roll(max_deg: float, records: Sequence[ImageRecord], height: int, width: int) -> RollAugmentation:
    """The roll augmentation for the records' common camera at the network input size."""
    camera = records[0].camera
    for r in records:
        if r.camera.intrinsics.tolist() != camera.intrinsics.tolist() or r.camera.has_distortion:
            raise UserError(f"--roll-deg: training image {r.name!r} has other or distorted intrinsics than "
                            f"{records[0].name!r}; the roll augmentation needs one undistorted camera")
    try:
        return RollAugmentation(camera_at_size(camera, width, height), max_deg)
    except ValueError as e:
        raise UserError(str(e)) from None
