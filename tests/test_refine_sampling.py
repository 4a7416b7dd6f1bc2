"""Pixel sampling: random, interest regions, and the zero-keypoint fallback."""

import logging

import numpy as np
import torch

from latitude_edge.refine.pixel_sampling import PixelSampler, keypoint_mask


def _textured(h: int = 48, w: int = 64) -> np.ndarray:
    rng = np.random.default_rng(3)
    img = np.full((h, w, 3), 0.5, np.float32)
    for _ in range(12):  # a few bright squares on a flat background: corners for SIFT
        r, c, s = rng.integers(4, h - 12), rng.integers(4, w - 12), rng.integers(4, 8)
        img[r:r + s, c:c + s] = rng.uniform(0, 1, 3)
    return img


def test_random_pixels_are_distinct_centres_with_their_colours():
    img = np.random.default_rng(0).uniform(size=(6, 5, 3)).astype(np.float32)
    uv, rgb = PixelSampler(img, "random", torch.Generator().manual_seed(0)).sample(20)
    assert uv.shape == (20, 2) and rgb.shape == (20, 3)
    assert torch.all(uv % 1 == 0.5)
    cols, rows = (uv[:, 0] - 0.5).long(), (uv[:, 1] - 0.5).long()
    assert len({(int(r), int(c)) for r, c in zip(rows, cols)}) == 20
    assert torch.equal(rgb, torch.from_numpy(img)[rows, cols])
    # asking for more than the image has gives every pixel once
    assert PixelSampler(img, "random", torch.Generator().manual_seed(0)).sample(100)[0].shape == (30, 2)


def test_seeded_sampling_is_deterministic():
    img = _textured()
    a = PixelSampler(img, "interest_regions", torch.Generator().manual_seed(5)).sample(64)[0]
    b = PixelSampler(img, "interest_regions", torch.Generator().manual_seed(5)).sample(64)[0]
    assert torch.equal(a, b)


def test_interest_regions_draw_from_the_dilated_keypoints_first():
    img = _textured()
    for detector in ("sift", "gradient"):
        mask = keypoint_mask(img, detector, 1024, 3, 1)
        assert 0 < mask.sum() < mask.size
        n_inside = int(mask.sum())
        uv, _ = PixelSampler(img, "interest_regions", torch.Generator().manual_seed(1), detector=detector).sample(n_inside + 10)
        rows, cols = (uv[:, 1] - 0.5).long().numpy(), (uv[:, 0] - 0.5).long().numpy()
        assert mask[rows, cols].sum() == n_inside  # all of the region, then padding outside it
        small, _ = PixelSampler(img, "interest_regions", torch.Generator().manual_seed(1), detector=detector).sample(10)
        assert mask[(small[:, 1] - 0.5).long().numpy(), (small[:, 0] - 0.5).long().numpy()].all()


def test_dilation_grows_the_mask():
    img = _textured()
    assert keypoint_mask(img, "sift", 1024, 3, 2).sum() > keypoint_mask(img, "sift", 1024, 3, 0).sum()


def test_no_keypoints_falls_back_to_random_with_a_note(caplog):
    flat = np.full((16, 16, 3), 0.3, np.float32)
    for detector in ("sift", "gradient"):
        with caplog.at_level(logging.WARNING, logger="latitude_edge.refine.pixel_sampling"):
            sampler = PixelSampler(flat, "interest_regions", torch.Generator().manual_seed(0), detector=detector)
        assert sampler.note and "fell back to random" in sampler.note
        assert sampler.sample(32)[0].shape == (32, 2)
    assert "fell back to random" in caplog.text
