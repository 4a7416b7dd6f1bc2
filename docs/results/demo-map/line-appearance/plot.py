"""TDLF from 8 m + 8 deg on the committed demo map and on the session-22 candidate: final translation
error per test image (edge preset; the candidate's two polished trials beside them), read from
tdlf_trials.json and written to tdlf.png. Run from the repository root:

    python docs/results/demo-map/line-appearance/plot.py
"""
import json
from pathlib import Path

import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

here = Path(__file__).parent
doc = json.loads((here / "tdlf_trials.json").read_text())
images = [r["image"] for r in doc["edge"]["committed"]["trials"]]
x = np.arange(len(images))
fig, ax = plt.subplots(figsize=(10, 3.6))
for k, (name, label) in enumerate((("committed", "committed map (session 14), edge"), ("candidate", "candidate (session 22), edge"))):
    final = {r["image"]: r["final_m"] for r in doc["edge"][name]["trials"]}
    ax.bar(x + (k - 0.5) * 0.38, [final[i] for i in images], 0.38, label=label)
polished = {r["image"]: r["final_m"] for r in doc["polished_candidate"]["trials"]}
ax.scatter([images.index(i) + 0.19 for i in polished], list(polished.values()), marker="x", color="k", zorder=3,
           label="candidate, polished")
ax.axhline(8.0, color="grey", lw=0.8, ls="--", label="start (8 m)")
ax.set_yscale("log")
ax.set_xticks(x, images)
ax.set_xlabel("test-flight image")
ax.set_ylabel("final translation error (m)")
ax.set_title("manifold + TDLF from 8 m + 8 deg, alpha0 40 %")
ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
fig.tight_layout()
fig.savefig(here / "tdlf.png", dpi=120)
print(here / "tdlf.png")
