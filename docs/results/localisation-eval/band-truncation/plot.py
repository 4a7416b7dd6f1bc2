"""landscape.png from the landscape JSONs of this folder: the photometric error along the east
offset at the TDLF's first mask (40 % of the bands) and at full band, per image and map.

    python docs/results/localisation-eval/band-truncation/plot.py
"""
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

HERE = Path(__file__).parent
MAPS = [("landscape_demo_map.json", "session-5 demo map (26k steps)", "grey"),
        ("landscape_plain_8k.json", "plain, 8k steps", "tab:blue"),
        ("landscape_truncated_8k.json", "band-truncated, 8k steps", "tab:red"),
        ("landscape_finetuned.json", "demo map fine-tuned, band-truncated (s14)", "tab:green")]
docs = [(json.loads((HERE / f).read_text()), label, colour) for f, label, colour in MAPS if (HERE / f).exists()]
images = list(docs[0][0]["images"])
fig, axes = plt.subplots(2, len(images), figsize=(3.2 * len(images), 5.5), sharex=True)
for j, image in enumerate(images):
    for i, fraction in enumerate(("0.4", "1")):
        ax = axes[i, j]
        for doc, label, colour in docs:
            ax.plot(doc["east_m"], doc["images"][image][fraction], "o-", ms=3, color=colour, label=label)
        ax.axvline(0.0, color="k", lw=0.5)
        ax.set_title(f"{image}, bands k <= {float(fraction):.0%} L", fontsize=9)
        if j == 0:
            ax.set_ylabel("photometric MSE")
        if i == 1:
            ax.set_xlabel("east offset from the truth (m)")
axes[0, 0].legend(fontsize=7)
fig.tight_layout()
fig.savefig(HERE / "landscape.png", dpi=110)
