"""Regressor backbones, network outputs, config and checkpoint round trips."""

from __future__ import annotations

import json

import pytest
import torch
from torch import nn

from latitude_export.regressor.backbones import build_backbone, mobile_features, vgg16_features
from latitude_export.regressor.checkpoint import load_checkpoint, save_checkpoint
from latitude_export.regressor.network import PoseRegressor, RegressorConfig

TINY = dict(input_height=16, input_width=32, backbone_width=0.125, fc_dims=(16, 16, 8))


def test_vgg16_layer_indices_match_torchvision_and_dfnet():
    features = vgg16_features()
    assert len(features) == 31
    convs = [i for i, m in enumerate(features) if isinstance(m, nn.Conv2d)]
    pools = [i for i, m in enumerate(features) if isinstance(m, nn.MaxPool2d)]
    assert convs == [0, 2, 5, 7, 10, 12, 14, 17, 19, 21, 24, 26, 28]
    assert pools == [4, 9, 16, 23, 30]
    assert features[0].weight.shape == (64, 3, 3, 3) and features[28].weight.shape == (512, 512, 3, 3)
    assert sum(p.numel() for p in features.parameters()) == 14_714_688  # torchvision vgg16().features


def test_mobile_backbone_width_and_stride():
    f, channels = build_backbone("mobile", 0.25)
    assert channels == 256
    assert f(torch.zeros(1, 3, 64, 96)).shape == (1, 256, 2, 3)
    with pytest.raises(ValueError, match="width"):
        mobile_features(0.0)
    with pytest.raises(ValueError, match="backbone"):
        build_backbone("resnet", 1.0)
    with pytest.raises(ValueError, match="backbone_width"):
        build_backbone("vgg16", 0.5)


def test_norm_option_and_batch_independence():
    f, _ = build_backbone("mobile", 0.125, "group")
    assert any(isinstance(m, nn.GroupNorm) for m in f) and not any(isinstance(m, nn.BatchNorm2d) for m in f)
    assert RegressorConfig.edge().backbone_norm == "group" and RegressorConfig.paper().backbone_norm == "batch"
    torch.manual_seed(0)
    model = PoseRegressor(RegressorConfig.edge(**TINY))  # train mode: GroupNorm output ignores batch-mates
    x = torch.rand(4, 3, 16, 32)
    torch.testing.assert_close(model(x)[0][:1], model(x[:1])[0])
    with pytest.raises(ValueError, match="backbone norm"):
        mobile_features(0.5, "layer")
    with pytest.raises(ValueError, match="backbone_norm"):
        build_backbone("vgg16", 1.0, "group")


def test_flatten_head_keeps_the_feature_map_and_leaves_batchnorm_alone():
    torch.manual_seed(0)
    model = PoseRegressor(RegressorConfig.edge(head="flatten", backbone_norm="batch", **TINY))
    channels = model.backbone[-3].out_channels
    assert model.head[0].in_features == channels  # 16 x 32 input: a 1 x 1 feature map
    wide = PoseRegressor(RegressorConfig.edge(head="flatten", **{**TINY, "input_height": 64, "input_width": 128}))
    assert wide.head[0].in_features == channels * 2 * 4
    assert all(float(m.running_mean.abs().max()) == 0.0 for m in model.modules() if isinstance(m, nn.BatchNorm2d))
    p, q = wide.eval()(torch.rand(3, 3, 64, 128))
    assert p.shape == (3, 3) and q.shape == (3, 4)
    with pytest.raises(ValueError, match="regressor.head"):
        RegressorConfig(head="max")


def test_outputs_are_metric_position_and_canonical_unit_quaternion():
    torch.manual_seed(0)
    cfg = RegressorConfig.edge(position_origin_m=(10.0, -20.0, 30.0), position_scale_m=50.0, **TINY)
    model = PoseRegressor(cfg).eval()
    assert len([m for m in model.head if isinstance(m, nn.Linear)]) == 4
    x = torch.rand(5, 3, 16, 32)
    p, q = model(x)
    assert p.shape == (5, 3) and q.shape == (5, 4)
    torch.testing.assert_close(q.norm(dim=-1), torch.ones(5))
    assert (q[:, 0] >= 0).all()
    # position = origin + scale * head output
    raw = model.head(model.backbone((x - model.mean) / model.std).mean(dim=(2, 3)))
    torch.testing.assert_close(p, torch.tensor([10.0, -20.0, 30.0]) + 50.0 * raw[:, :3])


def test_init_output_starts_at_given_pose():
    torch.manual_seed(0)
    model = PoseRegressor(RegressorConfig.edge(position_origin_m=(1.0, 2.0, 3.0), position_scale_m=100.0, **TINY)).eval()
    with torch.no_grad():
        model.head[-1].weight.zero_()
    model.init_output(torch.tensor([-50.0, 20.0, 7.0]), torch.tensor([-1.0, 0.0, 0.0, 1.0]))
    p, q = model(torch.rand(2, 3, 16, 32))
    torch.testing.assert_close(p, torch.tensor([[-50.0, 20.0, 7.0]] * 2))
    torch.testing.assert_close(q, torch.tensor([[0.5**0.5, 0.0, 0.0, -(0.5**0.5)]] * 2))  # w >= 0 after canonicalising


def test_config_round_trip_and_errors():
    cfg = RegressorConfig.paper(input_height=24, input_width=48)
    assert cfg.backbone == "vgg16"
    assert RegressorConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    with pytest.raises(ValueError, match="missing key"):
        RegressorConfig.from_dict({"backbone": "vgg16"})
    # documents written before ``head`` / ``backbone_norm`` existed: GAP and BatchNorm
    legacy = {k: v for k, v in cfg.to_dict().items() if k not in ("head", "backbone_norm")}
    assert RegressorConfig.from_dict(legacy) == cfg
    with pytest.raises(ValueError, match="unknown key"):
        RegressorConfig.from_dict({**cfg.to_dict(), "dropout": 0.5})
    with pytest.raises(ValueError, match="input_height"):
        RegressorConfig(input_height=0)


def test_checkpoint_round_trip_and_bad_files(tmp_path):
    torch.manual_seed(1)
    model = PoseRegressor(RegressorConfig.edge(**TINY)).eval()
    weights = save_checkpoint(tmp_path / "reg", model, {"epoch": 3})
    loaded, doc = load_checkpoint(weights)
    assert doc["training"] == {"epoch": 3} and loaded.config == model.config
    x = torch.rand(2, 3, 16, 32)
    assert torch.equal(loaded(x)[0], model(x)[0])
    doc_path = tmp_path / "reg.json"
    bad = json.loads(doc_path.read_text())
    bad["config"]["fc_dims"] = [8, 8, 8]
    doc_path.write_text(json.dumps(bad))
    with pytest.raises(ValueError, match=r"reg\.safetensors: tensor 'head.0.weight' has shape"):
        load_checkpoint(tmp_path / "reg")
    doc_path.write_text(json.dumps({"format": "something"}))
    with pytest.raises(ValueError, match="reg.json: expected 'format'"):
        load_checkpoint(tmp_path / "reg.json")
    with pytest.raises(FileNotFoundError, match="nothing.safetensors"):
        load_checkpoint(tmp_path / "nothing")
