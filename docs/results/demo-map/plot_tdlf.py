"""TDLF from 8 m + 8 deg on the demo maps and candidates: final translation error per test image,
edge preset as bars, polished trials as markers. Reads the tdlf_trials.json of line-appearance/,
session-23/ and this folder (the demo map since session 24) and writes three figures:
line-appearance/tdlf.png (session 14's map and session 22's candidate), session-23/tdlf.png (and
the session-23 map) and this folder's tdlf.png (session 14's, session 23's and session 24's maps;
session 14's polished trials from ../localisation-eval/polished/).
Run from the repository root:

    python docs/results/demo-map/plot_tdlf.py
"""
import json
from pathlib import Path

import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

here = Path(__file__).parent
line_appearance = here / "line-appearance"
session_23 = here / "session-23"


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
                       marker="x+d"[k], color="k", s=60, zorder=3, label=f"{label}, polished")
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
s23 = json.loads((session_23 / "tdlf_trials.json").read_text())
s24 = json.loads((here / "tdlf_trials.json").read_text())
s14_polished = json.loads((here.parent / "localisation-eval" / "polished" / "trials_latitude.json").read_text())
s14_edge = s22["edge"]["committed"]["trials"]
s22_map = ("session-22 candidate", s22["edge"]["candidate"]["trials"], s22["polished_candidate"]["trials"])
s23_map = ("session-23 map", s23["edge"]["trials"], s23["polished"]["trials"])
s24_map = ("session-24 map (demo map)", s24["edge"]["trials"], s24["polished"]["trials"])
draw([("session-14 map", s14_edge, None), s22_map], line_appearance / "tdlf.png")
draw([("session-14 map", s14_edge, None), s22_map, s23_map], session_23 / "tdlf.png")
draw([("session-14 map", s14_edge, s14_polished["trials"]), s23_map, s24_map], here / "tdlf.png")
