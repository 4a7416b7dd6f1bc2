"""``synth --kind video``: consecutive frames of a simulated mission (plan_video and the command)."""

from __future__ import annotations

import io

import numpy as np
import pytest

from latitude_edge.config import MountSection
from latitude_edge.dataset import load_dataset
from latitude_edge.sim.lighting import Lighting
from latitude_edge.sim.mission import mission
from latitude_edge.sim.vehicle import fly
from latitude_edge.sim.world import flight_lighting
from latitude_export.cli import main
from latitude_export.commands.synth import SYNTH_GEO_REFERENCE, synthesise
from latitude_export.survey import VIDEO_LEAD_S, VideoSpec, plan_video

#: The demo's nadir mount: camera x -> body right, camera y (image up) -> body forward, camera z -> body up.
NADIR = MountSection()
LIGHT = Lighting()


def _ned_to_drb(v: np.ndarray) -> np.ndarray:
    """The synthetic city's DRB (down, east, south) of NED vectors (..., 3)."""
    return np.stack([v[..., 2], v[..., 1], -v[..., 0]], -1)


def test_video_defaults_start_at_cruise_after_the_hover():
    shots = plan_video(VideoSpec(duration_s=1.0), NADIR, SYNTH_GEO_REFERENCE, LIGHT)
    trajectory = fly(mission("demo"))
    start_ms = round(trajectory.flight_start_us / 1000 + VIDEO_LEAD_S * 1000)
    assert len(shots) == 10 and [s.name for s in shots] == [f"{k:06d}" for k in range(10)]
    assert [s.original_name for s in shots[:2]] == [f"video_demo_t{start_ms:07d}ms.png", f"video_demo_t{start_ms + 100:07d}ms.png"]
    assert {s.split for s in shots} == {"test"} and all(s.lighting is LIGHT for s in shots)
    assert np.linalg.norm(trajectory.state(start_ms * 1000).velocity_ned_m_s) > 4.5  # not the hover, not the take-off ramp


@pytest.mark.parametrize("rate_hz", [10.0, 25.0])
def test_video_poses_are_the_trajectory_through_the_mount(rate_hz):
    spec = VideoSpec("ci", start_s=20.0, duration_s=2.0, rate_hz=rate_hz)
    shots = plan_video(spec, NADIR, SYNTH_GEO_REFERENCE, LIGHT)
    t_us = np.round((20.0 + np.arange(len(shots)) / rate_hz) * 1e6).astype(np.int64)
    assert len(shots) == round(2.0 * rate_hz)
    truth = fly(mission("ci")).sample(t_us)
    c2w = np.stack([s.c2w for s in shots])
    r_body = truth["r_ned_body"]
    np.testing.assert_allclose(c2w[:, :, 3], _ned_to_drb(truth["position_ned_m"]), atol=1e-9)
    np.testing.assert_allclose(c2w[:, :, 0], _ned_to_drb(r_body[:, :, 1]), atol=1e-9)  # image right = body right
    np.testing.assert_allclose(c2w[:, :, 1], _ned_to_drb(r_body[:, :, 0]), atol=1e-9)  # image up = the nose
    np.testing.assert_allclose(-c2w[:, :, 2], _ned_to_drb(r_body[:, :, 2]), atol=1e-9)  # looks along body down
    # consecutive frames lie speed / rate apart
    step = np.linalg.norm(np.diff(c2w[:, :, 3], axis=0), axis=1)
    mid = fly(mission("ci")).sample(t_us[:-1] + round(5e5 / rate_hz))
    np.testing.assert_allclose(step, np.linalg.norm(mid["velocity_ned_m_s"], axis=1) / rate_hz, rtol=1e-3)
    assert step.min() > 3.0 / rate_hz  # the vehicle cruises here
    assert all(s.tilt_deg < 15 for s in shots)


def test_video_camera_lever_arm_follows_the_body():
    mount = MountSection(t_body_camera_m=(0.5, 0.0, 0.2))
    shot = plan_video(VideoSpec("ci", start_s=20.0, duration_s=0.2), mount, SYNTH_GEO_REFERENCE, LIGHT)[0]
    s = fly(mission("ci")).state(20_000_000)
    np.testing.assert_allclose(shot.c2w[:, 3], _ned_to_drb(s.position_ned_m + s.r_ned_body @ np.array([0.5, 0.0, 0.2])), atol=1e-9)


@pytest.mark.parametrize("spec, message", [
    (VideoSpec("ci", start_s=60.0, duration_s=10.0), "runs past the end of mission 'ci'"),
    (VideoSpec("ci", rate_hz=0.0), "rate_hz"),
    (VideoSpec("ci", duration_s=0.1), "at least 2 frames"),
    (VideoSpec("ci", start_s=-1.0), "start_s"),
    (VideoSpec("nope"), "video mission"),
])
def test_video_refuses_bad_stretches(spec, message):
    with pytest.raises(ValueError, match=message):
        plan_video(spec, NADIR, SYNTH_GEO_REFERENCE, LIGHT)


@pytest.fixture(scope="module")
def small_video(tmp_path_factory):
    """A 3-frame video of the ci mission over the small city, beside a thinned small survey."""
    root = tmp_path_factory.mktemp("video")
    log = io.StringIO()
    survey = synthesise(0, "small", root / "survey", max_images=2, progress=log)
    spec = VideoSpec("ci", start_s=20.0, duration_s=0.3, rate_hz=10.0)
    video = synthesise(0, "small", root / "video", kind="video", like=root / "survey", progress=log, video=spec)
    return survey.dataset, video.dataset, spec, log.getvalue()


def test_synth_video_is_a_test_flight_every_reader_takes(small_video):
    survey, video, spec, log = small_video
    assert "synth: 3/3 images" in log
    again = load_dataset(video.root, ("test",))
    assert [r.name for r in again] == ["000000", "000001", "000002"] and {r.split for r in again} == {"test"}
    assert video.side.kind == "test-flight" and (video.side.city_seed, video.side.city_preset) == (0, "small")
    assert np.array_equal(video.normalisation.origin_drb, survey.normalisation.origin_drb)
    assert video.normalisation.pose_scale_factor == survey.normalisation.pose_scale_factor
    assert video.records[0].camera == survey.records[0].camera
    from latitude_edge.commands.demo import ASSETS_DIR
    from latitude_edge.config import load_config

    planned = plan_video(spec, load_config(ASSETS_DIR / "latitude-edge.toml").mount, SYNTH_GEO_REFERENCE, flight_lighting())
    for r, shot in zip(again, planned):
        np.testing.assert_allclose(r.c2w_metric, shot.c2w, atol=1e-4)
        assert Lighting.from_dict(r.lighting) == flight_lighting()
        assert video.load_rgb(r).shape == (80, 160, 3) and video.load_depth(r).shape == (80, 160)
    assert (video.root / "preview.png").is_file()


def test_synth_video_command_refuses_bad_arguments(small_video, tmp_path, capsys):
    survey, _, _, _ = small_video
    base = ["synth", "--preset", "small", "--kind", "video", "--out", str(tmp_path / "v")]
    assert main(base) == 2
    assert "--kind video needs --like" in capsys.readouterr().err
    assert main(base + ["--like", str(survey.root), "--max-images", "4"]) == 2
    assert "consecutive" in capsys.readouterr().err
    assert main(base + ["--like", str(survey.root), "--mission", "ci", "--start-s", "65"]) == 2
    assert "runs past the end" in capsys.readouterr().err
    assert not (tmp_path / "v").exists()
