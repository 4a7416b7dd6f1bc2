"""errors.png: final translation and rotation error per test image from 8 m + 8 deg, the
thorough preset (../thorough/trials_latitude.json) beside the polished one (trials_latitude.json,
this folder), with issue 6's bars (0.10 m, 0.2 deg) drawn.

    python docs/results/localisation-eval/polished/plot.py
"""
import json
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

HERE = Path(__file__).parent
runs = {"thorough": json.loads((HERE.parent / "thorough" / "trials_latitude.json").read_text())["trials"],
        "polished": json.loads((HERE / "trials_latitude.json").read_text())["trials"]}
images = [t["image"] for t in runs["polished"]]
fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
for ax, key, unit, bar in ((axes[0], "final_m", "m", 0.10), (axes[1], "final_deg", "deg", 0.2)):
    for k, (name, trials) in enumerate(runs.items()):
        by_image = {t["image"]: t[key] for t in trials}
        values = [by_image[i] for i in images]
        ax.bar(np.arange(len(images)) + (k - 0.5) * 0.38, values, 0.38,
               label=f"{name} (mean {np.mean(values):.3f} {unit})")
    ax.axhline(bar, color="black", linestyle="--", linewidth=1, label=f"issue 6 bar: mean {bar} {unit}")
    ax.set_xticks(np.arange(len(images)), images, rotation=45)
    ax.set_ylabel(f"final error ({unit})")
    ax.legend(fontsize=8)
axes[0].set_title("translation, manifold + TDLF from 8 m + 8 deg")
axes[1].set_title("rotation")
fig.tight_layout()
fig.savefig(HERE / "errors.png", dpi=110)
print(f"wrote {HERE / 'errors.png'}")
