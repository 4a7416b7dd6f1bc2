"""The photometric error along the line from the true pose (s = 0) to the thorough preset's
result (s = 1) of one test image, rotation and translation interpolated together (geodesically).
At each pose the appearance vector is fitted first (150 steps of 1024 pixels, full band), then
the MSE is taken over 16 384 fixed pixels at the map's own samples per ray. Poses from
result_poses.json (this folder); one thread, about a minute per pose:

    python docs/results/localisation-eval/thorough/valley.py IMAGE [S,S,...]
"""
import json
import sys
from pathlib import Path

import numpy as np
import torch

from latitude_edge.dataset import load_dataset
from latitude_edge.evaluation.images import undistort_image
from latitude_edge.geometry import so3_exp, so3_log
from latitude_edge.maps.tile_pack import load_map
from latitude_edge.refine import preset, refine_pose

torch.set_num_threads(1)
HERE = Path(__file__).parent
image = sys.argv[1]
positions = [float(s) for s in sys.argv[2].split(",")] if len(sys.argv) > 2 else [-0.5, 0.0, 0.5, 1.0, 1.5]
poses = json.loads((HERE / "result_poses.json").read_text())["images"][image]
truth, result = np.array(poses["c2w_true"]), np.array(poses["c2w_thorough"])
_, renderer = load_map("latitude_edge/assets/demo/map")
dataset = load_dataset(Path("runs/testflight-seed0"), ("test",))
record = dataset.record(image)
rgb, camera = undistort_image(dataset.load_rgb(record), record.camera)
# One step at a vanishing learning rate: the pose stays put, the appearance warm-up fits the
# vector there, and the reported initial residual is the MSE after that fit.
fit = preset("edge", steps=1, lr=1e-12, appearance_warmup_steps=150, rays_per_step=1024, eval_rays=16384,
             coarse_samples=None, fine_samples=None, precise_from_step=None, convergence=False, schedule="full", seed=3)
w = so3_log(torch.tensor(truth[:, :3].T @ result[:, :3])).numpy()
for s in positions:
    r = truth[:, :3] @ so3_exp(torch.tensor(s * w)).numpy()
    t = truth[:, 3] + s * (result[:, 3] - truth[:, 3])
    res = refine_pose(rgb, camera, np.concatenate([r, t[:, None]], 1), renderer, fit)
    print(json.dumps({"image": image, "s": s, "mse": res.initial_residual}), flush=True)
