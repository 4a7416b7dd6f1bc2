"""Regressor training: the loop (seeded, learns, checkpoints), metric evaluation, and the
``train-regressor`` command end to end on a tiny dataset and a tiny tile-pack map."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from maps_fixtures import C2W_DOWN, TILE_SIZE_M, make_checkpoint
from regressor_fixtures import one_torch_thread  # noqa: F401 (autouse fixture)

from latitude_edge.camera import PinholeCamera
from latitude_edge.geometry import matrix_to_quat, so3_exp
from latitude_export.cli import main as export_main
from latitude_export.dataset_writer import DatasetWriter, normalisation_for_poses
from latitude_export.pack import pack_checkpoint
from latitude_export.regressor.augmentation import AugmentationConfig, Synthesiser
from latitude_export.regressor.checkpoint import load_checkpoint
from latitude_export.regressor.loss import RegressorLoss
from latitude_export.regressor.network import PoseRegressor, RegressorConfig
from latitude_export.regressor.pose_images import PoseImages
from latitude_export.regressor.train import TrainConfig, evaluate, mean_pose, train_regressor

H, W = 16, 32
# BatchNorm: flat images carry their pose in their absolute level, which GroupNorm (the edge
# default) normalises away per image
CONFIG = RegressorConfig.edge(input_height=H, input_width=W, backbone_width=0.125, fc_dims=(32, 32, 16),
                              position_origin_m=(-50.0, 0.0, 0.0), position_scale_m=20.0, backbone_norm="batch")


def _learnable_set(n: int = 16, seed: int = 0) -> PoseImages:
    """Flat images whose red / green levels encode the pose's y / z position."""
    g = torch.Generator().manual_seed(seed)
    yz = torch.rand(n, 2, generator=g) * 2 - 1
    images = torch.zeros(n, H, W, 3, dtype=torch.uint8)
    images[..., :2] = ((yz + 1) * 127).to(torch.uint8)[:, None, None, :]
    positions = torch.cat([torch.full((n, 1), -50.0), 20.0 * yz], 1)
    quaternions = matrix_to_quat(so3_exp(0.1 * torch.randn(n, 3, generator=g))).float()
    return PoseImages(images, positions, quaternions)


class GreyRenderer:
    def __call__(self, camera, c2w_metric, rows, weight):
        return np.full((camera.height, camera.width, 3), 0.5, np.float32)


def _run(out_dir=None, synthesiser=None, epochs=30, batch_size=16):
    train = _learnable_set()
    torch.manual_seed(0)
    model = PoseRegressor(CONFIG)
    model.init_output(*mean_pose(train))
    # whole-set batches: BatchNorm statistics of 4 flat images would hide their levels
    cfg = TrainConfig(epochs=epochs, batch_size=batch_size, lr=3e-3, lr_final=1e-3, gamma=10.0, seed=0, checkpoint_every=10)
    return model, train_regressor(model, train, _learnable_set(6, seed=1), cfg, synthesiser, out_dir)


def test_training_is_seeded_learns_and_writes_checkpoints(tmp_path):
    _, first = _run(tmp_path)
    _, again = _run()
    assert [r["loss"] for r in first.history] == [r["loss"] for r in again.history]
    assert first.history[-1]["loss"] < 0.5 * first.history[0]["loss"]
    assert first.best_epoch is not None and all(r["loss_syn"] == 0 for r in first.history)
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == [
        "epoch_0009.json", "epoch_0009.safetensors", "epoch_0019.json", "epoch_0019.safetensors",
        "epoch_0029.json", "epoch_0029.safetensors"]
    _, doc = load_checkpoint(tmp_path / "regressor")
    assert doc["training"]["epoch"] == first.best_epoch


def test_training_with_synthetic_views_uses_beta_weighted_syn_loss():
    train = _learnable_set()
    c2w = torch.cat([torch.eye(3).expand(len(train), 3, 3), train.positions[..., None]], -1)
    cams = [PinholeCamera(W, H, 20.0, 20.0, W / 2, H / 2)] * len(train)
    synth = Synthesiser(AugmentationConfig(views_per_pose=1, refresh_every=2), GreyRenderer(), c2w, cams, [0], H, W, seed=0)
    _, result = _run(synthesiser=synth, epochs=3, batch_size=4)
    for row in result.history:
        assert row["loss_syn"] > 0
        assert abs(row["loss"] - (row["loss_real"] + 0.8 * row["loss_syn"])) < 1e-3 * row["loss"]
    assert result.render_s > 0


def test_evaluate_reports_metres_and_degrees():
    torch.manual_seed(0)
    model = PoseRegressor(CONFIG)
    with torch.no_grad():
        model.head[-1].weight.zero_()
    q20 = torch.tensor([math.cos(math.radians(10)), 0.0, math.sin(math.radians(10)), 0.0])  # 20 degrees about y
    model.init_output(torch.tensor([-50.0, 3.0, 4.0]), q20)
    data = PoseImages(torch.zeros(2, H, W, 3, dtype=torch.uint8), torch.tensor([[-50.0, 0.0, 0.0], [-50.0, 3.0, 4.0]]),
                      torch.tensor([[1.0, 0.0, 0.0, 0.0]] * 2))
    m = evaluate(model, data, RegressorLoss(gamma=0.0))
    assert abs(m["position_m_mean"] - 2.5) < 1e-5 and abs(m["position_m_p90"] - 4.5) < 1e-5  # errors 5 and 0 m
    assert abs(m["rotation_deg_median"] - 20.0) < 1e-3 and abs(m["loss"] - 2.5) < 1e-5


@pytest.fixture(scope="module")
def tiny_world(tmp_path_factory):
    """3 images (train 000000, 000002; val 000001) over the tiny map of maps_fixtures, and its pack."""
    root = tmp_path_factory.mktemp("world")
    make_checkpoint(root / "ckpt")
    pack_checkpoint(root / "ckpt", root / "pack", TILE_SIZE_M, progress=False)
    poses = np.stack([C2W_DOWN + np.array([0, 0, 0, 0, 0, 0, 0, dy, 0, 0, 0, dz]).reshape(3, 4)
                      for dy, dz in ((-5, 0), (0, 5), (5, -5))])
    writer = DatasetWriter(root / "data", normalisation_for_poses(poses))
    rng = np.random.default_rng(0)
    cam = PinholeCamera(32, 16, 20.0, 20.0, 16.0, 8.0)
    for k, split in enumerate(("train", "val", "train")):
        writer.add(f"{k:06d}", split, cam, poses[k], rng.random((16, 32, 3)).astype(np.float32))
    writer.close()
    return root


def test_train_regressor_command_end_to_end(tiny_world, tmp_path, capsys):
    common = ["train-regressor", "--data", str(tiny_world / "data"), "--input-size", "32x16", "--epochs", "2",
              "--batch-size", "2", "--seed", "3"]
    out = tmp_path / "aug"
    assert export_main(common + ["--map", str(tiny_world / "pack"), "--out", str(out), "--aug-refresh-every", "1",
                                 "--aug-views-per-pose", "2", "--aug-render-scale", "0.5"]) == 0
    assert "best val" in capsys.readouterr().out
    report = json.loads((out / "report.json").read_text())
    assert len(report["history"]) == 2 and all(r["loss_syn"] > 0 for r in report["history"])
    assert report["settings"]["augmentation"]["views_per_pose"] == 2 and report["wall_s"] > 0
    assert "position error (m)" in (out / "report.md").read_text()
    assert (out / "loss.png").read_bytes()[:4] == b"\x89PNG"
    model, _ = load_checkpoint(out / "regressor")
    assert model.config.input_width == 32 and model.config.position_scale_m > 0

    assert model.config.backbone_norm == "group" and model.config.head == "gap"

    plain = tmp_path / "plain"
    assert export_main(common + ["--no-augmentation", "--out", str(plain), "--norm", "batch", "--head", "flatten",
                                 "--roll-deg", "90"]) == 0
    assert all(r["loss_syn"] == 0 for r in json.loads((plain / "report.json").read_text())["history"])
    assert json.loads((plain / "report.json").read_text())["settings"]["roll_deg"] == 90.0
    model, _ = load_checkpoint(plain / "regressor")
    assert model.config.backbone_norm == "batch" and model.config.head == "flatten"
    assert export_main(common + ["--no-augmentation", "--out", str(tmp_path / "y"), "--profile", "paper", "--norm", "group"]) == 2
    assert "backbone_norm" in capsys.readouterr().err
    assert export_main(common + ["--out", str(tmp_path / "x")]) == 2
    assert "--map is required" in capsys.readouterr().err
