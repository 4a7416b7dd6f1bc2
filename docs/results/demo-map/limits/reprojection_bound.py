"""Section 10: what the survey's own pixels can give a val view, with the true geometry.

For every pixel of a val view, the true surface point X (the dataset's depth along the pixel's
ray, metric DRB) is projected into each training view. A view sees X if its own true depth at the
projected pixel agrees with its distance to X (within 0.2 m + 2 %). Its colour there (bilinear) is
one observation of X. The "reprojection oracle" renders the val view from those observations:

  nearest  the observation from the view closest to X (finest ground sample);
  mean     every observation, weighted by 1 / distance^2.

Observations are taken as they are ("raw"), or relit exactly to the val view's lighting: the city
is Lambertian, so the ratio of the val view rendered by the city's ray caster under its own lighting
and under the training view's lighting is exactly the per-pixel factor between the two (albedo
cancels). The relit oracle therefore knows the geometry, the lighting and the normals perfectly; all
it lacks is texture detail that no training view recorded. Pixels that no training view sees are
filled with the mean colour of the view's left half and counted.

Scored like the trainer's val PSNR: the right half of each of the 24 val views, mean over views.

Usage (repository root, PYTHONPATH=., the project's environment):

    python docs/results/demo-map/limits/reprojection_bound.py runs/survey-seed0 OUT_DIR

Writes OUT_DIR/reprojection_bound.json and OUT_DIR/reprojection_bound.png.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np
import torch

from latitude_edge.dataset import load_dataset
from latitude_edge.sim.city import City
from latitude_edge.sim.city_renderer import render_rgbd
from latitude_edge.sim.lighting import Lighting
from latitude_export.nerf_training.trainer import psnr

VISIBLE_ABS_M, VISIBLE_REL = 0.2, 0.02


def surface_points(record, depth: np.ndarray) -> np.ndarray:
    """(H*W, 3) metric DRB points of the pixel centres' first surfaces (inf rows for sky)."""
    o, d = record.camera.rays(torch.from_numpy(record.c2w_metric))
    return (o + d * torch.from_numpy(depth.reshape(-1, 1).astype(np.float64))).numpy()


def observe(points: np.ndarray, shape: tuple[int, int], record, rgb: np.ndarray, depth: np.ndarray):
    """Colour (N, 3) of ``points`` (N, 3) (a val view's pixels, N = product of ``shape``) in
    training view ``record``, its distance (N,) and a visibility mask (N,)."""
    c2w = record.c2w_metric
    p_cam = (points - c2w[:, 3]) @ c2w[:, :3]
    uv, z = record.camera.project(torch.from_numpy(p_cam))
    uv, z = uv.numpy(), z.numpy()
    h, w = depth.shape
    ok = np.isfinite(z) & (z > 0.1) & (uv[:, 0] >= 0.5) & (uv[:, 0] <= w - 0.5) & (uv[:, 1] >= 0.5) & (uv[:, 1] <= h - 0.5)
    mx = np.where(ok, uv[:, 0] - 0.5, -1).astype(np.float32).reshape(shape)
    my = np.where(ok, uv[:, 1] - 0.5, -1).astype(np.float32).reshape(shape)
    dist = np.linalg.norm(points - c2w[:, 3], axis=1)
    seen = cv2.remap(np.where(np.isfinite(depth), depth, 1e9).astype(np.float32), np.round(mx), np.round(my),
                     cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=1e9).reshape(-1)
    ok &= np.abs(seen - dist) < VISIBLE_ABS_M + VISIBLE_REL * dist
    colour = cv2.remap(rgb, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).reshape(-1, 3)
    return colour, dist, ok


def main(data: Path, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    ds = load_dataset(data)
    if ds.side is None or ds.side.city_seed is None or any(r.lighting is None for r in ds.records):
        sys.exit(f"{data}: expected a synthetic-city dataset (latitude.json with the city and every image's lighting)")
    city = City.generate(ds.side.city_seed, ds.side.city_preset)
    key = {r.name: json.dumps(r.lighting, sort_keys=True) for r in ds.records}  # one per survey line
    train = ds.split("train")
    train_img = [(r, ds.load_rgb(r), ds.load_depth(r)) for r in train]
    keys = sorted({key[r.name] for r in train})
    rows, panels = [], []
    for vi, rec in enumerate(ds.split("val")):
        truth, depth = ds.load_rgb(rec), ds.load_depth(rec)
        h, w = depth.shape
        pts = surface_points(rec, depth)
        solid = np.isfinite(pts).all(1)
        pts = np.where(solid[:, None], pts, 0.0)
        own, _ = render_rgbd(city, rec.camera, rec.c2w_metric, Lighting.from_dict(rec.lighting, f"lighting.{rec.name}"))
        ratio = {}
        for k in keys:
            other, _ = render_rgbd(city, rec.camera, rec.c2w_metric, Lighting.from_dict(json.loads(k), "lighting"))
            r = own.reshape(-1, 3) / np.maximum(other.reshape(-1, 3), 1e-3)
            ratio[k] = np.where(other.reshape(-1, 3) > 1e-3, r, 1.0).astype(np.float32)
        n = pts.shape[0]
        best_d = np.full(n, np.inf)
        near = {m: np.zeros((n, 3), np.float32) for m in ("raw", "relit")}
        acc = {m: np.zeros((n, 3)) for m in ("raw", "relit")}
        wsum, views = np.zeros(n), np.zeros(n, np.int32)
        for tr, rgb, tdepth in train_img:
            colour, dist, ok = observe(pts, (h, w), tr, rgb, tdepth)
            ok &= solid
            relit = np.clip(colour * ratio[key[tr.name]], 0.0, 1.0)
            closer = ok & (dist < best_d)
            best_d[closer] = dist[closer]
            near["raw"][closer], near["relit"][closer] = colour[closer], relit[closer]
            wt = np.where(ok, 1.0 / np.maximum(dist, 1.0) ** 2, 0.0)
            acc["raw"] += wt[:, None] * colour
            acc["relit"] += wt[:, None] * relit
            wsum += wt
            views += ok
        seen = views > 0
        fill = truth[:, : w // 2].reshape(-1, 3).mean(0)
        right = (np.arange(n) % w) >= w // 2
        row = {"name": rec.name, "seen_right": float(seen[right].mean()),
               "views_median_right": float(np.median(views[right]))}
        imgs = {}
        for m in ("raw", "relit"):
            for kind, est in (("nearest", near[m]), ("mean", acc[m] / np.maximum(wsum, 1e-12)[:, None])):
                img = np.where(seen[:, None], est, fill).astype(np.float32).reshape(h, w, 3)
                row[f"{kind}_{m}_db"] = psnr(float(np.mean((img[:, w // 2:] - truth[:, w // 2:]) ** 2)))
                imgs[f"{kind}_{m}"] = img
        rows.append(row)
        if vi < 6:
            panels.append((rec.name, truth, imgs["nearest_relit"], row["nearest_relit_db"]))
        print(f"[{vi + 1}/{len(ds.split('val'))}] {rec.name} seen {row['seen_right']:.3f} "
              + " ".join(f"{k} {row[k]:.2f}" for k in row if k.endswith("_db")), flush=True)
    summary = {k: {"mean": float(np.mean([r[k] for r in rows])), "worst": float(np.min([r[k] for r in rows]))}
               for k in rows[0] if k.endswith("_db")}
    summary["seen_right_mean"] = float(np.mean([r["seen_right"] for r in rows]))
    (out / "reprojection_bound.json").write_text(json.dumps({"data": str(data), "summary": summary, "views": rows}, indent=1))
    print(json.dumps(summary, indent=1))
    _plot(panels, out / "reprojection_bound.png")


def _plot(panels, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(len(panels), 2, figsize=(8, 2.1 * len(panels)))
    for (name, truth, est, db), (a, b) in zip(panels, axes):
        w = truth.shape[1]
        a.imshow(truth[:, w // 2:]); a.set_title(f"{name} truth, right half", fontsize=8)
        b.imshow(np.clip(est[:, w // 2:], 0, 1)); b.set_title(f"nearest view, relit: {db:.1f} dB", fontsize=8)
        a.axis("off"); b.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]))
