"""Sections 4 and 10: the seed-0 default survey again, with every line under one fixed sun.

The poses are byte-identical to the seed-0 survey's: the lighting draw still consumes the
generator as before, and its result is replaced. Usage (repository root, PYTHONPATH=.):

    python docs/results/demo-map/limits/fixed_sun_survey.py runs/s18/survey-fixedsun
"""
import sys
from latitude_edge.sim import lighting as L
from latitude_export import cli

_orig = L.Lighting.sample.__func__

def fixed(cls, rng, kind="survey", shadows=False):
    _orig(cls, rng, kind, shadows)  # consume the rng as before, so poses match the varying-sun survey
    return cls(sun_azimuth_deg=135.0, sun_elevation_deg=52.5, exposure=1.0, white_balance=(1.0, 1.0, 1.0), ambient=0.35)

L.Lighting.sample = classmethod(fixed)  # the class survey.py draws from, too
if __name__ == "__main__":
    sys.exit(cli.main(["synth", "--seed", "0", "--preset", "default", "--out", sys.argv[1]]))
