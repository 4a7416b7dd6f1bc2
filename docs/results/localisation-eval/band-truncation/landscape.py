"""The photometric error around the true pose of test-flight images under truncated band masks.

For each image: 3000 random pixels of the observed image against the map's render (the mean
of the cells' appearance rows, a fixed choice; every mask sees the same one) at the true pose
shifted east by -8..8 m, with both encodings hard-masked to bands k <= f L for f = 0.4 (the
TDLF's start at alpha0 = 40 % of L) .. 1.0 (the full field). A mask TDLF can start from has
its least error at the truth. Run from the repository root:

    python docs/results/localisation-eval/band-truncation/landscape.py MAP OUT.json [IMAGE,...]
"""
import json
import sys
from pathlib import Path

import numpy as np
import torch

from latitude_edge.dataset import load_dataset
from latitude_edge.maps.tile_pack import load_map
from latitude_edge.nerf.band_schedules import hard_mask

FRACTIONS = (0.4, 0.5, 0.6, 0.7, 0.8, 1.0)
EAST_M = np.linspace(-8.0, 8.0, 9)

torch.set_num_threads(1)
map_dir, out_path = sys.argv[1], Path(sys.argv[2])
images = sys.argv[3].split(",") if len(sys.argv) > 3 else ["000000", "000047", "000010", "000030"]
_, renderer = load_map(map_dir)
renderer.model.eval().requires_grad_(False)
config = renderer.model.cells[0].config
appearance = torch.stack([c.embedding_a.weight.mean(0) for c in renderer.model.cells]).mean(0)
dataset = load_dataset(Path("runs/testflight-seed0"), ("test",))
out = {"map": map_dir, "east_m": EAST_M.tolist(), "images": {}}
for name in images:
    record = dataset.record(name)
    camera, truth_rgb = record.camera, torch.from_numpy(dataset.load_rgb(record)).float()
    g = np.random.default_rng(0)
    uv = torch.from_numpy(np.stack([g.uniform(0, camera.width, 3000), g.uniform(0, camera.height, 3000)], 1))
    observed = truth_rgb[uv[:, 1].long(), uv[:, 0].long()]
    c2w = torch.as_tensor(record.c2w_metric, dtype=torch.float64)
    cells = renderer.cells_near(c2w[:, 3], 150.0)
    rows = {}
    for f in FRACTIONS:
        mse = []
        for east in EAST_M:
            pose = c2w.clone()
            pose[1, 3] += east
            with torch.no_grad():
                rgb, _ = renderer.render_pixels(camera, pose, uv, appearance, hard_mask(config.xyz_bands, f),
                                                hard_mask(config.dir_bands, f), cells)
            mse.append(float(torch.mean((rgb.float() - observed) ** 2)))
        rows[f"{f:g}"] = mse
        best = float(EAST_M[int(np.argmin(mse))])
        print(f"{name} f={f:g}: least error at {best:+.0f} m; " + " ".join(f"{v:.4f}" for v in mse), flush=True)
    out["images"][name] = rows
out_path.write_text(json.dumps(out, indent=1))
