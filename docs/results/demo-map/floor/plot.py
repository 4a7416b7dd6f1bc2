"""The floor study's figure: per test image, how far the polish walks from the true pose
(floor_trials.json: least squares on two pixel sets, Cauchy's cost at scale 0.1 and 0.05) as
bars, and where the refinements from 8 m + 8 deg end (../tdlf_trials.json: the polished and
robust presets, and robust's four fresh starts, those beyond the axis drawn at its top) as
markers. Run from the repository root:

    python docs/results/demo-map/floor/plot.py
"""
import json
from pathlib import Path

import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

here = Path(__file__).parent
floor = json.loads((here / "floor_trials.json").read_text())
trials = json.loads((here.parent / "tdlf_trials.json").read_text())
images = sorted(r["image"] for r in floor["runs"][0]["trials"])
x = np.arange(len(images))
width = 0.8 / len(floor["runs"])
top = 0.3  # metres: the fresh starts that diverged are drawn at the axis' top
fig, ax = plt.subplots(figsize=(11, 4))
for k, run in enumerate(floor["runs"]):
    final = {r["image"]: r["final_m"] for r in run["trials"]}
    offset = (k - (len(floor["runs"]) - 1) / 2) * width
    ax.bar([i + offset for i, im in enumerate(images) if im in final], [final[im] for im in images if im in final],
           width, label=f"from the truth: {run['label'].split(' (')[0]}")
for marker, name, label in (("x", "polished", "polished preset"), ("d", "robust", "robust preset"),
                            ("^", "robust_more_starts", "robust preset, fresh starts (clipped at the top)")):
    rows = trials[name]["trials"]
    ax.scatter([images.index(r["image"]) for r in rows], [min(r["final_m"], 0.97 * top) for r in rows], marker=marker,
               color="k", s=60, zorder=3, label=f"from 8 m + 8 deg: {label}")
ax.axhline(0.10, color="grey", lw=0.8, ls="--", label="issue 6's bar on the mean (0.10 m)")
ax.set_ylim(0, top)
ax.set_xticks(x, images)
ax.set_xlabel("test-flight image")
ax.set_ylabel("distance from the true pose (m)")
ax.set_title("demo map: where the Levenberg-Marquardt polish ends")
ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
fig.tight_layout()
fig.savefig(here / "floor.png", dpi=120)
print(here / "floor.png")
