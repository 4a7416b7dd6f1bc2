"""Final translation error of the twelve 8 m + 8 deg starts on the demo map: `robust` against
`searched` (robust after the start search), written to start_search.png; and `searched` before
its polish, after it on 8192 pixels and after it on 16384 pixels (section 4), written to
polish.png. Reads ../../demo-map/tdlf_trials.json (robust, robust_more_starts) and this folder's
trials.json, polish_states.json and polish_16384.json. Run from the repository root:

    python docs/results/localisation-eval/start-search/plot.py
"""
import json
from pathlib import Path

import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

here = Path(__file__).parent
earlier = json.loads((here.parent.parent / "demo-map" / "tdlf_trials.json").read_text())
robust = earlier["robust"]["trials"] + earlier["robust_more_starts"]["trials"]
searched = {r["seed"]: r for r in json.loads((here / "trials.json").read_text())["trials"]}
labels = [f"{r['image']}\nstart {k}" for k, r in enumerate(robust)]
x = np.arange(len(robust))
fig, ax = plt.subplots(figsize=(11, 3.8))
ax.bar(x - 0.2, [r["final_m"] for r in robust], 0.4, label="robust")
ax.bar(x + 0.2, [searched[r["seed"]]["final_m"] for r in robust], 0.4, label="searched (robust + start search)")
ax.axhline(8.0, color="grey", lw=0.8, ls="--", label="start (8 m)")
ax.set_yscale("log")


def finish(fig, ax, name: str) -> None:
    ax.axhline(0.10, color="k", lw=0.8, ls=":", label="issue 6 bar (mean 0.10 m)")
    ax.set_xticks(x, labels, fontsize=7)
    ax.set_ylabel("final translation error (m)")
    ax.set_title("manifold + TDLF from 8 m + 8 deg on the demo map, alpha0 40 %")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(here / name, dpi=120)
    print(here / name)


finish(fig, ax, "start_search.png")

states = {r["seed"]: r for r in json.loads((here / "polish_states.json").read_text())["trials"]}
dense = {r["seed"]: r for r in json.loads((here / "polish_16384.json").read_text())["trials"]}
series = [("before the polish", [states[r["seed"]]["prepolish_m"] for r in robust]),
          ("polish on 8192 pixels (searched)", [searched[r["seed"]]["final_m"] for r in robust]),
          ("polish on 16384 pixels", [dense[r["seed"]]["final_m"] for r in robust])]
fig, ax = plt.subplots(figsize=(11, 3.8))
for k, (label, values) in enumerate(series):
    ax.bar(x + 0.27 * (k - 1), values, 0.27, label=f"{label}: mean {np.mean(values):.3f} m")
finish(fig, ax, "polish.png")
