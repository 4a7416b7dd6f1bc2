"""Training a tiny map on the small survey: held-out PSNR must rise well above the first step's;
cells trained in worker processes, or killed and resumed, end bit-identical to one uninterrupted run."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from latitude_edge.dataset import load_dataset
from latitude_edge.maps.checkpoint import save_map_checkpoint
from latitude_edge.nerf.mega_nerf import MegaNeRF
from latitude_export.cli import main as export_main
from latitude_export.pack import pack_checkpoint
from latitude_edge.nerf.precision import native_bfloat16
from latitude_export.commands.train_nerf import describe_map
from latitude_export.nerf_training import trainer as trainer_module
from latitude_export.nerf_training.resume import STATE_FORMAT, read_cell_record, write_state
from latitude_export.nerf_training.trainer import (SectionTimer, TrainSettings, _settings_json, build_cell_rays, initial_field,
                                                    train_cell, train_cells)


@pytest.mark.slow
@pytest.mark.parametrize("profile, rise_db", [("edge", 2.5), ("edge-grid", 2.0)])  # the grid's 3 x 64 trunk starts slower
def test_train_nerf_small_survey_improves_val_psnr(small_survey, tmp_path, profile, rise_db):
    out = tmp_path / "map"
    rc = export_main(["train-nerf", "--data", str(small_survey), "--grid", "2", "1", "--profile", profile,
                      "--out", str(out), "--iterations", "300", "--batch-rays", "512", "--samples", "16", "16",
                      "--lr", "5e-3", "--depth-guided", "8", "8", "--precision", "auto", "--threads", "1", "--assign-samples", "32",
                      "--eval-every", "100", "--checkpoint-every", "150", "--pixels-per-image", "4000"])
    assert rc == 0
    report = json.loads((out / "report.json").read_text())
    for cell, rec in report["training"]["cells"].items():
        curve = [p for _, p in rec["val_psnr"] if p is not None]
        assert len(curve) >= 2, f"cell {cell} has no held-out curve"
        assert curve[-1] > curve[0] + rise_db, f"cell {cell}: held-out PSNR {curve[0]:.2f} -> {curve[-1]:.2f} dB"
    assert report["val"]["views"] > 0
    assert report["val"]["psnr_mean_db"] > 12.0
    for name in ("model.json", "report.md", "val_views.png", "curves.png"):
        assert (out / name).exists()


def test_train_nerf_refuses_dataset_without_altitude_range(tmp_path):
    rc = export_main(["train-nerf", "--data", str(tmp_path / "missing"), "--grid", "1", "1", "--out", str(tmp_path / "o")])
    assert rc == 2


def _small_description(dataset, grid):
    """The edge map description of the small survey on ``grid`` with 8 + 8 samples per ray."""
    return describe_map(dataset, tuple(grid), "edge", samples=(8, 8), boundary_margin=1.15)


@contextmanager
def _one_torch_thread() -> Iterator[None]:
    """One torch thread, as in the trainer's workers: the same reductions in this process and in them."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def _tiny_run(small_survey, out, workers: int, interrupt_after: int | None = None):
    """Train the 2x1 small-survey map for 120 steps per cell (checkpoints every 60, half the
    batches band-truncated); with ``interrupt_after``, cell 0 is first stopped mid-run as a
    killed process would be."""
    dataset = load_dataset(small_survey)
    description = _small_description(dataset, [2, 1])
    settings = TrainSettings(iterations=120, batch_rays=128, lr=5e-3, depth_weight=0.01, eval_every=60, checkpoint_every=60,
                             pixels_per_image=1500, assign_samples=16, eval_rays=256, bf16=native_bfloat16(), depth_guided=(4, 4),
                             band_truncation=0.5)  # its draws must repeat too
    with _one_torch_thread():
        if interrupt_after is not None:
            class Killed(Exception):
                pass

            def stop(c, step, loss, p):
                if step > interrupt_after:
                    raise Killed
            rays = build_cell_rays(dataset, description, settings, SectionTimer(), log=lambda m: None, show=False)
            out.mkdir(parents=True)
            write_state(out, {"format": STATE_FORMAT, "settings": _settings_json(settings)})
            with pytest.raises(Killed):
                train_cell(0, rays, description, settings, out, stop, log=lambda m: None)
            assert read_cell_record(out, 0)["step"] == 60  # the resume starts from the checkpoint, not from scratch
        return train_cells(dataset, description, out, settings, log=lambda m: None, workers=workers)


def _cell_tensors(out):
    return [load_file(str(out / "cells" / f"cell_{c}.safetensors")) for c in range(2)]


@pytest.mark.slow
def test_train_cells_in_two_workers_and_after_a_kill_match_one_uninterrupted_process(small_survey, tmp_path):
    one = _tiny_run(small_survey, tmp_path / "one", workers=1)
    two = _tiny_run(small_survey, tmp_path / "two", workers=2)
    resumed = _tiny_run(small_survey, tmp_path / "resumed", workers=1, interrupt_after=70)
    assert two["workers"] == 2 and set(two["cells"]) == {"0", "1"}
    reference = _cell_tensors(tmp_path / "one")
    for run in ("two", "resumed"):
        for c, (a, b) in enumerate(zip(reference, _cell_tensors(tmp_path / run))):
            assert a.keys() == b.keys()
            for name in a:
                assert torch.equal(a[name], b[name]), f"{run}: cell {c} {name} differs from the one-process run"
    for run in (two, resumed):
        for c in ("0", "1"):
            assert run["cells"][c]["val_psnr"] == one["cells"][c]["val_psnr"]
            assert run["cells"][c]["step"] == 120
    assert one["cells"]["0"]["val_psnr"][-1][1] > one["cells"]["0"]["val_psnr"][0][1]  # it trained


def test_a_finished_run_resumes_without_building_rays(small_survey, tmp_path, monkeypatch):
    first = _tiny_run(small_survey, tmp_path / "map", workers=1)

    def no_rays(*args, **kwargs):
        raise AssertionError("rays built although every cell was done")
    monkeypatch.setattr(trainer_module, "build_cell_rays", no_rays)
    again = _tiny_run(small_survey, tmp_path / "map", workers=1)
    assert again["cells"] == first["cells"]


def test_train_cells_refuses_an_older_or_other_training_state(small_survey, tmp_path):
    dataset = load_dataset(small_survey)
    description = _small_description(dataset, [1, 1])
    out = tmp_path / "old"
    write_state(out, {"settings": {}, "cells": {}})
    with pytest.raises(ValueError, match="older trainer"):
        train_cells(dataset, description, out, TrainSettings(iterations=1))
    out = tmp_path / "other"
    write_state(out, {"format": STATE_FORMAT, "settings": {"iterations": 7}})
    with pytest.raises(ValueError, match="other settings"):
        train_cells(dataset, description, out, TrainSettings(iterations=1))


@pytest.mark.slow
def test_a_failing_worker_stops_the_run_with_its_error(small_survey, tmp_path):
    import shutil

    data = tmp_path / "survey"
    shutil.copytree(small_survey, data)
    dataset = load_dataset(data)
    description = _small_description(dataset, [2, 1])
    next((data / "train" / "rgbs").iterdir()).unlink()  # the workers load the dataset again and cannot read it
    with pytest.raises(RuntimeError, match=r"training worker \d failed on cell None:\n(.|\n)*rgbs"):
        train_cells(dataset, description, tmp_path / "map", TrainSettings(iterations=5, pixels_per_image=100), workers=2)


def test_train_nerf_refuses_a_worker_count_below_one(tmp_path, capsys):
    rc = export_main(["train-nerf", "--data", str(tmp_path), "--grid", "1", "1", "--out", str(tmp_path / "o"), "--workers", "0"])
    assert rc == 2
    assert "--workers: expected a positive count" in capsys.readouterr().err


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def _running(pid: int) -> bool:
    """Whether ``pid`` exists and is not a zombie (an orphan's zombie may wait for a reaper)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="reads /proc")
def test_workers_exit_when_the_trainer_is_killed(small_survey, tmp_path):
    # SIGKILL skips every clean-up of the trainer; its workers must notice on their own. Before
    # session 14 they went on training, orphaned, until their cells were done.
    trainer = subprocess.Popen([sys.executable, "-m", "latitude_export.cli", "train-nerf", "--data", str(small_survey),
                                "--grid", "2", "1", "--out", str(tmp_path / "map"), "--iterations", "100000",
                                "--batch-rays", "64", "--samples", "8", "8", "--assign-samples", "8",
                                "--pixels-per-image", "500", "--threads", "2", "--workers", "2"],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers: list[int] = []
    try:
        deadline = time.monotonic() + 60
        while len(workers := _children(trainer.pid)) < 3 and time.monotonic() < deadline:
            time.sleep(0.05)  # the two workers and multiprocessing's resource tracker
        assert len(workers) == 3, "the trainer did not start its two workers"
        trainer.kill()
        trainer.wait()
        deadline = time.monotonic() + 30
        while any(_running(w) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(_running(w) for w in workers), "a child of the killed trainer is still running"
    finally:
        trainer.kill()
        for w in workers:
            if _running(w):
                os.kill(w, signal.SIGKILL)


def test_a_fine_tune_starts_from_the_given_map_checkpoint_or_pack(small_survey, tmp_path):
    base = _tiny_run(small_survey, tmp_path / "base", workers=1)
    pack_checkpoint(tmp_path / "base", tmp_path / "pack", tile_size_m=200.0)
    dataset = load_dataset(small_survey)
    description = _small_description(dataset, [2, 1])
    for source in ("base", "pack"):
        # the base's precision and threads, so that its last evaluation is repeated to the bit
        settings = TrainSettings(iterations=10, batch_rays=128, lr=1e-3, eval_every=10, checkpoint_every=10,
                                 pixels_per_image=1500, assign_samples=16, eval_rays=256, bf16=native_bfloat16(),
                                 depth_guided=(4, 4), band_truncation=0.5, init_from=str(tmp_path / source))
        with _one_torch_thread():
            tuned = train_cells(dataset, description, tmp_path / f"tuned-{source}", settings)
        for c in ("0", "1"):
            # before its first step the fine-tune scores what the map ended at, not a fresh field's PSNR
            assert tuned["cells"][c]["val_psnr"][0][1] == base["cells"][c]["val_psnr"][-1][1]
            assert tuned["cells"][c]["val_psnr"][0][1] > base["cells"][c]["val_psnr"][0][1] + 1.0


def test_train_nerf_init_from_refuses_layout_options_and_another_dataset_s_map(small_survey, tmp_path, capsys):
    dataset = load_dataset(small_survey)
    description = _small_description(dataset, [1, 1])
    model = MegaNeRF(description.layout, [initial_field(description, TrainSettings(), 0)])
    save_map_checkpoint(tmp_path / "ours", description, model)
    save_map_checkpoint(tmp_path / "other", dataclasses.replace(description, appearance_names=description.appearance_names[::-1]), model)
    args = ["train-nerf", "--data", str(small_survey), "--out", str(tmp_path / "o"), "--init-from"]
    assert export_main(args + [str(tmp_path / "ours"), "--grid", "1", "1"]) == 2
    assert "--init-from keeps the map's layout, fields, sampling and appearance rows: drop --grid" in capsys.readouterr().err
    assert export_main(args + [str(tmp_path / "other")]) == 2
    assert "other: the map's 48 appearance rows are not the dataset's 48 (they first differ at row 0)" in capsys.readouterr().err
    assert export_main(args + [str(tmp_path)]) == 2
    assert "neither a map checkpoint (model.json) nor a tile pack (manifest.json)" in capsys.readouterr().err
    assert export_main(["train-nerf", "--data", str(small_survey), "--out", str(tmp_path / "o")]) == 2
    assert "--grid GX GY is required (unless --init-from MAP)" in capsys.readouterr().err


def test_capture_group_rows_are_trained_by_the_workers_and_kept_by_a_fine_tune(small_survey, tmp_path, capsys):
    """One appearance row per survey line (2 layers x 4 lines of the small preset), trained in two
    worker processes that reload the dataset with the map's groups; a fine-tune keeps them."""
    common = ["--iterations", "20", "--batch-rays", "128", "--depth-guided", "4", "4", "--threads", "2", "--workers", "2",
              "--assign-samples", "16", "--eval-every", "10", "--checkpoint-every", "10", "--pixels-per-image", "1500"]
    out = tmp_path / "map"
    assert export_main(["train-nerf", "--data", str(small_survey), "--grid", "2", "1", "--samples", "8", "8",
                        "--appearance", "capture-group", "--out", str(out)] + common) == 0
    description = json.loads((out / "model.json").read_text())["map"]
    groups = load_dataset(small_survey).side.capture_groups
    assert len(groups) == 48 and description["appearance_groups"] == groups
    assert description["appearance_names"] == sorted(set(groups.values())) and len(description["appearance_names"]) == 8
    assert all(f["appearance_count"] == 8 for f in description["fields"])
    assert export_main(["train-nerf", "--init-from", str(out), "--data", str(small_survey), "--out", str(tmp_path / "ft")]
                       + common) == 0
    assert json.loads((tmp_path / "ft" / "model.json").read_text())["map"]["appearance_groups"] == groups
    assert export_main(["train-nerf", "--init-from", str(out), "--data", str(small_survey), "--out", str(tmp_path / "x"),
                        "--appearance", "image"]) == 2
    assert "drop --appearance" in capsys.readouterr().err


def test_capture_groups_from_a_file_and_their_errors(small_survey, tmp_path, capsys):
    args = ["train-nerf", "--data", str(small_survey), "--grid", "1", "1", "--out", str(tmp_path / "o")]
    assert export_main(args + ["--capture-groups", str(tmp_path / "g.json")]) == 2
    assert "--capture-groups: only used with --appearance capture-group" in capsys.readouterr().err
    (tmp_path / "g.json").write_text(json.dumps({"000000": "a"}))
    assert export_main(args + ["--appearance", "capture-group", "--capture-groups", str(tmp_path / "g.json")]) == 2
    assert "appearance groups name no capture group for image(s) ['000001'" in capsys.readouterr().err
    (tmp_path / "g.json").write_text("{}")
    assert export_main(args + ["--appearance", "capture-group", "--capture-groups", str(tmp_path / "g.json")]) == 2
    assert "g.json: names no capture group" in capsys.readouterr().err
    (tmp_path / "g.json").write_text("[1]")
    assert export_main(args + ["--appearance", "capture-group", "--capture-groups", str(tmp_path / "g.json")]) == 2
    assert "g.json: expected an object {image stem: non-empty group name}" in capsys.readouterr().err
