"""latitude_edge.frames: metric <-> normalised DRB, DRB <-> NED <-> ENU, GeoReference I/O."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from geom_strategies import PROFILE, poses, rotations
from hypothesis import given
from hypothesis import strategies as st

from latitude_edge.frames import R_ENU_NED, R_NED_DRB_SOUTH_BACK, GeoReference, Normalisation

coord = st.floats(-1e4, 1e4)
points = st.lists(st.tuples(coord, coord, coord), min_size=1, max_size=8).map(np.array)


@st.composite
def normalisations(draw) -> Normalisation:
    return Normalisation(np.array([draw(coord) for _ in range(3)]), draw(st.floats(1e-2, 1e4)))


# --- Normalisation ---------------------------------------------------------------------------


def test_normalisation_formula_by_hand():
    n = Normalisation(np.array([-50.0, 10.0, 20.0]), 25.0)
    assert np.allclose(n.points_to_normalised(np.array([[-100.0, 35.0, 20.0]])), [[-2.0, 1.0, 0.0]], atol=0)
    assert np.allclose(n.points_to_metric(np.array([1.0, -1.0, 0.5])), [-25.0, -15.0, 32.5], atol=0)
    assert n.altitude_to_normalised(-100.0) == pytest.approx(-2.0)
    assert n.altitude_to_metric(-2.0) == pytest.approx(-100.0)


@PROFILE
@given(normalisations(), points)
def test_points_round_trip_numpy_and_torch(n, p):
    assert np.allclose(n.points_to_metric(n.points_to_normalised(p)), p, rtol=1e-12, atol=1e-9)
    for dtype, rtol in ((torch.float64, 1e-12), (torch.float32, 1e-5)):
        pt = torch.as_tensor(p, dtype=dtype)
        out = n.points_to_normalised(pt)
        assert out.dtype == dtype
        assert torch.allclose(n.points_to_metric(out).double(), pt.double(), rtol=rtol, atol=rtol * 1e4)


@PROFILE
@given(normalisations(), poses(scale=1e4))
def test_poses_round_trip_and_keep_rotation(n, pose):
    before = pose.copy()
    normed = n.pose_to_normalised(pose)
    assert np.array_equal(pose, before)  # the input is not modified
    assert np.array_equal(normed[:, :3], pose[:, :3])
    assert np.allclose(normed[:, 3], (pose[:, 3] - n.origin_drb) / n.pose_scale_factor, rtol=1e-12, atol=0)
    assert np.allclose(n.pose_to_metric(normed), pose, rtol=1e-12, atol=1e-9)
    pt = torch.as_tensor(pose)
    back = n.pose_to_metric(n.pose_to_normalised(pt))
    assert torch.equal(pt, torch.as_tensor(before)) and torch.allclose(back, pt, rtol=1e-12, atol=1e-9)


@PROFILE
@given(normalisations(), coord)
def test_altitude_matches_the_down_coordinate(n, down):
    assert n.altitude_to_normalised(down) == pytest.approx(float(n.points_to_normalised(np.array([down, 0.0, 0.0]))[0]), rel=1e-12, abs=1e-12)
    assert n.altitude_to_metric(n.altitude_to_normalised(down)) == pytest.approx(down, rel=1e-12, abs=1e-9)


def test_normalisation_dict_round_trip_and_errors():
    n = Normalisation(np.array([1.5, -2.0, 3.25]), 225.0)
    back = Normalisation.from_dict(json.loads(json.dumps(n.to_dict())))
    assert np.array_equal(back.origin_drb, n.origin_drb) and back.pose_scale_factor == n.pose_scale_factor
    with pytest.raises(ValueError, match=r"map\.norm: missing key 'pose_scale_factor'"):
        Normalisation.from_dict({"origin_drb": [0, 0, 0]}, "map.norm")
    with pytest.raises(ValueError, match=r"normalisation: .*origin_drb.*3 finite"):
        Normalisation.from_dict({"origin_drb": [0, 0], "pose_scale_factor": 1.0})
    with pytest.raises(ValueError, match=r"normalisation: expected an object"):
        Normalisation.from_dict([1, 2])


@pytest.mark.parametrize(
    "origin, scale, field",
    [((0, 0), 1.0, "origin_drb"), ((0, math.nan, 0), 1.0, "origin_drb"), ((0, 0, 0), 0.0, "pose_scale_factor"), ((0, 0, 0), -1.0, "pose_scale_factor"), ((0, 0, 0), math.inf, "pose_scale_factor")],
)
def test_normalisation_rejects_bad_values(origin, scale, field):
    with pytest.raises(ValueError, match=field):
        Normalisation(np.array(origin, dtype=float), scale)


# --- DRB / NED / ENU -------------------------------------------------------------------------


def test_synthetic_city_convention_back_is_south_right_is_east():
    geo = GeoReference(47.0, 8.0, 400.0)
    assert np.array_equal(geo.r_ned_drb, R_NED_DRB_SOUTH_BACK)
    assert np.allclose(geo.points_drb_to_ned(np.array([0.0, 0.0, 1.0])), [-1.0, 0.0, 0.0])  # back = -north
    assert np.allclose(geo.points_drb_to_ned(np.array([0.0, 1.0, 0.0])), [0.0, 1.0, 0.0])  # right = east
    assert np.allclose(geo.points_drb_to_ned(np.array([1.0, 0.0, 0.0])), [0.0, 0.0, 1.0])  # down = down
    # ENU: east, north, up. A point 100 m above the origin and 3 m back (south):
    assert np.allclose(geo.points_drb_to_enu(np.array([-100.0, 2.0, 3.0])), [2.0, -3.0, 100.0])


def test_fixed_rotations_are_proper():
    for r in (R_NED_DRB_SOUTH_BACK, R_ENU_NED):
        assert np.allclose(r @ r.T, np.eye(3)) and np.linalg.det(r) == pytest.approx(1.0)
    assert np.array_equal(R_ENU_NED @ R_ENU_NED, np.eye(3))  # the NED <-> ENU swap is its own inverse


@PROFILE
@given(rotations(), points)
def test_drb_ned_enu_round_trips(r, p):
    geo = GeoReference(-33.9, 151.2, 10.0, r)
    ned = geo.points_drb_to_ned(p)
    assert np.allclose(geo.points_ned_to_drb(ned), p, atol=1e-8)
    assert np.allclose(np.linalg.norm(ned, axis=-1), np.linalg.norm(p, axis=-1), rtol=1e-12, atol=1e-9)
    enu = geo.points_drb_to_enu(p)
    assert np.allclose(enu, ned[:, [1, 0, 2]] * [1, 1, -1], atol=0)
    assert np.allclose(geo.points_ned_to_drb(enu @ R_ENU_NED), p, atol=1e-8)  # ENU -> NED -> DRB


@PROFILE
@given(rotations(), poses())
def test_rotation_drb_to_ned_agrees_with_points(r, pose):
    """R_ned = R_ned_drb R_drb maps a camera vector to NED like rotating it in DRB, then converting."""
    geo = GeoReference(0.0, 0.0, 0.0, r)
    v_cam = np.array([0.3, -0.2, -1.0])
    assert np.allclose(geo.rotation_drb_to_ned(pose[:, :3]) @ v_cam, geo.points_drb_to_ned(pose[:, :3] @ v_cam), atol=1e-12)


def test_nadir_camera_looks_down_in_ned():
    """A c2w whose camera z axis (back) is DRB up (-x) looks along -z = DRB down = NED down."""
    r_drb = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # columns: right, up, back
    r_ned = GeoReference(47.0, 8.0, 400.0).rotation_drb_to_ned(r_drb)
    assert np.allclose(r_ned @ [0.0, 0.0, -1.0], [0.0, 0.0, 1.0])  # viewing direction: down
    assert np.allclose(r_ned @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])  # image right: east
    assert np.allclose(r_ned @ [0.0, 1.0, 0.0], [1.0, 0.0, 0.0])  # image up: north (DRB forward, -z)


# --- GeoReference validation and I/O ---------------------------------------------------------


@pytest.mark.parametrize(
    "r",
    [2 * np.eye(3), np.diag([1.0, 1.0, -1.0]), np.eye(2), np.full((3, 3), np.nan), R_NED_DRB_SOUTH_BACK + 1e-3],
    ids=["scaled", "reflection", "2x2", "nan", "not-orthonormal"],
)
def test_georeference_rejects_non_rotations(r):
    with pytest.raises(ValueError, match="r_ned_drb: expected a proper 3x3 rotation"):
        GeoReference(47.0, 8.0, 400.0, r)


@pytest.mark.parametrize(
    "lat, lon, alt, field",
    [(90.5, 0.0, 0.0, "latitude_deg"), (-91.0, 0.0, 0.0, "latitude_deg"), (math.nan, 0.0, 0.0, "latitude_deg"), (0.0, 180.01, 0.0, "longitude_deg"), (0.0, -200.0, 0.0, "longitude_deg"), (0.0, 0.0, math.inf, "altitude_m"), (0.0, 0.0, math.nan, "altitude_m")],
)
def test_georeference_rejects_bad_lat_lon_alt(lat, lon, alt, field):
    with pytest.raises(ValueError, match=field):
        GeoReference(lat, lon, alt)


def test_georeference_accepts_the_range_limits():
    GeoReference(90.0, -180.0, -400.0)
    GeoReference(-90.0, 180.0, 9000.0)


@PROFILE
@given(st.floats(-90, 90), st.floats(-180, 180), st.floats(-500, 9000), rotations())
def test_georeference_dict_round_trip_through_json(lat, lon, alt, r):
    geo = GeoReference(lat, lon, alt, r)
    back = GeoReference.from_dict(json.loads(json.dumps(geo.to_dict())))
    assert (back.latitude_deg, back.longitude_deg, back.altitude_m) == (lat, lon, alt)
    assert np.array_equal(back.r_ned_drb, geo.r_ned_drb)


@pytest.mark.parametrize("key", ["latitude_deg", "longitude_deg", "altitude_m", "r_ned_drb"])
def test_georeference_missing_key_is_named(key):
    d = GeoReference(47.0, 8.0, 400.0).to_dict()
    del d[key]
    with pytest.raises(ValueError, match=rf"tiles/manifest\.json: geo_reference: missing key '{key}'"):
        GeoReference.from_dict(d, "tiles/manifest.json: geo_reference")


def test_georeference_bad_values_in_dict_are_named():
    d = GeoReference(47.0, 8.0, 400.0).to_dict()
    with pytest.raises(ValueError, match=r"side\.json: altitude_m: expected a number, got 'high'"):
        GeoReference.from_dict({**d, "altitude_m": "high"}, "side.json")
    with pytest.raises(ValueError, match=r"side\.json: latitude_deg: expected a number"):
        GeoReference.from_dict({**d, "latitude_deg": None}, "side.json")
    with pytest.raises(ValueError, match=r"side\.json: latitude_deg: expected degrees"):
        GeoReference.from_dict({**d, "latitude_deg": 123.0}, "side.json")
    with pytest.raises(ValueError, match=r"side\.json: r_ned_drb: expected a proper 3x3 rotation"):
        GeoReference.from_dict({**d, "r_ned_drb": [[1, 0, 0], [0, 1, 0]]}, "side.json")
    with pytest.raises(ValueError, match=r"side\.json: expected an object, got list"):
        GeoReference.from_dict([47.0, 8.0], "side.json")


def test_geo_reference_read_json_round_trip_and_errors(tmp_path):
    geo = GeoReference(47.3769, 8.5417, 408.0)
    good = tmp_path / "geo.json"
    good.write_text(json.dumps(geo.to_dict()))
    back = GeoReference.read_json(good)
    assert (back.latitude_deg, back.longitude_deg, back.altitude_m) == (47.3769, 8.5417, 408.0)
    assert np.array_equal(back.r_ned_drb, geo.r_ned_drb)
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="bad.json: not valid JSON"):
        GeoReference.read_json(bad)
    partial = tmp_path / "partial.json"
    partial.write_text(json.dumps({"latitude_deg": 1.0}))
    with pytest.raises(ValueError, match="partial.json: missing key 'longitude_deg'"):
        GeoReference.read_json(partial)
    with pytest.raises(OSError):
        GeoReference.read_json(tmp_path / "missing.json")
