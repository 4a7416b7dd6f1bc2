"""``latitude-edge eval`` end to end on the tiny slab scene (quick, a few steps per pose)."""

import json

import pytest

from latitude_edge.cli import main
from latitude_edge.evaluation.journal import JOURNAL_FILE
from latitude_edge.evaluation.report import JSON_FILE, MARKDOWN_FILE, TRAJECTORY_FILE, curves_file, read_report
from latitude_edge.evaluation.tables import compute_tables
from regressor_fixtures import export_tiny
from test_evaluation_scene import NAMES, one_thread, write_scene  # noqa: F401 (fixture)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("eval_cli")
    map_dir, flight_dir = write_scene(root)
    _, onnx = export_tiny(root / "regressor.onnx")
    return map_dir, flight_dir, onnx


def test_quick_run_writes_every_table_and_resumes(scene, tmp_path, capsys):
    map_dir, flight_dir, onnx = scene
    out = tmp_path / "report"
    argv = ["eval", "--map", str(map_dir), "--data", str(flight_dir), "--out", str(out), "--regressor", str(onnx),
            "--quick", "--steps", "4", "--max-images", "2", "--seed", "5"]
    assert main(argv) == 0
    err = capsys.readouterr().err
    planned = 2 * 3 + 2 * 4 * 3 + 6  # Table I: 2 images x 3 rows; II, III: 1 image x 4 x 3; IV: 1 image x 6
    assert f"eval: {planned} trials" in err and err.count("eval [") == planned
    for name in (JSON_FILE, MARKDOWN_FILE, TRAJECTORY_FILE, JOURNAL_FILE, *(curves_file(t) for t in ("I", "II", "III", "IV"))):
        assert (out / name).stat().st_size > 0, name
    info, records, tables = read_report(out / JSON_FILE)
    assert compute_tables(records) == tables and list(tables) == ["I", "II", "III", "IV"]
    assert info["quick"] and info["refine_config"]["steps"] == 4 and info["seed"] == 5 and info["images_in_split"] == 4
    assert info["table_one_images"] == [NAMES[0], NAMES[-1]] and len(info["ablation_images"]) == 1
    assert all(r.steps <= 4 for r in records) and {r.spec.method for r in records} == {"regressor", "inerf", "manifold", "latitude"}
    md = (out / MARKDOWN_FILE).read_text()
    assert "Quick run" in md and "## Table IV" in md and "| Regressor |" in md
    stored = json.loads((out / JSON_FILE).read_text())["trials"]

    assert main(argv) == 0  # same command again: every trial comes from the journal
    err = capsys.readouterr().err
    assert f"{planned} of {planned} trials already done" in err and "eval [" not in err
    assert json.loads((out / JSON_FILE).read_text())["trials"] == stored

    assert main(argv[:-1] + ["6"]) == 2  # another seed into the same report directory
    assert "plan key 'seed'" in capsys.readouterr().err


def test_table_one_is_skipped_without_a_regressor(scene, tmp_path, capsys):
    map_dir, flight_dir, _ = scene
    out = tmp_path / "report"
    argv = ["eval", "--map", str(map_dir), "--data", str(flight_dir), "--out", str(out), "--tables", "I,IV",
            "--quick", "--steps", "3", "--trials", "1"]
    assert main(argv) == 0
    info, records, tables = read_report(out / JSON_FILE)
    assert list(tables) == ["IV"] and "Table I skipped" in info["notes"][0]
    assert "Table I skipped" in (out / MARKDOWN_FILE).read_text()
    capsys.readouterr()
    assert main(argv[:7] + ["--tables", "I"]) == 2 and "nothing to run" in capsys.readouterr().err


@pytest.mark.parametrize("extra, message", [
    (["--tables", "II,V"], "--tables"), (["--trials", "0"], "--trials"), (["--split", "train"], "split directory"),
])
def test_bad_options_and_inputs_are_named(scene, tmp_path, capsys, extra, message):
    map_dir, flight_dir, _ = scene
    argv = ["eval", "--map", str(map_dir), "--data", str(flight_dir), "--out", str(tmp_path / "r")] + extra
    assert main(argv) == 2 and message in capsys.readouterr().err
    assert main(["eval", "--map", str(tmp_path), "--data", str(flight_dir), "--out", str(tmp_path / "r")]) == 2
    assert "manifest.json" in capsys.readouterr().err


def test_prior_only_measures_the_regressor_on_every_image(scene, tmp_path, capsys):
    map_dir, flight_dir, onnx = scene
    out = tmp_path / "report"
    argv = ["eval", "--map", str(map_dir), "--data", str(flight_dir), "--out", str(out), "--prior-only"]
    assert main(argv) == 2 and "--prior-only" in capsys.readouterr().err  # no --regressor
    assert main(argv + ["--regressor", str(onnx)]) == 0
    assert f"eval: {len(NAMES)} trials (I: {len(NAMES)} images x 1 row)" in capsys.readouterr().err
    info, records, tables = read_report(out / JSON_FILE)
    assert [r.spec.image for r in records] == NAMES and {r.spec.method for r in records} == {"regressor"}
    assert all(r.steps == 0 and r.c2w_final == r.c2w_initial for r in records)
    assert list(tables) == ["I"] and [row["method"] for row in tables["I"]] == ["regressor"]
    assert tables["I"][0]["translation_m"]["max"] == max(r.final_translation_m for r in records) > 0
    assert "prior only" in info["notes"][0] and (out / TRAJECTORY_FILE).stat().st_size > 0
