"""Run `searched` trials from 8 m + 8 deg up to the polish and save the state the polish starts
from, skipping the polish itself (session 28). From a saved state, `repolish.py` runs exactly the
polish that `refine_pose` would run (checked: it reproduces the committed final pose to the bit),
so polish variants cost a polish each instead of a whole trial. Run from the repository root, one
thread:

    python docs/results/localisation-eval/start-search/polish_states.py OUT.json IMAGE@START[,IMAGE@START...]

START is the trial's position in the seed sequence of trials.json (seed ``trial_seed(0, "IV", 0, START)``).
Each state holds the metric DRB c2w the polish starts from (the mean of the last 90 Adam iterates),
the appearance vector, the search radius for the polish's cells, and the pixel generator's state
(base64) from which the polish draws its pixels. The optimiser's private ``_polish`` is wrapped to
capture its arguments: a measurement hook, not an API.
"""
import base64
import json
import sys
from pathlib import Path

import numpy as np
import torch

from latitude_edge.dataset import load_dataset
from latitude_edge.evaluation.plan import TrialSpec, trial_seed
from latitude_edge.evaluation.runner import TrialRunner
from latitude_edge.maps.tile_pack import load_map
from latitude_edge.refine import optimiser
from latitude_edge.refine.config import preset
from latitude_edge.refine.metrics import pose_errors

torch.set_num_threads(1)
out_path = Path(sys.argv[1])
jobs = [(job.split("@")[0], int(job.split("@")[1])) for job in sys.argv[2].split(",")]
_, renderer = load_map("latitude_edge/assets/demo/map")
runner = TrialRunner(load_dataset(Path("runs/testflight-seed0"), ("test",)), renderer, preset("searched"))
state: dict = {}


def capture(renderer, camera, c2w, appearance, sampler, radius_m, config, history, notes, poll):
    state.update(c2w=np.asarray(c2w).tolist(), appearance=appearance.tensor().detach().tolist(), radius_m=radius_m,
                 generator=base64.b64encode(sampler._gen.get_state().numpy().tobytes()).decode())
    return c2w


optimiser._polish = capture
rows = json.loads(out_path.read_text())["trials"] if out_path.exists() else []
for image, start in jobs:
    seed = trial_seed(0, "IV", 0, start)
    spec = TrialSpec(f"IV/8 m + 8 deg/latitude/{image}", "IV", "8 m + 8 deg", "latitude", image, seed,
                     direction="horizontal", translation_m=8.0, rotation_deg=8.0, alpha0=0.4)
    state.clear()
    record = runner.run_one(spec)
    m, d = pose_errors(np.asarray(state["c2w"]), np.asarray(record.c2w_true))
    rows.append(dict(image=image, start=start, seed=seed, prepolish_m=m, prepolish_deg=d, c2w_true=record.c2w_true,
                     notes=record.notes, **state))
    print(image, start, f"{m:.4f} m {d:.4f} deg before the polish, {record.seconds:.0f} s", flush=True)
    out_path.write_text(json.dumps({"map": "latitude_edge/assets/demo/map", "preset": "searched", "trials": rows}))
