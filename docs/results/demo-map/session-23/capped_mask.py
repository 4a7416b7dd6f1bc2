"""The band-truncation study's trials.py with TDLF's mask capped at CAP x L: bands above it (and
the hash levels that read them) stay off for the whole refinement. Run from the repository root:

    CAP=0.75 python docs/results/demo-map/session-23/capped_mask.py MAP OUT.json IMAGE latitude FIRST edge
"""
import os
import runpy
import sys

import latitude_edge.nerf.band_schedules as band_schedules

cap = float(os.environ["CAP"])
truncated_hard_mask = band_schedules.truncated_hard_mask


def capped_truncated_hard_mask(bands: int, iteration: int, total: int, alpha0_fraction: float = 0.4,
                               update_every: int = 50):
    """eq. 10's mask with the bands above ``cap`` x L held off."""
    return (truncated_hard_mask(bands, iteration, total, alpha0_fraction, update_every)
            * band_schedules.hard_mask(bands, cap))


band_schedules.truncated_hard_mask = capped_truncated_hard_mask
sys.argv = ["trials.py"] + sys.argv[1:]
runpy.run_path("docs/results/localisation-eval/band-truncation/trials.py", run_name="__main__")
