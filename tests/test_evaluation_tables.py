"""Tables, report files and the resumable journal from synthetic trial records (no rendering)."""

import json

import numpy as np
import pytest

from latitude_edge.evaluation import paper
from latitude_edge.evaluation.journal import JOURNAL_FILE, TrialJournal
from latitude_edge.evaluation.plan import plan_trials
from latitude_edge.evaluation.records import ErrorCurve, TrialRecord
from latitude_edge.evaluation.report import JSON_FILE, MARKDOWN_FILE, TRAJECTORY_FILE, curves_file, read_report, write_report
from latitude_edge.evaluation.tables import compute_tables, error_stats
from latitude_edge.frames import GeoReference

NAMES = [f"{k:06d}" for k in range(5)]


def fake_records(seed: int = 0) -> list[TrialRecord]:
    """One record per planned trial of every table; errors drawn from a seeded generator."""
    rng = np.random.default_rng(seed)
    out = []
    for k, spec in enumerate(plan_trials(["I", "II", "III", "IV"], NAMES, NAMES[:3], seed=seed)):
        truth = np.concatenate([np.eye(3), np.array([[-40.0], [5.0 + 3 * NAMES.index(spec.image)], [8.0]])], 1)
        final = truth.copy()
        final[:, 3] += rng.normal(0, 1, 3)
        t1, r1 = float(np.linalg.norm(final[:, 3] - truth[:, 3])), float(rng.uniform(0, 5))
        steps = int(rng.integers(20, 40))
        refined = spec.method != "regressor"
        curve = ErrorCurve(list(rng.uniform(0.001, 0.1, steps)), [-1, 9, steps - 1], [8.0, 3.0, t1], [8.0, 2.0, r1]) \
            if refined else ErrorCurve()
        out.append(TrialRecord(spec, truth.tolist(), truth.tolist(), final.tolist(), 8.0, 8.0, t1, r1,
                               float(rng.uniform(1, 3)), steps if refined else 0, "max_steps" if refined else "prior",
                               0.05 if refined else None, 0.01 if refined else None, [], curve))
    return out


def test_error_stats_match_hand_computed_values():
    s = error_stats([1.0, 2.0, 3.0, 6.0])
    assert (s["max"], s["mean"], s["min"], s["median"]) == (6.0, 3.0, 1.0, 2.5)
    assert s["rmse"] == pytest.approx(np.sqrt(50 / 4)) and s["std"] == pytest.approx(np.sqrt(3.5))
    assert s["rmse"] ** 2 == pytest.approx(s["mean"] ** 2 + s["std"] ** 2)  # population std, as the paper's Table I
    # The paper's own Table I rows satisfy the same identity (to its rounding).
    for rows in paper.TABLE_ONE.values():
        for mx, mean, mn, rmse, std in rows.values():
            assert rmse ** 2 == pytest.approx(mean ** 2 + std ** 2, abs=0.2 * rmse + 0.01) or mn > mean  # Mill 19 iNeRF misprint
    assert np.isnan(error_stats([])["mean"])


def test_tables_group_the_trials_as_the_paper_does():
    records = fake_records()
    tables = compute_tables(records)
    assert list(tables) == ["I", "II", "III", "IV"]
    assert [r["method"] for r in tables["I"]] == ["regressor", "inerf", "latitude"] and all(r["n"] == 5 for r in tables["I"])
    ours = [r for r in records if r.spec.table == "I" and r.spec.method == "latitude"]
    row = tables["I"][2]
    assert row["translation_m"]["mean"] == pytest.approx(np.mean([r.final_translation_m for r in ours]))
    assert row["translation_m"]["max"] == max(r.final_translation_m for r in ours)
    assert row["seconds_per_pose"] == pytest.approx(np.mean([r.seconds for r in ours]))
    assert [(r["initial_error"], r["method"], r["manifold"], r["tdlf"]) for r in tables["II"][:3]] == [
        (4.0, "inerf", False, False), (4.0, "manifold", True, False), (4.0, "latitude", True, True)]
    assert len(tables["II"]) == len(tables["III"]) == 12 and all(r["n"] == 3 for r in tables["II"])
    assert [r["alpha0"] for r in tables["IV"]] == [0.0, 0.1, 0.3, 0.4, 0.5, 0.7]
    twelve_deg = [r for r in records if r.spec.table == "III" and r.spec.condition == "12 deg" and r.spec.method == "manifold"]
    got = next(r for r in tables["III"] if r["condition"] == "12 deg" and r["method"] == "manifold")
    assert got["rotation_deg"]["mean"] == pytest.approx(np.mean([r.final_rotation_deg for r in twelve_deg]))
    assert set(compute_tables([r for r in records if r.spec.table == "IV"])) == {"IV"}


def test_report_json_recomputes_the_tables_and_markdown_shows_the_paper(tmp_path):
    records = fake_records(1)
    info = {"map": "m", "data": "d", "split": "test", "seed": 1, "direction": "horizontal", "sizes": "I: 5 images",
            "refine_config": {"steps": 40}, "notes": ["a note"]}
    written = write_report(tmp_path, info, records, GeoReference(47.37, 8.54, 408.0))
    names = {p.name for p in written}
    assert {JSON_FILE, MARKDOWN_FILE, TRAJECTORY_FILE} | {curves_file(t) for t in ("I", "II", "III", "IV")} == names
    for p in written:
        assert p.stat().st_size > 500
    info_back, back, stored = read_report(tmp_path / JSON_FILE)
    assert info_back == info and [r.to_dict() for r in back] == [r.to_dict() for r in records]
    assert compute_tables(back) == stored == json.loads(json.dumps(compute_tables(records)))
    md = (tmp_path / MARKDOWN_FILE).read_text()
    for text in ("## Table I", "## Table II", "## Table III", "## Table IV", "| 12.36 | 17.52 |", "| 0.05 | 0.11 |", "| 22.78 | 8.81 |",
                 "| 7.81 | 28.92 |", "200.07 / 34.10 | 0.69 / 7.92", "note: a note", "![trajectory.png](trajectory.png)", "s/pose"):
        assert text in md, text
    ours = stored["I"][2]["translation_m"]["mean"]
    assert f"{ours:.3f}" in md


def test_report_reader_names_the_file_and_key(tmp_path):
    write_report(tmp_path, {}, fake_records()[:3])
    path = tmp_path / JSON_FILE
    doc = json.loads(path.read_text())
    doc["version"] = 99
    path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=r"eval\.json: key 'version'"):
        read_report(path)
    doc["version"] = 1
    del doc["trials"][1]["c2w_final"]
    path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=r"trials\[1\]: missing key\(s\) \['c2w_final'\]"):
        read_report(path)


def test_journal_resumes_equal_plans_and_refuses_others(tmp_path):
    plan = {"seed": 0, "tables": ["I"]}
    records = fake_records()[:3]
    journal = TrialJournal(tmp_path, plan)
    assert journal.done == {}
    for r in records[:2]:
        journal.append(r)
    with (tmp_path / JOURNAL_FILE).open("a") as f:
        f.write('{"key": "cut sho')  # an interrupted write
    again = TrialJournal(tmp_path, dict(plan))
    assert [r.to_dict() for r in again.done.values()] == [r.to_dict() for r in records[:2]]
    again.append(records[2])
    assert len(TrialJournal(tmp_path, plan).done) == 3
    with pytest.raises(ValueError, match=r"trials\.jsonl: holds trials of another run \(plan key 'seed'"):
        TrialJournal(tmp_path, {"seed": 1, "tables": ["I"]})
