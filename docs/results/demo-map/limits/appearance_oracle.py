"""Section 9: how much of the held-out (val right-half) error is the val appearance embedding?

For cells 0 and 1 of a run of plateau.py (RUN/resume/cell_*.json): PSNR on 4096 val right-half
rays with the trained embedding rows, then with the rows re-fitted by 150 Adam steps while the
field is frozen, (a) on 8192 val left-half rays (what the protocol allows), and (b) on the
right-half rays themselves (an oracle: an upper bound, not a result).

    python docs/results/demo-map/limits/appearance_oracle.py RUN

from the repository root (PYTHONPATH=.), on the seed-0 survey at runs/survey-seed0. The rays are
built with 30 000 pixels per image whatever RUN trained on, so every RUN is scored on the same rays.
"""
import json, sys
from pathlib import Path
import torch
from latitude_edge.dataset import load_dataset
from latitude_edge.maps.files import load_cell
from latitude_export.commands.train_nerf import describe_map
from latitude_export.nerf_training import trainer as T
from latitude_export.nerf_training.resume import cell_field_path

torch.set_num_threads(1)
run = Path(sys.argv[1])
ds = load_dataset(Path("runs/survey-seed0"))
desc = describe_map(ds, (2, 2), "edge-grid", samples=(64, 64))
st = T.TrainSettings(pixels_per_image=30000, assign_samples=64, depth_guided=(4, 4), eval_rays=4096)
rays = T.build_cell_rays(ds, desc, st, T.SectionTimer(), lambda m: None, show=False)
val_rows = {r.appearance_index for r in ds.split("val")}  # appearance rows of the val images
for c in [0, 1]:
    rec = json.loads((run / "resume" / f"cell_{c}.json").read_text())
    field = load_cell(cell_field_path(run, c), desc.fields[c], rec["field_sha256"]); field.eval()
    model = T._single_cell(desc.layout, c, field)
    g = torch.Generator().manual_seed(c)
    vi = torch.nonzero(rays.val_assignment[:, c]).flatten()
    vi = vi[torch.randperm(vi.numel(), generator=g)[:4096]]
    right = rays.val_table.select(vi)
    ti = torch.nonzero(rays.assignment[:, c]).flatten()
    is_val = torch.isin(rays.table.appearance[ti], torch.tensor(sorted(val_rows)))
    li = ti[is_val]
    left = rays.table.select(li[torch.randperm(li.numel(), generator=g)[:8192]])
    base = T._eval_psnr(model, right, desc, st)
    out = [f"cell {c}: trained rows {base:.2f} dB"]
    w0 = field.embedding_a.weight.detach().clone()
    for name, fit in (("refit on left halves", left), ("oracle: fit on right halves", right)):
        field.embedding_a.weight.data.copy_(w0)
        for p in field.parameters(): p.requires_grad_(False)
        field.embedding_a.weight.requires_grad_(True)
        opt = torch.optim.Adam([field.embedding_a.weight], lr=1e-2)
        for step in range(150):
            b = fit.select(torch.randint(len(fit), (1024,), generator=g))
            loss, _ = T._ray_loss(model, b, desc, st, False, None)
            opt.zero_grad(); loss.backward(); opt.step()
        out.append(f"{name} {T._eval_psnr(model, right, desc, st):.2f} dB")
    print("; ".join(out), flush=True)
