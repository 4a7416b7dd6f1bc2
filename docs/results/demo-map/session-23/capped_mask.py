"""The band-truncation study's trials.py with TDLF's mask capped at CAP x L: bands above it (and
the hash levels that read them) stay off for the whole refinement. Run from the repository root:

    CAP=0.75 python docs/results/demo-map/session-23/capped_mask.py MAP OUT.json IMAGE latitude FIRST edge
"""
import os
import runpy
import sys

import latitude_edge.nerf.band_schedules as band_schedules

cap = float(os.environ["CAP"])
hard_mask = band_schedules.hard_mask


def capped_truncated_hard_mask(bands: int, iteration: int, total: int, alpha0_fraction: float = 0.4,
                               update_every: int = 50):
    """eq. 10's mask, its fraction held at most ``cap``."""
    fraction = band_schedules.quantised_fraction(iteration, total, update_every) + alpha0_fraction
    return hard_mask(bands, min(fraction, cap))


band_schedules.truncated_hard_mask = capped_truncated_hard_mask
sys.argv = ["trials.py"] + sys.argv[1:]
runpy.run_path("docs/results/localisation-eval/band-truncation/trials.py", run_name="__main__")
