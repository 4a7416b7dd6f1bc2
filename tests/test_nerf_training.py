"""Training a tiny map on the small survey: held-out PSNR must rise well above the first step's."""

from __future__ import annotations

import json

import pytest

from latitude_export.cli import main as export_main


@pytest.mark.slow
def test_train_nerf_small_survey_improves_val_psnr(small_survey, tmp_path):
    out = tmp_path / "map"
    rc = export_main(["train-nerf", "--data", str(small_survey), "--grid", "2", "1", "--profile", "edge",
                      "--out", str(out), "--iterations", "300", "--batch-rays", "512", "--samples", "16", "16",
                      "--lr", "5e-3", "--depth-guided", "8", "8", "--bf16", "--threads", "1", "--assign-samples", "32",
                      "--eval-every", "100", "--checkpoint-every", "150", "--pixels-per-image", "4000"])
    assert rc == 0
    report = json.loads((out / "report.json").read_text())
    for cell, rec in report["training"]["cells"].items():
        curve = [p for _, p in rec["val_psnr"] if p is not None]
        assert len(curve) >= 2, f"cell {cell} has no held-out curve"
        assert curve[-1] > curve[0] + 2.5, f"cell {cell}: held-out PSNR {curve[0]:.2f} -> {curve[-1]:.2f} dB"
    assert report["val"]["views"] > 0
    assert report["val"]["psnr_mean_db"] > 12.0
    for name in ("model.json", "report.md", "val_views.png", "curves.png"):
        assert (out / name).exists()


def test_train_nerf_refuses_dataset_without_altitude_range(tmp_path):
    rc = export_main(["train-nerf", "--data", str(tmp_path / "missing"), "--grid", "1", "1", "--out", str(tmp_path / "o")])
    assert rc == 2
