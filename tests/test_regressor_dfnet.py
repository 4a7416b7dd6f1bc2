"""DFNet import: layout keys, the 3x4 -> contract conversion (hand-computed and vs SVD), key/shape
errors, and the exported ONNX vs torch (random weights in the upstream layout)."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import torch

from latitude_edge.dataset.metadata import coordinates_dict
from latitude_edge.frames import Normalisation
from latitude_edge.geometry import quat_to_matrix, so3_exp
from latitude_edge.prior import PosePrior
from latitude_export.cli import main as export_main
from latitude_export.regressor.dfnet import (
    DFNetLayout, closest_rotation_quaternion, dfnet_prior, load_dfnet_state_dict, raw_pose_to_contract,
)

from regressor_fixtures import one_torch_thread  # noqa: F401 (autouse fixture)

ORIGIN = (-40.0, 5.0, -5.0)


def _svd_projection(m: torch.Tensor) -> torch.Tensor:
    """Reference: U diag(1, 1, det(U V^T)) V^T."""
    u, _, vh = torch.linalg.svd(m.double())
    d = torch.det(u @ vh)
    return u @ torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], -1)) @ vh


def test_layout_has_the_upstream_keys():
    with torch.device("meta"):
        keys = set(DFNetLayout(adaptation_layers=True).state_dict())
    encoder = {f"encoder.{i}.{p}" for i in (0, 2, 5, 7, 10, 12, 14, 17, 19, 21, 24, 26, 28) for p in ("weight", "bias")}
    adapt = {f"adaptation_layers.adapt_layer_{i}.{j}.{p}" for i in range(3) for j in (0, 2) for p in ("weight", "bias")}
    adapt |= {f"adaptation_layers.adapt_layer_{i}.3.{p}" for i in range(3)
              for p in ("weight", "bias", "running_mean", "running_var", "num_batches_tracked")}
    assert keys == encoder | adapt | {"fc_pose.weight", "fc_pose.bias"}


def test_conversion_hand_computed():
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    scaled_rz30 = [[3 * c, -3 * s, 0.0, 1.0], [3 * s, 3 * c, 0.0, 2.0], [0.0, 0.0, 3.0, 3.0]]
    reflection = [[2.0, 0.0, 0.0, 0.5], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, -0.5, 0.0]]
    raw = torch.tensor([scaled_rz30, reflection]).reshape(2, 12)
    position, q = raw_pose_to_contract(raw, torch.tensor([10.0, 20.0, 30.0]))
    torch.testing.assert_close(position, torch.tensor([[11.0, 22.0, 33.0], [10.5, 20.0, 30.0]]))
    # a scaled rotation projects to the rotation itself: 30 degrees about z
    torch.testing.assert_close(q[0], torch.tensor([math.cos(math.radians(15)), 0.0, 0.0, math.sin(math.radians(15))]))
    # diag(2, 1, -0.5): U V^T = diag(1, 1, -1) is a reflection; the det fix flips the weakest axis -> identity
    torch.testing.assert_close(q[1], torch.tensor([1.0, 0.0, 0.0, 0.0]))


def test_closest_rotation_matches_the_svd_projection():
    g = torch.Generator().manual_seed(0)
    noisy = so3_exp(torch.randn(200, 3, generator=g)) + 0.1 * torch.randn(200, 3, 3, generator=g)
    arbitrary = torch.randn(200, 3, 3, generator=g)
    for m in (noisy, arbitrary):
        q = closest_rotation_quaternion(m)
        assert (q[:, 0] >= 0).all()
        torch.testing.assert_close(quat_to_matrix(q.double()), _svd_projection(m), atol=2e-5, rtol=0)


@pytest.mark.parametrize("state, message", [
    ({"encoder.1.weight": torch.zeros(1)}, r"unexpected key\(s\) \['encoder.1.weight'\]"),
    ({"fc_pose.weight": torch.zeros(12, 256)}, r"key 'fc_pose.weight': expected shape \[12, 512\], got \[12, 256\]"),
    ({"module.fc_pose.weight": torch.zeros(12, 512)}, r"missing key\(s\) \['encoder.0.bias'"),  # prefix stripped
    (torch.zeros(3), "expected a plain DFNet state dict"),
])
def test_bad_state_dicts_are_refused_naming_file_and_key(tmp_path, state, message):
    path = tmp_path / "checkpoint-0001.pt"
    torch.save(state, path)
    with pytest.raises(ValueError, match=message) as info:
        load_dfnet_state_dict(path)
    assert "checkpoint-0001.pt" in str(info.value)


@pytest.fixture(scope="module")
def upstream_files(tmp_path_factory):
    """A random-weight DFNet state dict (with adaptation layers) and a coordinates.pt."""
    d = tmp_path_factory.mktemp("dfnet")
    torch.manual_seed(0)
    layout = DFNetLayout(adaptation_layers=True)
    with torch.no_grad():
        layout.fc_pose.weight.mul_(20.0)  # translations of metres, not millimetres
    torch.save(layout.state_dict(), d / "checkpoint-0651-2.9609.pt")
    torch.save(coordinates_dict(Normalisation(np.array(ORIGIN), 100.0)), d / "coordinates.pt")
    return d, layout.eval()


def test_onnx_command_converts_dfnet_with_parity(upstream_files, tmp_path, capsys):
    d, layout = upstream_files
    out = tmp_path / "dfnet.onnx"
    argv = ["onnx", "--upstream-dfnet", str(d / "checkpoint-0651-2.9609.pt"), "--coordinates", str(d / "coordinates.pt"),
            "--input-size", "32x32", "--out", str(out)]
    assert export_main(argv) == 0
    parity = float(re.search(r"max \|onnx - torch\| = (\S+)", capsys.readouterr().out).group(1))
    assert parity <= 1e-4
    # the onboard prior against the upstream convention computed independently (SVD, + origin)
    frame = np.random.default_rng(1).random((32, 32, 3)).astype(np.float32)
    est = PosePrior(out).predict(frame)
    with torch.no_grad():
        raw = layout(torch.from_numpy(frame).permute(2, 0, 1)[None]).reshape(3, 4).double()
    np.testing.assert_allclose(est.position_m, (raw[:, 3] + torch.tensor(ORIGIN, dtype=torch.float64)).numpy(), atol=1e-4)
    np.testing.assert_allclose(est.c2w_metric[:, :3], _svd_projection(raw[None, :, :3])[0].numpy(), atol=1e-4)
    torch_model = dfnet_prior(d / "checkpoint-0651-2.9609.pt", d / "coordinates.pt")
    with torch.no_grad():
        p, _ = torch_model(torch.from_numpy(frame).permute(2, 0, 1)[None])
    np.testing.assert_allclose(est.position_m, p[0].double().numpy(), atol=1e-4)


def test_onnx_command_needs_coordinates_and_size(upstream_files, tmp_path, capsys):
    d, _ = upstream_files
    argv = ["onnx", "--upstream-dfnet", str(d / "checkpoint-0651-2.9609.pt"), "--out", str(tmp_path / "x.onnx")]
    assert export_main(argv) == 2
    assert "--coordinates" in capsys.readouterr().err
