"""Refinements from 8 m + 8 deg (Table IV's start) on chosen test-flight images of a
map, for manifold + TDLF (``latitude``) and manifold only, with a refinement preset (default the
eval's edge) and the eval's Table IV seeds (image i of the list gets ``trial_seed(0, "IV", 0, i)``).
Run from the repository root, one thread:

    python docs/results/localisation-eval/band-truncation/trials.py MAP OUT.json IMAGE[,IMAGE...] [METHOD,... [FIRST [PRESET [ALPHA0]]]]

METHODs: ``latitude`` (manifold + TDLF) and/or ``manifold`` (default both); FIRST: the list
position of the first IMAGE for the seeds (default 0), so a later batch of images continues the
seed sequence of an earlier one; PRESET: the refinement preset (default ``edge``; ``thorough``:
edge stretched over 900 steps of 512 rays; ``polished``: thorough, then a Levenberg-Marquardt
polish; ``robust``: polished on Cauchy's cost; ``searched``: robust after a search over the start's
pitch and yaw); ALPHA0: TDLF's first share of the bands (default 0.4;
Table IV starts every alpha0 from the same pose). Each row keeps the true and final metric
DRB c2w (3, 4), the photometric residuals at the initial and final pose and the refinement's notes.
"""
import json
import sys
from pathlib import Path

import torch

from latitude_edge.dataset import load_dataset
from latitude_edge.evaluation.plan import TrialSpec, trial_seed
from latitude_edge.evaluation.runner import TrialRunner
from latitude_edge.maps.tile_pack import load_map
from latitude_edge.refine.config import preset

torch.set_num_threads(1)
map_dir, out_path, images = sys.argv[1], Path(sys.argv[2]), sys.argv[3].split(",")
methods = sys.argv[4].split(",") if len(sys.argv) > 4 else ["latitude", "manifold"]
first = int(sys.argv[5]) if len(sys.argv) > 5 else 0
preset_name = sys.argv[6] if len(sys.argv) > 6 else "edge"
alpha0 = float(sys.argv[7]) if len(sys.argv) > 7 else 0.4
_, renderer = load_map(map_dir)
runner = TrialRunner(load_dataset(Path("runs/testflight-seed0"), ("test",)), renderer, preset(preset_name))
rows = []
for i, image in enumerate(images, start=first):
    seed = trial_seed(0, "IV", 0, i)
    for method in methods:
        spec = TrialSpec(f"IV/8 m + 8 deg/{method}/{image}", "IV", "8 m + 8 deg", method, image, seed,
                         direction="horizontal", translation_m=8.0, rotation_deg=8.0,
                         alpha0=alpha0 if method == "latitude" else None)
        r = runner.run_one(spec)
        rows.append(dict(image=image, method=method, alpha0=spec.alpha0, seed=seed, initial_m=r.initial_translation_m,
                         initial_deg=r.initial_rotation_deg, final_m=r.final_translation_m,
                         final_deg=r.final_rotation_deg, steps=r.steps, seconds=r.seconds,
                         initial_residual=r.initial_residual, final_residual=r.final_residual, notes=r.notes,
                         c2w_true=r.c2w_true, c2w_final=r.c2w_final))
        print(json.dumps(rows[-1]), flush=True)
out_path.write_text(json.dumps({"map": map_dir, "preset": preset_name, "trials": rows}, indent=1))
