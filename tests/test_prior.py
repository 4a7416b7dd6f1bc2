"""The onboard prior: metadata contract validation, input handling, no torch on this path, bench."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import onnx
import pytest

from latitude_edge.cli import main as edge_main
from latitude_edge.prior import PosePrior, PriorContractError, prepare_image, quaternion_to_rotation

from regressor_fixtures import export_tiny


@pytest.fixture(scope="module")
def tiny_onnx(tmp_path_factory):
    return export_tiny(tmp_path_factory.mktemp("prior") / "tiny.onnx")[1]


def _with_metadata(src, dst, **changes):
    proto = onnx.load(str(src))
    meta = {p.key: p.value for p in proto.metadata_props}
    for k, v in changes.items():
        if v is None:
            meta.pop(k)
        else:
            meta[k] = v
    del proto.metadata_props[:]
    for k, v in meta.items():
        proto.metadata_props.add(key=k, value=v)
    onnx.save(proto, str(dst))
    return dst


@pytest.mark.parametrize("changes, message", [
    ({"contract": None}, "metadata key 'contract' is missing"),
    ({"contract": "someone-else"}, "metadata key 'contract': expected 'latitude-edge/pose-prior', got 'someone-else'"),
    ({"contract_version": "2"}, "metadata key 'contract_version': expected '1', got '2'"),
    ({"position_frame": "ned"}, "metadata key 'position_frame'"),
    ({"rotation": None}, "metadata key 'rotation' is missing"),
    ({"input_height": "tall"}, "metadata key 'input_height': expected a positive integer, got 'tall'"),
    ({"input_width": None}, "metadata key 'input_width' is missing"),
    ({"normalisation": '{"mean": [0, 0]}'}, "metadata key 'normalisation'"),
    ({"input_width": "33"}, r"expected shape \[N, 3, 16, 33\]"),
])
def test_contract_errors_name_file_and_key(tiny_onnx, tmp_path, changes, message):
    bad = _with_metadata(tiny_onnx, tmp_path / "bad.onnx", **changes)
    with pytest.raises(PriorContractError, match=message) as info:
        PosePrior(bad)
    assert "bad.onnx" in str(info.value)


def test_missing_output_and_unreadable_file(tiny_onnx, tmp_path):
    proto = onnx.load(str(tiny_onnx))
    for node in proto.graph.node:
        node.output[:] = ["rotation" if o == "quaternion" else o for o in node.output]
    for out in proto.graph.output:
        if out.name == "quaternion":
            out.name = "rotation"
    onnx.save(proto, str(tmp_path / "renamed.onnx"))
    with pytest.raises(PriorContractError, match="expected an output 'quaternion'"):
        PosePrior(tmp_path / "renamed.onnx")
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    with pytest.raises(PriorContractError, match="junk.onnx: not a loadable ONNX model"):
        PosePrior(tmp_path / "junk.onnx")
    with pytest.raises(FileNotFoundError, match="absent.onnx"):
        PosePrior(tmp_path / "absent.onnx")


def test_prepare_image_resizes_and_refuses_bad_input():
    rgb = np.random.default_rng(0).random((40, 60, 3)).astype(np.float32)
    out = prepare_image(rgb, 20, 30)
    assert out.shape == (20, 30, 3) and out.dtype == np.float32
    np.testing.assert_allclose(out[0, 0], rgb[:2, :2].mean((0, 1)), atol=1e-6)  # INTER_AREA = 2x2 box mean
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        prepare_image(rgb[..., :2], 20, 30)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        prepare_image(rgb * 255, 20, 30)
    with pytest.raises(ValueError, match="dtype"):
        prepare_image(rgb.astype(np.int16), 20, 30)


def test_quaternion_to_rotation_is_a_proper_rotation():
    r = quaternion_to_rotation(np.array([0.3, -0.5, 0.2, 0.7]))
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert abs(np.linalg.det(r) - 1) < 1e-12
    np.testing.assert_allclose(quaternion_to_rotation(np.array([np.cos(0.25), 0, 0, np.sin(0.25)]))[:2, :2],
                               [[np.cos(0.5), -np.sin(0.5)], [np.sin(0.5), np.cos(0.5)]], atol=1e-12)


def test_prior_path_does_not_import_torch():
    code = "import sys, latitude_edge.prior; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_bench_prior_writes_json_and_markdown(tiny_onnx, tmp_path, capsys):
    report = tmp_path / "bench"
    argv = ["bench", "prior", "--model", str(tiny_onnx), "--runs", "4", "--warmup", "1", "--frame-size", "64x48", "--report", str(report)]
    assert edge_main(argv) == 0
    doc = json.loads((report / "bench_prior.json").read_text())
    for stage in ("predict", "inference"):
        s = doc["timings"][stage]
        assert s["runs"] == 4 and 0 < s["min_ms"] <= s["p50_ms"] <= s["p99_ms"] <= s["max_ms"]
    assert "| predict | 4 |" in (report / "bench_prior.md").read_text()
    assert "p99 (ms)" in capsys.readouterr().out
    assert edge_main(["bench", "prior", "--model", str(tmp_path / "none.onnx")]) == 2
