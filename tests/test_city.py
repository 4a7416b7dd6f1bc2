"""Procedural city, lighting and ray-cast RGB-D renderer (latitude_edge.sim)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from latitude_edge.camera import PinholeCamera
from latitude_edge.sim import city_raycast as rc
from latitude_edge.sim.city import Box, Building, City, FacadeKind, FacadeStyle, Material, RoofKind, RoofStyle
from latitude_edge.sim.city_renderer import look_at, render_rays, render_rgbd
from latitude_edge.sim.lighting import Lighting

CAM = PinholeCamera(96, 64, 80.0, 80.0, 48.0, 32.0)
LIGHT = Lighting(sun_azimuth_deg=120.0, sun_elevation_deg=50.0)


@pytest.fixture(scope="module")
def small() -> City:
    return City.generate(5, "small")


@pytest.fixture(scope="module")
def default() -> City:
    return City.generate(0)


def _one_building_city(template: City, yaw: float = 0.0) -> City:
    """Only one 10 m x 10 m x 20 m building centred at (y, z) = (50, 0)."""
    box = Box(50.0, 0.0, 5.0, 5.0, 0.0, 20.0, Material.BUILDING, (1.0, 1.0, 1.0), yaw, 0)
    facade = FacadeStyle(FacadeKind.PUNCHED, (0.8, 0.7, 0.6), (0.2, 0.3, 0.4), (0.9, 0.9, 0.9), (0.5, 0.1, 0.1),
                         3.0, 1.2, 1.5, 2.5, 0.3)
    roof = RoofStyle(RoofKind.GRAVEL, (0.5, 0.5, 0.5), (0.7, 0.7, 0.7), 0.4)
    return City(0, "test", template.extent_m, template.layout, (Building((box,), (), facade, roof),), (), ())


def test_generation_is_deterministic_and_seeded(small):
    again = City.generate(5, "small")
    assert again == small
    assert again.to_summary() == small.to_summary()
    other = City.generate(6, "small")
    assert other.buildings != small.buildings
    assert other.layout.lines_y != small.layout.lines_y


def test_default_preset_meets_the_brief(default):
    s = default.to_summary()
    assert s["footprint_m"] >= 300 and s["buildings"] >= 50
    assert all(5.0 <= b.height_m <= 60.0 for b in default.buildings)
    assert default.max_height_m <= 60.0
    assert s["rotated_buildings"] > 0 and sum(len(b.boxes) == 2 for b in default.buildings) > 5
    assert s["trees"] > 50 and s["cars"] > 10
    assert all(v > 0 for v in s["blocks"].values())
    aabb = np.array([b.aabb_yz() for b in default.boxes])
    assert np.abs(aabb).max() <= default.extent_m
    lay = default.layout
    blocks = [lay.block_bounds(i, j) for i in range(len(lay.lines_y) - 1) for j in range(len(lay.lines_z) - 1)]
    for b in default.buildings:  # every building stays inside one block (off the streets)
        y0, y1, z0, z1 = (f(v) for f, v in zip((min, max, min, max), zip(*[x.aabb_yz() for x in b.boxes])))
        assert any(by0 <= y0 and y1 <= by1 and bz0 <= z0 and z1 <= bz1 for by0, by1, bz0, bz1 in blocks)
    sm = City.generate(1, "small").to_summary()
    assert sm["footprint_m"] == 120 and 8 <= sm["buildings"] <= 20


def test_bad_generation_arguments():
    with pytest.raises(ValueError, match="preset"):
        City.generate(0, "huge")
    with pytest.raises(ValueError, match="seed"):
        City.generate(-1)


def test_nadir_depth_over_open_ground_is_h_over_cos(small):
    h = 50.0
    eye = (-h, small.extent_m + 80.0, 0.0)  # over the fields, nothing within the view
    c2w = look_at(eye, (0.0, eye[1], 0.0), (0.0, 0.0, -1.0))
    _, depth = render_rgbd(small, CAM, c2w, LIGHT)
    _, d = CAM.rays(torch.tensor(c2w, dtype=torch.float32))
    expected = (h / d[:, 0]).reshape(CAM.height, CAM.width).numpy()
    np.testing.assert_allclose(depth, expected, rtol=1e-5)
    assert depth.min() == pytest.approx(h, rel=1e-3)


def test_rays_hit_known_faces(small):
    city = _one_building_city(small)
    o = np.array([[-10.0, 20.0, 0.0], [-100.0, 50.0, 1.0], [-10.0, 50.0, -30.0], [-10.0, 20.0, 20.0]])
    d = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
    rgb, depth = render_rays(city, o, d, LIGHT)
    np.testing.assert_allclose(depth[:3], [25.0, 80.0, 25.0], rtol=1e-5)
    assert depth[3] == np.inf  # horizontal ray past the building: sky
    assert rgb.shape == (4, 3) and rgb.dtype == np.float32
    rotated = _one_building_city(small, yaw=np.pi / 4)  # a diamond: corner at y = 50 - 5 sqrt(2)
    _, depth = render_rays(rotated, o[:1], d[:1], LIGHT)
    assert depth[0] == pytest.approx(30.0 - 5.0 * np.sqrt(2.0), rel=1e-5)
    assert rotated.height_at(np.array([50.0, 50.0, 0.0]), np.array([0.0, 7.2, 0.0])) == pytest.approx([20.0, 0.0, 0.0], abs=1e-3)


def test_grid_walk_matches_brute_force(small):
    g = torch.Generator().manual_seed(0)
    n = 500
    o = torch.stack([-1 - 60 * torch.rand(n, generator=g), 140 * (torch.rand(n, generator=g) - 0.5),
                     140 * (torch.rand(n, generator=g) - 0.5)], -1)
    d = torch.randn(n, 3, generator=g)
    d[:, 0] = d[:, 0].abs() * 0.6 - 0.15
    d = d / d.norm(dim=-1, keepdim=True)
    pc = rc.packed(small)
    with rc.render_threads():
        hits = rc.cast(pc, o, d)
        nb, ne = pc.box_table.shape[1], pc.ell_table.shape[1]
        ob, db = o.repeat_interleave(nb, 0).T.contiguous(), d.repeat_interleave(nb, 0).T.contiguous()
        tb = rc.box_slabs(pc, torch.arange(nb).repeat(n), ob, db)[0].view(n, nb).min(1).values
        oe, de = o.repeat_interleave(ne, 0).T.contiguous(), d.repeat_interleave(ne, 0).T.contiguous()
        te = rc.ellipsoid_t(pc, torch.arange(ne).repeat(n), oe, de).view(n, ne).min(1).values
    brute = torch.minimum(tb, te)
    assert int(torch.isfinite(brute).sum()) > 80
    torch.testing.assert_close(hits.t, brute)
    assert torch.equal(hits.kind == rc.KIND_ELLIPSOID, torch.isfinite(te) & (te < tb))


def test_lighting_changes_colour_not_depth(small):
    c2w = look_at((-45.0, -30.0, 40.0), (0.0, 0.0, 0.0))
    rgb_a, depth_a = render_rgbd(small, CAM, c2w, LIGHT)
    other = Lighting(sun_azimuth_deg=300.0, sun_elevation_deg=35.0, exposure=0.85, white_balance=(1.08, 1.0, 0.92), ambient=0.3)
    rgb_b, depth_b = render_rgbd(small, CAM, c2w, other)
    np.testing.assert_array_equal(depth_a, depth_b)
    assert np.abs(rgb_a - rgb_b).mean() > 0.03
    shadowed, depth_s = render_rgbd(small, CAM, c2w, Lighting(**{**LIGHT.to_dict(), "shadows": True}))
    np.testing.assert_array_equal(depth_a, depth_s)
    assert (shadowed <= rgb_a + 1e-6).all() and (shadowed < rgb_a - 0.05).mean() > 0.02


def test_render_is_deterministic_and_seed_dependent(small):
    c2w = look_at((-60.0, 5.0, -5.0), (0.0, 5.0, -5.0), (0.0, 0.0, -1.0))
    a = render_rgbd(small, CAM, c2w, LIGHT)
    b = render_rgbd(City.generate(5, "small"), CAM, c2w, LIGHT)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    c = render_rgbd(City.generate(7, "small"), CAM, c2w, LIGHT)
    assert np.abs(a[0] - c[0]).mean() > 0.02


def test_nadir_view_is_richly_textured(default):
    cam = PinholeCamera(160, 120, 200.0, 200.0, 80.0, 60.0)  # 0.3 m per pixel at 60 m
    rgb, depth = render_rgbd(default, cam, look_at((-60.0, 20.0, -20.0), (0.0, 20.0, -20.0), (0.0, 0.0, -1.0)), LIGHT)
    assert np.isfinite(depth).all() and depth.max() < 80.0
    grey = rgb.mean(-1)
    grad = np.hypot(np.diff(grey, axis=0)[:, :-1], np.diff(grey, axis=1)[:-1])
    assert grad.mean() > 0.02
    assert (grad > 0.01).mean() > 0.3  # texture almost everywhere, not only at edges
    assert rgb.std() > 0.08


def test_sky_has_infinite_depth(small):
    e = small.extent_m
    c2w = look_at((-30.0, 0.0, -e - 5.0), (-60.0, 0.0, -e - 45.0))  # looking north, away from the city, 37 deg up
    rgb, depth = render_rgbd(small, CAM, c2w, LIGHT)
    sky = ~np.isfinite(depth)
    assert sky[0].all() and sky.mean() > 0.5
    assert (rgb[sky][:, 2] > rgb[sky][:, 0]).all()


def test_supersampling_keeps_centre_depth(small):
    c2w = look_at((-45.0, -30.0, 40.0), (0.0, 0.0, 0.0))
    rgb1, depth1 = render_rgbd(small, CAM, c2w, LIGHT)
    rgb2, depth2 = render_rgbd(small, CAM, c2w, LIGHT, supersample=2)
    np.testing.assert_array_equal(depth1, depth2)
    assert rgb2.shape == rgb1.shape and rgb2.dtype == np.float32
    assert 0 < np.abs(rgb1 - rgb2).mean() < 0.05
    with pytest.raises(ValueError, match="supersample"):
        render_rgbd(small, CAM, c2w, LIGHT, supersample=0)
    with pytest.raises(ValueError, match="c2w"):
        render_rgbd(small, CAM, np.eye(3), LIGHT)


def test_top_view_and_heights(small):
    img = small.top_view(1.0)
    assert img.shape == (120, 120, 3) and img.dtype == np.float32 and 0 <= img.min() and img.max() <= 1
    b = max(small.buildings, key=lambda b: b.height_m)
    top = max(b.boxes, key=lambda x: x.top_m)
    assert small.height_at(np.array(top.center_y), np.array(top.center_z)) >= top.top_m - 1e-3
    assert small.height_at(np.array([small.extent_m + 50.0]), np.array([0.0]))[0] == 0.0


def test_lighting_dict_round_trip_and_sampling():
    light = Lighting(10.0, 40.0, 1.1, (0.95, 1.0, 1.05), 0.3, True)
    assert Lighting.from_dict(light.to_dict()) == light
    d = light.to_dict()
    del d["ambient"]
    with pytest.raises(ValueError, match="ambient"):
        Lighting.from_dict(d)
    with pytest.raises(ValueError, match="white_balance"):
        Lighting(white_balance=(1.0, 1.0))
    rng = np.random.default_rng(0)
    survey = [Lighting.sample(rng, "survey") for _ in range(200)]
    assert all(35 <= s.sun_elevation_deg <= 70 and 0.8 <= s.exposure <= 1.2 and not s.shadows for s in survey)
    assert all(0.9 <= g <= 1.1 for s in survey for g in s.white_balance)
    assert np.std([s.sun_azimuth_deg for s in survey]) > 60
    test = [Lighting.sample(np.random.default_rng(1), "test") for _ in range(3)]
    assert test[0] == test[1]
    with pytest.raises(ValueError, match="kind"):
        Lighting.sample(rng, "night")
    np.testing.assert_allclose(Lighting(0.0, 90.0).sun_direction(), [-1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(Lighting(90.0, 0.0).sun_direction(), [0.0, 1.0, 0.0], atol=1e-12)  # east
    np.testing.assert_allclose(Lighting(180.0, 0.0).sun_direction(), [0.0, 0.0, 1.0], atol=1e-12)  # south = back
