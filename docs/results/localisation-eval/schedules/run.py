"""Committed eval trials rerun with other band schedules: the same start (the trial's seeded
perturbation of the true pose), seed, map, test flight and refinement config, only the schedule
swapped (alpha0 left to the schedule's default). Run from the repository root, one thread:

    python docs/results/localisation-eval/schedules/run.py EVAL_JSON KEY[,KEY...] SCHEDULE[,SCHEDULE...] OUT.json

KEYs are trial keys of EVAL_JSON (e.g. ``II/4 m/latitude/000000``); final errors go to OUT.json.
"""
import json
import sys
from pathlib import Path

import torch

from latitude_edge.dataset import load_dataset
from latitude_edge.evaluation.images import undistort_image
from latitude_edge.evaluation.perturbation import perturb_pose
from latitude_edge.maps.tile_pack import load_map
from latitude_edge.refine import pose_errors, refine_pose
from latitude_edge.refine.config import RefineConfig

torch.set_num_threads(1)
eval_json, keys, schedules, out_path = sys.argv[1], sys.argv[2].split(","), sys.argv[3].split(","), sys.argv[4]
ev = json.load(open(eval_json))
base = RefineConfig(**ev["info"]["refine_config"])
dataset = load_dataset(Path("runs/testflight-seed0"), (ev["info"]["split"],))  # the eval's --data
_, renderer = load_map("latitude_edge/assets/demo/map")
rows = []
for key in keys:
    trial = next(t for t in ev["trials"] if t["key"] == key)
    record = dataset.record(trial["image"])
    rgb, camera = undistort_image(dataset.load_rgb(record), record.camera)
    truth = record.c2w_metric
    start = perturb_pose(truth, trial["translation_m"], float(trial["rotation_deg"] or 0.0), trial["seed"], trial["direction"]).c2w
    for schedule in schedules:
        config = base.replace(parametrisation="tangent", schedule=schedule, alpha0=None, seed=trial["seed"])
        result = refine_pose(rgb, camera, start, renderer, config)
        final_m, final_deg = pose_errors(result.c2w, truth)
        row = dict(key=key, schedule=schedule, committed_final_m=trial["final_translation_m"], final_m=final_m,
                   final_deg=final_deg, steps=result.steps, seconds=result.wall_time_s)
        rows.append(row)
        print(row, flush=True)
json.dump(rows, open(out_path, "w"), indent=1)
