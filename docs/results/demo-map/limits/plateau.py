"""Section 9's long runs: edge-grid cells trained 36 000 steps of 512 rays x (4 + 4) depth-guided
samples (the session-20 settings), with one variant patched in at module level, so that the
spawned worker processes get it too:

  base      no change
  lambert   the colour branch sees one constant direction (no view dependence)

Usage, from the repository root with PYTHONPATH=. and the project's environment:

    python docs/results/demo-map/limits/plateau.py DATA OUT VARIANT [key=value ...]

key=value overrides TrainSettings fields (pixels_per_image=all keeps every pixel). It trains
all four cells two at a time; section 9 reads cells 0 and 1 from OUT/resume/cell_*.json.
"""
import argparse, sys
from pathlib import Path
import torch
from latitude_edge.dataset import load_dataset
from latitude_edge.nerf import field as field_mod
from latitude_export.commands.train_nerf import _describe
from latitude_export.nerf_training.trainer import TrainSettings, train_cells

variant = sys.argv[3]
if variant not in ("base", "lambert"):
    sys.exit(f"variant: expected base or lambert, got {variant!r}")
if variant == "lambert":
    _forward = field_mod.MegaNeRFField.forward
    def forward(self, xyz, dirs, appearance, *a, **k):
        const = torch.zeros_like(dirs)
        const[:, 0] = 1.0
        return _forward(self, xyz, const, appearance, *a, **k)
    field_mod.MegaNeRFField.forward = forward

if __name__ == "__main__":
    data, out = Path(sys.argv[1]), Path(sys.argv[2])
    torch.set_num_threads(2)
    ds = load_dataset(data)
    desc = _describe(argparse.Namespace(altitude_range=None, samples=[64, 64], profile="edge-grid", grid=[2, 2], boundary_margin=None), ds)
    kw = dict(iterations=36000, batch_rays=512, lr=5e-3, depth_weight=0.01, eval_every=3000, checkpoint_every=3000,
              pixels_per_image=30000, assign_samples=64, depth_guided=(4, 4))
    for k, v in (a.split("=") for a in sys.argv[4:]):
        kw[k] = (tuple(int(x) for x in v.split(",")) if k == "depth_guided" else None if v == "all"
                 else int(v) if k in ("batch_rays", "iterations", "pixels_per_image", "eval_every", "checkpoint_every") else float(v))
    print(variant, kw, flush=True)
    train_cells(ds, desc, out, TrainSettings(**kw), workers=2)
