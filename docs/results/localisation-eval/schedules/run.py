"""The TDLF row of the committed Tables II/III (4 m, 8 m, 4 deg, 8 deg) rerun on one image with other band schedules:
same starts, seeds and refinement config, only the schedule swapped. Usage: run.py IMAGE SCHEDULES(comma) OUT.json"""
import json, sys
import torch
torch.set_num_threads(1)
from pathlib import Path
from latitude_edge.dataset import load_dataset
from latitude_edge.maps.tile_pack import load_map
from latitude_edge.refine import refine_pose, pose_errors
from latitude_edge.refine.config import RefineConfig
from latitude_edge.evaluation.perturbation import perturb_pose
from latitude_edge.evaluation.images import undistort_image
IMAGE, SCHEDULES, OUT = sys.argv[1], tuple(sys.argv[2].split(',')), sys.argv[3]
ev = json.load(open('docs/results/localisation-eval/ablation/eval.json'))  # run from the repository root
base = RefineConfig(**ev['info']['refine_config'])
ds = load_dataset(Path('runs/testflight-seed0'), (ev['info']['split'],))  # the eval's --data
_, renderer = load_map('latitude_edge/assets/demo/map')
rec = ds.record(IMAGE)
rgb, cam = undistort_image(ds.load_rgb(rec), rec.camera)
truth = rec.c2w_metric
out = []
for key in [f'{c}/latitude/{IMAGE}' for c in ('II/4 m', 'II/8 m', 'III/4 deg', 'III/8 deg')]:
    t = next(x for x in ev['trials'] if x['key'] == key)
    start = perturb_pose(truth, t['translation_m'], float(t['rotation_deg'] or 0.0), t['seed'], t['direction']).c2w
    for schedule in SCHEDULES:
        cfg = base.replace(parametrisation='tangent', schedule=schedule, alpha0=None, seed=t['seed'])
        r = refine_pose(rgb, cam, start, renderer, cfg)
        e = pose_errors(r.c2w, truth)
        row = dict(key=key, schedule=schedule, tdlf_final_m=t['final_translation_m'], final_m=e[0], final_deg=e[1], steps=r.steps, seconds=r.wall_time_s)
        out.append(row); print(row, flush=True)
json.dump(out, open(OUT, 'w'), indent=1)
