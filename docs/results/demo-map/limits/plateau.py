"""Sections 9 and 10: edge-grid cells trained (by default) 36 000 steps of 512 rays x (4 + 4) depth-guided
samples (the session-20 settings), with one variant patched in at module level, so that the
spawned worker processes get it too:

  base      no change
  lambert   the colour branch sees one constant direction (no view dependence)
  sh-lambert  (section 10) colour = albedo(x) * softplus(SH9(n(x)) . L(a)): a predicted albedo and
            unit normal per point, and per-image irradiance as 9 real spherical-harmonic
            coefficients per channel, a linear map of the appearance vector (no view dependence)
  line-appearance  (section 10) one appearance row per survey line (the images that share a
            lighting, as consecutive images of a real flight do) instead of one per image
  gain      (section 10) the base colour times a per-image RGB gain exp(G a), G a linear map of
            the appearance vector, zero at the start (exposure and white balance as a camera has them)

Usage, from the repository root with PYTHONPATH=. and the project's environment:

    python docs/results/demo-map/limits/plateau.py DATA OUT VARIANT [key=value ...]

key=value overrides TrainSettings fields (pixels_per_image=all keeps every pixel), and
log2_table=N the hash table's rows per level (2^N; edge-grid has 15). It trains
all four cells two at a time; sections 9 and 10 read cells 0 and 1 from OUT/resume/cell_*.json.
"""
import dataclasses, json, sys
from pathlib import Path
import torch
from torch import nn
from torch.nn import functional as F
from latitude_edge.dataset import load_dataset
from latitude_edge.nerf import field as field_mod
from latitude_edge.nerf.config import FieldConfig
from latitude_export.commands.train_nerf import describe_map
from latitude_export.nerf_training import parallel
from latitude_export.nerf_training.trainer import TrainSettings, train_cells

variant = sys.argv[3]
VARIANTS = ("base", "lambert", "sh-lambert", "gain", "line-appearance")
if variant not in VARIANTS:
    sys.exit(f"variant: expected one of {VARIANTS}, got {variant!r}")
if variant == "lambert":
    _forward = field_mod.MegaNeRFField.forward
    def forward(self, xyz, dirs, appearance, *a, **k):
        const = torch.zeros_like(dirs)
        const[:, 0] = 1.0
        return _forward(self, xyz, const, appearance, *a, **k)
    field_mod.MegaNeRFField.forward = forward
if variant == "sh-lambert":
    def sh9(n):
        """Real spherical harmonics of order <= 2 at unit vectors n (N, 3) -> (N, 9)."""
        x, y, z = n.unbind(1)
        return torch.stack([torch.full_like(x, 0.282095), 0.488603 * y, 0.488603 * z, 0.488603 * x,
                            1.092548 * x * y, 1.092548 * y * z, 0.315392 * (3 * z * z - 1),
                            1.092548 * x * z, 0.546274 * (x * x - y * y)], 1)
    _init = field_mod.MegaNeRFField.__init__
    def init(self, config):
        _init(self, config)
        c = config
        self.sh_hidden = nn.Sequential(nn.Linear(c.layer_dim, c.colour_dim), nn.ReLU(True))
        self.sh_albedo = nn.Linear(c.colour_dim, 3)
        self.sh_normal = nn.Linear(c.layer_dim, 3)
        self.sh_light = nn.Linear(c.appearance_dim, 27)
        with torch.no_grad():  # irradiance 1 everywhere at the start: softplus(1.919 * Y00) = 1
            self.sh_light.weight.mul_(0.1)
            self.sh_light.bias.zero_()
            self.sh_light.bias.view(9, 3)[0] = 1.919
    def colour(self, h, pe_dir, appearance):
        f = self.xyz_encoding_final(h)
        albedo = torch.sigmoid(self.sh_albedo(self.sh_hidden(f)))
        y = sh9(F.normalize(self.sh_normal(f), dim=1))
        light = self.sh_light(self.appearance_vectors(appearance, h.shape[0])).view(-1, 9, 3)
        pre = y @ light[0] if light.shape[0] == 1 else torch.einsum("ni,nic->nc", y, light)
        return (albedo * F.softplus(pre)).clamp(max=1.0)
    field_mod.MegaNeRFField.__init__ = init
    field_mod.MegaNeRFField._colour = colour
if variant == "gain":
    _init, _colour = field_mod.MegaNeRFField.__init__, field_mod.MegaNeRFField._colour
    def init(self, config):
        _init(self, config)
        self.colour_gain = nn.Linear(config.appearance_dim, 3)
        nn.init.zeros_(self.colour_gain.weight)
        nn.init.zeros_(self.colour_gain.bias)
    def colour(self, h, pe_dir, appearance):
        gain = torch.exp(self.colour_gain(self.appearance_vectors(appearance, h.shape[0])))
        return (_colour(self, h, pe_dir, appearance) * gain).clamp(max=1.0)
    field_mod.MegaNeRFField.__init__ = init
    field_mod.MegaNeRFField._colour = colour
overrides = dict(a.split("=") for a in sys.argv[4:])
if "log2_table" in overrides:  # at module level, like the variants, so that the workers see it too
    log2_table = int(overrides.pop("log2_table"))
    _edge_grid = FieldConfig.edge_grid.__func__
    FieldConfig.edge_grid = classmethod(lambda cls, *a: _edge_grid(cls, *a).replace(grid_log2_table=log2_table))
if variant == "line-appearance":  # the workers load the dataset again, from its path
    def load_dataset(root, *a, _load=load_dataset, **k):
        ds = _load(root, *a, **k)
        lines = sorted({json.dumps(r.lighting, sort_keys=True) for r in ds.records})
        return dataclasses.replace(ds, records=tuple(
            dataclasses.replace(r, appearance_index=lines.index(json.dumps(r.lighting, sort_keys=True))) for r in ds.records))
    parallel.load_dataset = load_dataset

if __name__ == "__main__":
    data, out = Path(sys.argv[1]), Path(sys.argv[2])
    torch.set_num_threads(2)
    ds = load_dataset(data)
    desc = describe_map(ds, (2, 2), "edge-grid", samples=(64, 64))
    kw = dict(iterations=36000, batch_rays=512, lr=5e-3, depth_weight=0.01, eval_every=3000, checkpoint_every=3000,
              pixels_per_image=30000, assign_samples=64, depth_guided=(4, 4))
    ints = {f.name for f in dataclasses.fields(TrainSettings) if type(f.default) is int} | {"pixels_per_image"}
    for k, v in overrides.items():
        kw[k] = (tuple(int(x) for x in v.split(",")) if k == "depth_guided" else None if v == "all"
                 else int(v) if k in ints else float(v))
    print(variant, kw, f"hash tables 2^{desc.fields[0].grid_log2_table}",
          f"appearance rows in use {len({r.appearance_index for r in ds.records})}", flush=True)
    train_cells(ds, desc, out, TrainSettings(**kw), workers=2)
