"""Where the demo map's own photometric minimum lies: the polished preset's Levenberg-Marquardt
polish (pose and appearance, 8192 fixed pixels, full bandwidth, the map's samples per ray),
started at the *true* pose of each test-flight image, with no Adam steps before it (one step at
a vanishing learning rate, so the appearance warm-up still fits the vector there). The distance
it ends from the truth is a floor under what any start can reach with this objective on this
map. Run from the repository root, one thread:

    python docs/results/demo-map/floor/floor.py MAP OUT.json IMAGE[,IMAGE...] [SEED [POLISH_RAYS [ROBUST_SCALE]]]

SEED picks the pixels (default 0); POLISH_RAYS their count (default the preset's 8192); ROBUST_SCALE
the polish's Cauchy scale (default none: least squares).
"""
import json
import sys
from pathlib import Path

import numpy as np
import torch

from latitude_edge.dataset import load_dataset
from latitude_edge.evaluation.images import undistort_image
from latitude_edge.maps.tile_pack import load_map
from latitude_edge.refine import preset, refine_pose
from latitude_edge.refine.metrics import pose_errors

torch.set_num_threads(1)
map_dir, out_path, images = sys.argv[1], Path(sys.argv[2]), sys.argv[3].split(",")
seed = int(sys.argv[4]) if len(sys.argv) > 4 else 0
polish_rays = int(sys.argv[5]) if len(sys.argv) > 5 else preset("polished").polish_rays
robust = float(sys.argv[6]) if len(sys.argv) > 6 else None
_, renderer = load_map(map_dir)
dataset = load_dataset(Path("runs/testflight-seed0"), ("test",))
config = preset("polished", steps=1, lr=1e-12, schedule="full", coarse_samples=None, fine_samples=None,
                precise_from_step=None, convergence=False, average_last_steps=0, eval_rays=8192, polish_rays=polish_rays,
                polish_robust_scale=robust, seed=seed)
rows = []
for image in images:
    record = dataset.record(image)
    rgb, camera = undistort_image(dataset.load_rgb(record), record.camera)
    truth = np.asarray(record.c2w_metric, np.float64)
    result = refine_pose(rgb, camera, truth, renderer, config)
    final_m, final_deg = pose_errors(result.c2w, truth)
    rows.append(dict(image=image, seed=seed, polish_rays=polish_rays, robust_scale=robust, final_m=final_m, final_deg=final_deg,
                     residual_at_truth=result.initial_residual, residual_final=result.final_residual,
                     polish_losses=result.history.polish_losses, seconds=result.wall_time_s,
                     c2w_true=truth.tolist(), c2w_final=result.c2w.tolist()))
    print(json.dumps({k: v for k, v in rows[-1].items() if not k.startswith("c2w")}), flush=True)
out_path.write_text(json.dumps({"map": map_dir, "config": config.to_dict(), "trials": rows}, indent=1))
