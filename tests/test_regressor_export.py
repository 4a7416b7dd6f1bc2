"""ONNX export of the regressor: contract metadata, torch parity, the onboard prior vs torch, CLI."""

from __future__ import annotations

import numpy as np
import onnx
import pytest
import torch

from latitude_edge.geometry import quat_to_matrix
from latitude_edge.prior import PosePrior, prepare_image
from latitude_export.cli import main as export_main
from latitude_export.regressor.checkpoint import save_checkpoint
from latitude_export.regressor.onnx_export import Parity, ParityError, check_parity

from regressor_fixtures import export_tiny, one_torch_thread, tiny_regressor  # noqa: F401 (autouse fixture)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    return export_tiny(tmp_path_factory.mktemp("export") / "r.onnx")


def test_export_writes_contract_metadata_and_matches_torch(exported):
    model, path = exported
    meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    assert meta["contract"] == "latitude-edge/pose-prior" and meta["contract_version"] == "1"
    assert (meta["input_name"], meta["input_height"], meta["input_width"]) == ("image", "16", "32")
    assert meta["position_frame"] == "map_drb_metric_m" and "normalisation" in meta
    parity = check_parity(model, path, batch=3)
    assert parity.max_abs <= 1e-4


def test_parity_bound_scales_with_the_position_magnitude():
    # fp32 exactness at city scale: 4 ulps at 256 m (1.22e-4 m) pass, the same difference near the origin does not
    assert Parity(2.0**-13, 1e-7, 256.0).within() and not Parity(2.0**-13, 1e-7, 1.0).within()
    assert Parity(2.0**-13, 1e-7, 256.0).position_bound_m() == pytest.approx(1e-4 + 256e-6)
    assert not Parity(1e-5, 2e-4, 256.0).within()  # the quaternion bound stays absolute
    assert "of 256 m, bound 0.000356 m" in Parity(2.0**-13, 1e-7, 256.0).describe()


def test_parity_check_fails_loudly_for_a_different_model(exported):
    _, path = exported
    with pytest.raises(ParityError, match="differs from torch"):
        check_parity(tiny_regressor(seed=1), path)


def test_prior_predict_matches_torch_on_resized_frames(exported):
    model, path = exported
    prior = PosePrior(path)
    frame = np.random.default_rng(0).integers(0, 256, (48, 80, 3), dtype=np.uint8)
    est = prior.predict(frame)
    x = torch.from_numpy(prepare_image(frame, 16, 32)).permute(2, 0, 1)[None]
    with torch.no_grad():
        p, q = model(x)
    np.testing.assert_allclose(est.position_m, p[0].double().numpy(), atol=1e-4)
    np.testing.assert_allclose(est.quaternion_wxyz, q[0].double().numpy(), atol=1e-5)
    np.testing.assert_allclose(est.c2w_metric[:, :3], quat_to_matrix(q[0].double()).numpy(), atol=1e-5)
    np.testing.assert_array_equal(est.c2w_metric[:, 3], est.position_m)
    # the same frame as float in [0, 1] gives the same estimate
    est_f = prior.predict(frame.astype(np.float32) / 255)
    np.testing.assert_allclose(est_f.position_m, est.position_m, atol=1e-4)


def test_onnx_command_exports_a_checkpoint(tmp_path, capsys):
    save_checkpoint(tmp_path / "ckpt" / "regressor", tiny_regressor())
    out = tmp_path / "regressor.onnx"
    assert export_main(["onnx", "--checkpoint", str(tmp_path / "ckpt" / "regressor.safetensors"), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "parity: max |onnx - torch| =" in printed and out.is_file()
    assert PosePrior(out).contract.input_width == 32
    assert export_main(["onnx", "--checkpoint", str(tmp_path / "missing.safetensors"), "--out", str(out)]) == 2
    assert "missing.safetensors" in capsys.readouterr().err
