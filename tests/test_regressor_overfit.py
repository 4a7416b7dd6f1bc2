"""Sanity check of the whole regressor set-up (issue 5): with the demo's real settings (edge
backbone, the survey's position scaling, gamma 250, random headings, metric loss), the network
must memorise a handful of images to well under a metre. A set-up bug (targets paired with the
wrong images, a position scaling or quaternion-convention mistake, a loss that drowns the
position term, BatchNorm left in the wrong mode) makes this fail."""

from __future__ import annotations

import math

import torch
from regressor_fixtures import one_torch_thread  # noqa: F401 (autouse fixture)

from latitude_edge.geometry import euler321_to_matrix, matrix_to_quat
from latitude_export.regressor.network import PoseRegressor, RegressorConfig
from latitude_export.regressor.pose_images import PoseImages
from latitude_export.regressor.train import TrainConfig, evaluate, mean_pose, train_regressor
from latitude_export.regressor.loss import RegressorLoss

H, W, N = 32, 64, 8
# the seed-0 survey's normalisation (runs/survey-seed0): metres around a ~169 m scale
ORIGIN_M, SCALE_M = (-64.9, -0.24, 0.03), 169.14


def _survey_like_set(head: str) -> tuple[PoseRegressor, PoseImages]:
    """N random-texture images at nadir poses: random positions over +-150 m (45-85 m altitude)
    and random headings; the regressor with the demo's settings at a small input and width."""
    g = torch.Generator().manual_seed(0)
    coarse = torch.rand(N, 3, H // 8, W // 8, generator=g)
    images = torch.nn.functional.interpolate(coarse, size=(H, W), mode="bilinear", align_corners=False)
    images = (images * 255).round().to(torch.uint8).permute(0, 2, 3, 1).contiguous()
    yz = (torch.rand(N, 2, generator=g) * 2 - 1) * 150.0
    altitude = 45.0 + 40.0 * torch.rand(N, 1, generator=g)
    positions = torch.cat([-altitude, yz], 1)
    heading = (torch.rand(N, generator=g) * 2 - 1) * math.pi
    # nadir camera (looks down +x DRB, up = -z): a roll about DRB x is a heading change
    nadir = torch.tensor([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]], dtype=torch.float64)
    r = euler321_to_matrix(torch.stack([heading.double(), torch.zeros(N, dtype=torch.float64),
                                        torch.zeros(N, dtype=torch.float64)], -1)) @ nadir
    data = PoseImages(images, positions, matrix_to_quat(r).float())
    config = RegressorConfig.edge(input_height=H, input_width=W, backbone_width=0.25, fc_dims=(128, 64, 32),
                                  position_origin_m=ORIGIN_M, position_scale_m=SCALE_M, head=head)
    torch.manual_seed(0)
    model = PoseRegressor(config)
    model.init_output(*mean_pose(data))
    return model, data


def test_memorises_a_few_survey_like_images_to_under_a_metre():
    model, data = _survey_like_set("gap")  # the edge profile: GroupNorm
    loss = RegressorLoss(gamma=250.0)
    before = evaluate(model, data, loss)
    # whole-set batches, so the BatchNorm running statistics converge to the batch statistics
    cfg = TrainConfig(epochs=300, batch_size=N, lr=3e-3, lr_final=3e-4, gamma=250.0, seed=0, val_every=300)
    train_regressor(model, data, None, cfg)
    after = evaluate(model, data, loss)  # eval mode, as exported
    assert before["position_m_mean"] > 50.0
    assert after["position_m_mean"] < 1.0, after
    assert after["rotation_deg_mean"] < 1.0, after
