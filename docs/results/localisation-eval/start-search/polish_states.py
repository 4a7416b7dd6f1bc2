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
import json
import sys
from pathlib import Path

import numpy as np

from latitude_edge.evaluation.plan import trial_seed
from latitude_edge.refine import optimiser
from latitude_edge.refine.metrics import pose_errors
from searched_trial import MAP, generator_text, searched_runner, trial_spec

out_path = Path(sys.argv[1])
jobs = [(job.split("@")[0], int(job.split("@")[1])) for job in sys.argv[2].split(",")]
runner = searched_runner()
state: dict = {}


def capture(renderer, camera, c2w, appearance, sampler, radius_m, config, history, notes, poll):
    state.update(c2w=np.asarray(c2w).tolist(), appearance=appearance.tensor().detach().tolist(), radius_m=radius_m,
                 generator=generator_text(sampler._gen))
    return c2w


optimiser._polish = capture
rows = json.loads(out_path.read_text())["trials"] if out_path.exists() else []
for image, start in jobs:
    seed = trial_seed(0, "IV", 0, start)
    state.clear()
    record = runner.run_one(trial_spec(image, seed))
    m, d = pose_errors(np.asarray(state["c2w"]), np.asarray(record.c2w_true))
    rows.append(dict(image=image, start=start, seed=seed, prepolish_m=m, prepolish_deg=d, c2w_true=record.c2w_true,
                     notes=record.notes, **state))
    print(image, start, f"{m:.4f} m {d:.4f} deg before the polish, {record.seconds:.0f} s", flush=True)
    out_path.write_text(json.dumps({"map": MAP, "preset": "searched", "trials": rows}))
