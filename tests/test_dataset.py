"""Dataset reader and writer: round trip, appearance indices, side data, malformed input."""

from __future__ import annotations

import datetime
import io
import json
import math
import shutil
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from latitude_edge.camera import PinholeCamera
from latitude_edge.dataset import DatasetError, SideInfo, load_dataset
from latitude_edge.dataset.image_files import image_size
from latitude_edge.frames import GeoReference, Normalisation
from latitude_export.dataset_writer import DatasetWriter, normalisation_for_poses
from latitude_export.survey import camera_rotation

CAM = PinholeCamera(16, 8, 11.0, 11.5, 8.2, 3.9, (0.01, -0.002, 0.0, 0.0))
GEO = GeoReference(47.3769, 8.5417, 408.0)


def _poses(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = np.zeros((n, 3, 4))
    for i in range(n):
        out[i, :, :3] = camera_rotation(rng.uniform(0, 2 * math.pi), rng.uniform(0, 0.8))
        out[i, :, 3] = [-rng.uniform(40, 90), rng.uniform(-100, 100), rng.uniform(-80, 80)]
    return out


def _images(n: int, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    rgb = rng.random((n, CAM.height, CAM.width, 3)).astype(np.float32)
    depth = rng.uniform(10, 200, (n, CAM.height, CAM.width)).astype(np.float32)
    depth[:, 0, :3] = np.inf  # sky
    return rgb, depth


def _write(root: Path, names: dict[str, list[str]], side: bool = True,
           groups: dict[str, str] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Write a dataset with the given {split: [stems]} (and capture ``groups`` {stem: group} into
    the side file) and return (poses, rgbs, depths) in that order."""
    flat = [(split, n) for split, ns in names.items() for n in ns]
    poses = _poses(len(flat))
    rgbs, depths = _images(len(flat))
    info = SideInfo(geo_reference=GEO, city_seed=3, city_preset="small", ray_altitude_range_m=(-60.0, 2.0), has_depth=True) if side else None
    w = DatasetWriter(root, normalisation_for_poses(poses), info)
    for i, (split, n) in enumerate(flat):
        w.add(n, split, CAM, poses[i], rgbs[i], depths[i] if side else None,
              {"exposure": 1.0 + i} if side else None, f"DJI_{i:04d}.JPG", None if groups is None else groups.get(n))
    w.close()
    return poses, rgbs, depths


def test_round_trip_poses_intrinsics_depth_side(tmp_path):
    poses, rgbs, depths = _write(tmp_path, {"train": ["000000", "000001", "000003"], "val": ["000002"]})
    ds = load_dataset(tmp_path)
    assert [r.name for r in ds] == ["000000", "000001", "000003", "000002"]
    assert [r.split for r in ds] == ["train"] * 3 + ["val"]
    assert [r.appearance_index for r in ds] == [0, 1, 3, 2] and ds.appearance_count == 4
    for r, i in zip(ds, [0, 1, 2, 3]):
        assert np.abs(r.c2w_metric - poses[i]).max() < 1e-6 * ds.normalisation.pose_scale_factor  # float32 storage
        assert (r.camera.width, r.camera.height) == (CAM.width, CAM.height)
        assert np.allclose(r.camera.intrinsics, CAM.intrinsics, rtol=1e-7)
        assert np.allclose(r.camera.distortion, CAM.distortion, rtol=1e-6)
        assert np.array_equal(ds.load_depth(r), depths[i])
        assert np.abs(ds.load_rgb(r) - rgbs[i]).max() <= 0.5 / 255 + 1e-6
        assert r.lighting == {"exposure": 1.0 + i}
        assert r.original_name == f"DJI_{i:04d}.JPG"
        assert r.mask_path is None and ds.load_mask(r) is None
    assert ds.geo_reference.to_dict() == GEO.to_dict()
    assert ds.ray_altitude_range_m == (-60.0, 2.0)
    assert (ds.side.city_seed, ds.side.city_preset, ds.side.kind) == (3, "small", "survey")
    assert np.isinf(ds.load_depth(ds.records[0])[0, :3]).all()


def test_written_files_use_upstream_keys_and_dtypes(tmp_path):
    poses, _, _ = _write(tmp_path, {"train": ["a"], "val": ["b"]})
    meta = torch.load(tmp_path / "train" / "metadata" / "a.pt", weights_only=True)
    assert set(meta) == {"H", "W", "c2w", "intrinsics", "distortion"}
    assert type(meta["H"]) is int and type(meta["W"]) is int and (meta["H"], meta["W"]) == (8, 16)
    assert meta["c2w"].dtype == torch.float32 and meta["c2w"].shape == (3, 4)
    assert meta["intrinsics"].dtype == torch.float32 and meta["intrinsics"].tolist() == pytest.approx([11.0, 11.5, 8.2, 3.9])
    assert meta["distortion"].dtype == torch.float32 and meta["distortion"].shape == (4,)
    coords = torch.load(tmp_path / "coordinates.pt", weights_only=True)
    assert coords["origin_drb"].dtype == torch.float32 and type(coords["pose_scale_factor"]) is float
    norm = Normalisation(coords["origin_drb"].numpy(), coords["pose_scale_factor"])
    assert np.allclose(norm.origin_drb, (poses[:, :, 3].min(0) + poses[:, :, 3].max(0)) / 2, atol=1e-4)
    for split, n in (("train", "a"), ("val", "b")):
        c2w = torch.load(tmp_path / split / "metadata" / f"{n}.pt", weights_only=True)["c2w"]
        assert c2w.abs().max() <= 1.0
    assert (tmp_path / "mappings.txt").read_text() == "DJI_0000.JPG,a.pt\nDJI_0001.JPG,b.pt\n"
    side = json.loads((tmp_path / "latitude.json").read_text())
    assert side["version"] == 1 and side["depth"]["unit"] == "m" and set(side["lighting"]) == {"a", "b"}


def test_normalisation_puts_every_entry_in_unit_box():
    poses = _poses(50, seed=4)
    norm = normalisation_for_poses(poses)
    normalised = norm.pose_to_normalised(poses)
    assert np.abs(normalised).max() <= 1.0
    assert np.abs(normalised[:, :, 3]).max() > 0.9  # tight, not arbitrarily large
    assert np.array_equal(norm.origin_drb, norm.origin_drb.astype(np.float32).astype(np.float64))
    far = normalisation_for_poses(poses, ray_reach_m=1000.0)  # long rays must fit upstream's far = 2
    assert far.pose_scale_factor == pytest.approx(1.05 * 500.0) and np.array_equal(far.origin_drb, norm.origin_drb)
    assert normalisation_for_poses(poses, ray_reach_m=1.0).pose_scale_factor == norm.pose_scale_factor


def test_appearance_index_is_position_in_sorted_train_val_union(tmp_path):
    _write(tmp_path, {"train": ["b", "d", "a10"], "val": ["a2", "c"]})
    expected = {n: i for i, n in enumerate(sorted(["b.pt", "d.pt", "a10.pt", "a2.pt", "c.pt"]))}
    for splits in (("train", "val"), ("val",), ("train",), ("val", "train")):
        ds = load_dataset(tmp_path, splits)
        assert ds.appearance_count == 5
        assert {r.name: r.appearance_index for r in ds} == {r.name: expected[r.name + ".pt"] for r in ds}
        assert [r.split for r in ds] == sorted((r.split for r in ds), key=splits.index)
    assert [r.name for r in load_dataset(tmp_path, ("train",))] == ["a10", "b", "d"]


def test_appearance_groups_give_one_row_per_capture_group(tmp_path):
    groups = {"b": "line-2", "d": "line-1", "a10": "line-2", "a2": "line-1", "c": "line-3", "t": "line-9"}
    _write(tmp_path, {"train": ["b", "d", "a10"], "val": ["a2", "c"]}, groups=groups)
    side = SideInfo.read(tmp_path / "latitude.json")
    assert side.capture_groups == {k: v for k, v in groups.items() if k != "t"}
    for splits in (("train", "val"), ("val",)):
        ds = load_dataset(tmp_path, splits, appearance_groups=side.capture_groups)
        assert ds.appearance_names == ("line-1", "line-2", "line-3") and ds.appearance_count == 3
        assert {r.name: r.appearance_index for r in ds} == {r.name: int(groups[r.name][-1]) - 1 for r in ds}
        assert ds.appearance_groups == side.capture_groups  # train and val images only, whichever split is loaded
    per_image = load_dataset(tmp_path)
    assert per_image.appearance_names == ("a10", "a2", "b", "c", "d") and per_image.appearance_groups == {}
    with pytest.raises(DatasetError, match=r"appearance groups name no capture group for image\(s\) \['c'\]"):
        load_dataset(tmp_path, appearance_groups={k: v for k, v in groups.items() if k != "c"})


def test_malformed_capture_groups_are_refused(tmp_path):
    _write(tmp_path, {"train": ["a"], "val": ["b"]})
    side = json.loads((tmp_path / "latitude.json").read_text())
    side["capture_groups"] = {"a": ""}
    (tmp_path / "latitude.json").write_text(json.dumps(side))
    with pytest.raises(DatasetError, match=r"latitude.json: capture_groups: expected an object \{image stem: non-empty group name\}"):
        load_dataset(tmp_path)
    with pytest.raises(ValueError, match="capture_group must be a non-empty string"):
        DatasetWriter(tmp_path / "new", normalisation_for_poses(_poses(1)), SideInfo()).add(
            "x", "train", CAM, _poses(1)[0], _images(1)[0][0], capture_group="")


def test_test_split_has_no_appearance_rows(tmp_path):
    _write(tmp_path, {"test": ["000000", "000001"]})
    ds = load_dataset(tmp_path, ("test",))
    assert [r.appearance_index for r in ds] == [None, None] and ds.appearance_count == 0
    with pytest.raises(DatasetError, match="train/metadata"):
        load_dataset(tmp_path)


def test_plain_upstream_dataset_without_side_file_and_with_jpg(tmp_path):
    _write(tmp_path, {"train": ["x"], "val": ["y"]}, side=False)
    png = tmp_path / "val" / "rgbs" / "y.png"
    cv2.imwrite(str(tmp_path / "val" / "rgbs" / "y.JPG"), cv2.imread(str(png)), [cv2.IMWRITE_JPEG_QUALITY, 95])
    png.unlink()
    assert not (tmp_path / "latitude.json").exists()
    ds = load_dataset(tmp_path)
    r = ds.record("y")
    assert r.rgb_path.name == "y.JPG" and image_size(r.rgb_path) == (16, 8)
    assert ds.load_rgb(r).shape == (8, 16, 3)
    assert ds.side is None and ds.geo_reference is None and ds.ray_altitude_range_m is None
    assert r.depth_path is None and r.lighting is None
    with pytest.raises(DatasetError, match="no depth"):
        ds.load_depth(r)


def test_mask_is_read_from_upstream_zip(tmp_path):
    _write(tmp_path, {"train": ["m"], "val": ["n"]})
    keep = torch.zeros(8, 16, dtype=torch.bool)
    keep[2:5, 3:9] = True
    buf = io.BytesIO()
    torch.save(keep, buf)
    (tmp_path / "masks").mkdir()
    with zipfile.ZipFile(tmp_path / "masks" / "m.pt", "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("m.pt", buf.getvalue())
    ds = load_dataset(tmp_path)
    assert np.array_equal(ds.load_mask(ds.record("m")), keep.numpy())
    assert ds.record("n").mask_path is None


def test_size_mismatch_refused_by_default_and_resized_on_request(tmp_path):
    _write(tmp_path, {"train": ["p"], "val": ["q"]})
    path = tmp_path / "train" / "rgbs" / "p.png"
    cv2.imwrite(str(path), np.full((16, 32, 3), 200, np.uint8))
    with pytest.raises(DatasetError, match=r"p\.png: image is 32x16 but its metadata says W x H = 16x8"):
        load_dataset(tmp_path)
    ds = load_dataset(tmp_path, resize_mismatched=True)
    rgb = ds.load_rgb(ds.record("p"))
    assert rgb.shape == (8, 16, 3) and np.allclose(rgb, 200 / 255, atol=1e-6)


def _edit_metadata(root: Path, split: str, name: str, **changes) -> None:
    path = root / split / "metadata" / f"{name}.pt"
    meta = torch.load(path, weights_only=True)
    for k, v in changes.items():
        if v is None:
            del meta[k]
        else:
            meta[k] = v
    torch.save(meta, path)


def _eye_c2w() -> torch.Tensor:
    c2w = torch.zeros(3, 4)
    c2w[:, :3] = torch.eye(3)
    return c2w


def _bad_4x4(root):
    _edit_metadata(root, "train", "000000", c2w=torch.eye(4))


def _bad_nonfinite(root):
    c2w = _eye_c2w()
    c2w[1, 3] = float("nan")
    _edit_metadata(root, "train", "000000", c2w=c2w)


def _bad_rotation(root):
    c2w = _eye_c2w()
    c2w[0, 0] = 1.2
    _edit_metadata(root, "train", "000000", c2w=c2w)


def _bad_reflection(root):
    c2w = _eye_c2w()
    c2w[2, 2] = -1.0
    _edit_metadata(root, "train", "000000", c2w=c2w)


def _coords(root, **changes):
    d = torch.load(root / "coordinates.pt", weights_only=True)
    for k, v in changes.items():
        d.pop(k) if v is None else d.__setitem__(k, v)
    torch.save(d, root / "coordinates.pt")


MALFORMED = {
    "missing split": (lambda r: shutil.rmtree(r / "val"), r"val/metadata: split directory not found"),
    "missing coordinates": (lambda r: (r / "coordinates.pt").unlink(), r"coordinates\.pt: file not found"),
    "coordinates key": (lambda r: _coords(r, pose_scale_factor=None), r"coordinates\.pt: missing key\(s\) \['pose_scale_factor'\]"),
    "coordinates scale": (lambda r: _coords(r, pose_scale_factor=-2.0), r"coordinates\.pt: key 'pose_scale_factor': expected one positive"),
    "c2w 4x4": (_bad_4x4, r"000000\.pt: key 'c2w': expected shape \(3, 4\).*got \(4, 4\)"),
    "c2w non-finite": (_bad_nonfinite, r"000000\.pt: key 'c2w': expected finite"),
    "rotation not orthonormal": (_bad_rotation, r"000000\.pt: key 'c2w': rotation part is not orthonormal"),
    "rotation reflection": (_bad_reflection, r"000000\.pt: key 'c2w': rotation part is not orthonormal with det \+1"),
    "intrinsics nan": (lambda r: _edit_metadata(r, "val", "000002", intrinsics=torch.tensor([11.0, float("nan"), 8.0, 4.0])),
                       r"000002\.pt: key 'intrinsics': expected finite"),
    "intrinsics non-positive": (lambda r: _edit_metadata(r, "val", "000002", intrinsics=torch.tensor([11.0, 11.0, 0.0, 4.0])),
                                r"000002\.pt: key 'intrinsics': expected 4 positive"),
    "intrinsics missing": (lambda r: _edit_metadata(r, "train", "000001", intrinsics=None), r"000001\.pt: missing key\(s\) \['intrinsics'\]"),
    "H not int": (lambda r: _edit_metadata(r, "train", "000001", H=8.0), r"000001\.pt: key 'H': expected a positive integer"),
    "metadata without image": (lambda r: (r / "train" / "rgbs" / "000001.png").unlink(), r"train/metadata: metadata without image: \['000001'\]"),
    "image without metadata": (lambda r: (r / "val" / "metadata" / "000002.pt").unlink(), r"val/rgbs: image\(s\) without metadata: \['000002'\]"),
    "duplicate image": (lambda r: (r / "train" / "rgbs" / "000001.jpg").write_bytes((r / "train" / "rgbs" / "000001.png").read_bytes()),
                        r"two images for stem '000001'"),
    "not weights_only": (lambda r: torch.save({"H": datetime.date(2020, 1, 1)}, r / "train" / "metadata" / "000001.pt"),
                         r"000001\.pt: not a torch file loadable with weights_only=True"),
    "depth missing": (lambda r: (r / "val" / "depth" / "000002.npy").unlink(), r"000002\.npy: depth file not found"),
    "depth shape": (lambda r: np.save(r / "val" / "depth" / "000002.npy", np.ones((8, 15), np.float32)), r"000002\.npy: expected a float array of shape \(8, 16\)"),
    "side file version": (lambda r: (r / "latitude.json").write_text('{"format": "latitude-dataset", "version": 7}'), r"latitude\.json: keys 'format'/'version'"),
    "mappings line": (lambda r: (r / "mappings.txt").write_text("just-a-name\n"), r"mappings\.txt:1: expected 'original_name,metadata_name\.pt'"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_dataset_is_refused_naming_file_and_key(tmp_path, case):
    _write(tmp_path, {"train": ["000000", "000001"], "val": ["000002"]})
    load_dataset(tmp_path)  # valid before the edit
    damage, message = MALFORMED[case]
    damage(tmp_path)
    with pytest.raises(DatasetError, match=message):
        load_dataset(tmp_path)


def test_bad_depth_values_refused_on_load(tmp_path):
    _write(tmp_path, {"train": ["000000"], "val": ["000001"]})
    d = np.ones((8, 16), np.float32)
    d[3, 3] = np.nan
    np.save(tmp_path / "val" / "depth" / "000001.npy", d)
    ds = load_dataset(tmp_path)
    with pytest.raises(DatasetError, match=r"000001\.npy: expected depths > 0 or \+inf"):
        ds.load_depth(ds.record("000001"))


def test_unknown_split_and_missing_root(tmp_path):
    with pytest.raises(ValueError, match="splits"):
        load_dataset(tmp_path, ("training",))
    with pytest.raises(DatasetError, match="dataset directory not found"):
        load_dataset(tmp_path / "nope")


def test_writer_refuses_bad_input(tmp_path):
    poses = _poses(2)
    rgb, depth = _images(1)
    w = DatasetWriter(tmp_path / "a", normalisation_for_poses(poses))
    with pytest.raises(ValueError, match="divisible by 4"):
        w.add("x", "train", PinholeCamera(18, 8, 10, 10, 9, 4), poses[0], np.zeros((8, 18, 3)))
    far = poses[0].copy()
    far[:, 3] += 1000.0
    with pytest.raises(ValueError, match=r"outside \[-1, 1\]"):
        w.add("x", "train", CAM, far, rgb[0])
    with pytest.raises(ValueError, match="depth not expected"):
        w.add("x", "train", CAM, poses[0], rgb[0], depth[0])
    w.add("x", "train", CAM, poses[0], rgb[0])
    with pytest.raises(ValueError, match="new, plain file stem"):
        w.add("x", "val", CAM, poses[1], rgb[0])
    with pytest.raises(ValueError, match="needs both splits"):
        w.close()
    with pytest.raises(FileExistsError, match="not empty"):
        DatasetWriter(tmp_path / "a", normalisation_for_poses(poses))
