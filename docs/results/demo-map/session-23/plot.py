"""TDLF from 8 m + 8 deg on the demo-map candidates: final translation error per test image, edge
preset as bars, polished trials as crosses. Reads line-appearance/'s and this folder's
tdlf_trials.json and writes two figures: line-appearance/tdlf.png (the committed map and session
22's candidate) and this folder's tdlf.png (those and the session-23 map). Run from the
repository root:

    python docs/results/demo-map/session-23/plot.py
"""
import json
from pathlib import Path

import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

here = Path(__file__).parent
line_appearance = here.parent / "line-appearance"


def draw(maps: list[tuple[str, list[dict], list[dict] | None]], out: Path) -> None:
    """One bar group per test image: for each (label, edge-preset trials, polished trials or None)."""
    images = [r["image"] for r in maps[0][1]]
    x = np.arange(len(images))
    width = 0.8 / len(maps)
    fig, ax = plt.subplots(figsize=(11, 3.8))
    for k, (label, edge, polished) in enumerate(maps):
        offset = (k - (len(maps) - 1) / 2) * width
        final = {r["image"]: r["final_m"] for r in edge}
        ax.bar(x + offset, [final[i] for i in images], width, label=f"{label}, edge")
        if polished:
            ax.scatter([images.index(r["image"]) + offset for r in polished], [r["final_m"] for r in polished],
                       marker="x+"[k % 2], color="k", s=60, zorder=3, label=f"{label}, polished")
    ax.axhline(8.0, color="grey", lw=0.8, ls="--", label="start (8 m)")
    ax.set_yscale("log")
    ax.set_xticks(x, images)
    ax.set_xlabel("test-flight image")
    ax.set_ylabel("final translation error (m)")
    ax.set_title("manifold + TDLF from 8 m + 8 deg, alpha0 40 %")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    print(out)


s22 = json.loads((line_appearance / "tdlf_trials.json").read_text())
s23 = json.loads((here / "tdlf_trials.json").read_text())
maps = [("committed map (session 14)", s22["edge"]["committed"]["trials"], None),
        ("session-22 candidate", s22["edge"]["candidate"]["trials"], s22["polished_candidate"]["trials"]),
        ("session-23 map", s23["edge"]["trials"], s23["polished"]["trials"])]
draw(maps[:2], line_appearance / "tdlf.png")
draw(maps, here / "tdlf.png")
