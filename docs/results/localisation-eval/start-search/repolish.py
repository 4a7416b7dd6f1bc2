"""Polish saved pre-polish states (`polish_states.py`) with the `searched` preset's polish and
optional overrides of its settings, exactly as `refine_pose` runs it from that state (session 28).
Run from the repository root, one thread:

    python docs/results/localisation-eval/start-search/repolish.py STATES.json OUT.json IMAGE@START[,...] [NAME=VALUE ...]

integer settings, e.g. ``polish_rays=16384`` or ``polish_iterations=40``. With no override it reproduces the committed
`searched` trial. Each row keeps the true and final metric DRB c2w, the polish's losses and note.
"""
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from latitude_edge.evaluation.runner import trial_config
from latitude_edge.refine import optimiser
from latitude_edge.refine.appearance import Appearance
from latitude_edge.refine.metrics import pose_errors
from latitude_edge.refine.pixel_sampling import PixelSampler
from latitude_edge.refine.result import RefineHistory
from searched_trial import generator_state, searched_runner, trial_spec

states = json.loads(Path(sys.argv[1]).read_text())["trials"]
out_path, picks = Path(sys.argv[2]), sys.argv[3].split(",")
overrides = {name: int(value) for name, value in (arg.split("=") for arg in sys.argv[4:])}
runner = searched_runner()
renderer = runner.renderer
rows = json.loads(out_path.read_text())["trials"] if out_path.exists() else []
for pick in picks:
    st = next(s for s in states if f"{s['image']}@{s['start']}" == pick)
    config = trial_config(trial_spec(st["image"], st["seed"]), runner.base).replace(**overrides)
    image, camera, _ = runner._image(st["image"])
    generator = torch.Generator().manual_seed(config.seed)
    sampler = PixelSampler(image, config.sampling, generator, detector=config.keypoints, max_keypoints=config.max_keypoints,
                           kernel=config.dilation_kernel, iterations=config.dilation_iterations)
    generator.set_state(generator_state(st["generator"]))
    c2w0 = np.asarray(st["c2w"], np.float64)
    appearance = Appearance("optimise", vector=torch.tensor(st["appearance"], dtype=torch.float32).requires_grad_(True))
    notes, history = [], RefineHistory(pose_steps=[-1], poses=[c2w0])
    t0 = time.perf_counter()
    # the refinement's own polish, renderer (the map's samples per ray) and frozen field
    with optimiser._frozen(renderer.model):
        c2w = optimiser._polish(renderer, camera, c2w0, appearance, sampler, st["radius_m"], config, history, notes, None)
    m, d = pose_errors(c2w, np.asarray(st["c2w_true"]))
    rows.append(dict(image=st["image"], start=st["start"], seed=st["seed"], overrides=overrides, prepolish_m=st["prepolish_m"],
                     final_m=m, final_deg=d, seconds=time.perf_counter() - t0, notes=notes,
                     polish_losses=history.polish_losses, c2w_true=st["c2w_true"], c2w_final=c2w.tolist()))
    print(pick, overrides, f"{m:.4f} m {d:.4f} deg", notes[-1], f"{time.perf_counter() - t0:.0f} s", flush=True)
    out_path.write_text(json.dumps({"states": sys.argv[1], "trials": rows}, indent=1))
