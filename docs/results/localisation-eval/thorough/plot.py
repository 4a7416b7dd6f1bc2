"""curves.png: translation error against step from 8 m + 8 deg under each budget of
budget_exploration.json (this folder) beside the edge preset's Table IV runs
(../alpha0/trials.jsonl, alpha0 40 %), with the thorough preset's averaged results marked.

    python docs/results/localisation-eval/thorough/plot.py
"""
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

HERE = Path(__file__).parent
exploration = json.loads((HERE / "budget_exploration.json").read_text())
edge = {}
for line in (HERE.parent / "alpha0" / "trials.jsonl").read_text().splitlines()[1:]:
    r = json.loads(line)
    if r["alpha0"] == 0.4 and r["method"] == "latitude":
        edge[r["image"]] = list(zip(r["curve"]["pose_steps"], r["curve"]["translation_m"]))
images = [t["image"] for t in exploration["runs"][-1]["trials"]]
colours = {"A": "tab:blue", "B": "tab:orange", "C": "tab:red"}
fig, axes = plt.subplots(1, len(images), figsize=(3.6 * len(images), 3.6), sharey=True)
for ax, image in zip(axes, images):
    if image in edge:
        s, e = zip(*edge[image])
        ax.plot(s, e, color="grey", label="edge: 300 x 256 rays")
    for run in exploration["runs"]:
        for t in run["trials"]:
            if t["image"] != image:
                continue
            s, e, _ = zip(*t["curve_every_10_steps"])
            ax.plot(s, e, color=colours[run["run"][0]], label=run["run"].split(" (")[0], lw=1)
            if "mean_of_last_90_m" in t:
                ax.plot([t["steps"]], [t["mean_of_last_90_m"]], "k*", ms=9, label="thorough: mean of the last 90 (C)")
    ax.axhline(0.10, color="k", ls=":", lw=0.8)
    ax.set_yscale("log")
    ax.set_title(image, fontsize=9)
    ax.set_xlabel("step")
axes[0].set_ylabel("translation error (m)")
axes[0].legend(fontsize=7, loc="lower left")
fig.suptitle("TDLF from 8 m + 8 deg on the demo map: budget (dotted: issue 6's 0.10 m)", fontsize=10)
fig.tight_layout()
fig.savefig(HERE / "curves.png", dpi=110)
