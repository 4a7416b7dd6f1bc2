"""Study (issue 5): the pose regressor trained on 10 000 extra views of the seed-0 city rendered
by the city's own ray caster, i.e. an augmentation with a perfect map in place of the Mega-NeRF.

The views are drawn as the survey draws its shots (the survey planner's own jitter, heading and
lifting helpers), but at random positions over the survey square, altitudes U(40, 90) m above
ground, 30 % nadir and 70 % oblique with tilt U(0, 45) deg, every heading, and "survey"-kind
lighting sampled per view. They are rendered at 120 x 60 with 2 x 2 supersampling (the test
flight's poses are not used). The regressor trains on the 300 real survey images plus these
views as one set, is selected on the 24 survey val images and scored on the 48-image test flight.

    python docs/results/demo-regressor/dense-views/study.py render 10000 VIEWS.npz
    RES=60x30 NORM=batch BS=32 python docs/results/demo-regressor/dense-views/study.py \
        train VIEWS.npz OUT_DIR 9000 50 1e-3

``train VIEWS OUT STEPS [GAMMA] [LR]``: STEPS batches (rounded to whole epochs), Adam from LR
decaying to LR / 10, loss weight GAMMA; ``RES`` (input WxH), ``NORM`` (backbone normalisation)
and ``BS`` (batch size) from the environment. ``VIEWS`` = ``none`` trains on the real images only.
Writes ``OUT/summary.json`` (val and test errors of the last and the best-val epoch).
``plot OUT.png VIEWS.npz LOG...``: eight of the views and, per training log (this script's
stdout), the loss and the val median position error per epoch.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch
from matplotlib.figure import Figure

from export.latitude_export import survey
from export.latitude_export.regressor.augmentation import camera_at_size
from export.latitude_export.regressor.checkpoint import load_checkpoint
from export.latitude_export.regressor.loss import RegressorLoss
from export.latitude_export.regressor.network import PoseRegressor, RegressorConfig
from export.latitude_export.regressor.pose_images import PoseImages, pose_images, to_uint8
from export.latitude_export.regressor.train import TrainConfig, evaluate, load_pose_images, mean_pose, train_regressor
from latitude_edge.dataset.reader import load_dataset
from latitude_edge.prior import prepare_image
from latitude_edge.sim.city import City
from latitude_edge.sim.city_renderer import render_rgbd
from latitude_edge.sim.lighting import Lighting

SURVEY, TEST_FLIGHT = Path("runs/survey-seed0"), Path("runs/testflight-seed0")
WIDTH, HEIGHT = (int(x) for x in os.environ.get("RES", "120x60").split("x"))


def plan_views(city: City, count: int) -> list[survey.Shot]:
    """``count`` random shots over the survey square (metric DRB c2w, lifted clear of buildings)."""
    rng = np.random.default_rng([19, count])
    reach = city.extent_m * (1 - survey.EDGE_MARGIN)
    shots = []
    for i in range(count):
        pos, alt = rng.uniform(-reach, reach, 2), rng.uniform(40, 90)
        tilt = math.radians(rng.uniform(0, 45)) if rng.random() > 0.3 else 0.0
        heading = survey._toward_city(pos, alt, tilt, rng.uniform(0, 2 * math.pi), city.extent_m)
        shots.append(survey.Shot(f"{i:06d}", "train", survey._pose(rng, pos, alt, heading, tilt),
                                 Lighting.sample(rng, "survey"), math.degrees(tilt), ""))
    return survey._lifted(city, shots)


def render(count: int, out: Path) -> None:
    """Render the planned views at WIDTH x HEIGHT into ``out`` (npz: uint8 images, c2w (N, 3, 4))."""
    torch.set_num_threads(2)
    city = City.generate(0)
    camera = camera_at_size(load_dataset(SURVEY).split("train")[0].camera, WIDTH, HEIGHT)
    shots = plan_views(city, count)
    images = np.empty((count, HEIGHT, WIDTH, 3), np.uint8)
    start = time.time()
    for i, shot in enumerate(shots):
        images[i] = to_uint8(render_rgbd(city, camera, shot.c2w, shot.lighting, supersample=2)[0])
        if (i + 1) % 500 == 0:
            print(f"rendered {i + 1}/{count} {time.time() - start:.0f} s", flush=True)
    np.savez(out, images=images, c2w=np.stack([s.c2w for s in shots]))


def _views(path: str) -> PoseImages:
    """The rendered views at the input size, through the onboard preprocessing of photos."""
    z = np.load(path)
    images = np.stack([to_uint8(prepare_image(a, HEIGHT, WIDTH)) for a in z["images"]])
    return pose_images(images, z["c2w"])


def train(views: str, out: Path, steps: int, gamma: float = 250.0, lr: float = 1e-4) -> None:
    """Train the edge regressor on survey train (+ views), select on val, score on the test flight."""
    torch.set_num_threads(2)
    ds = load_dataset(SURVEY)
    real, val = (load_pose_images(ds, ds.split(s), HEIGHT, WIDTH) for s in ("train", "val"))
    flight = load_dataset(TEST_FLIGHT, ("test",))
    test = load_pose_images(flight, flight.split("test"), HEIGHT, WIDTH)
    data = real
    if views != "none":
        syn = _views(views)
        data = PoseImages(*(torch.cat([getattr(real, f), getattr(syn, f)]) for f in ("images", "positions", "quaternions")))
    norm = ds.normalisation
    config = RegressorConfig.edge(input_height=HEIGHT, input_width=WIDTH, head="gap", backbone_norm=os.environ.get("NORM", "group"),
                                  position_origin_m=tuple(float(x) for x in norm.origin_drb), position_scale_m=norm.pose_scale_factor)
    torch.manual_seed(0)
    model = PoseRegressor(config)
    model.init_output(*mean_pose(real))
    batch = int(os.environ.get("BS", "8"))
    epochs = max(1, round(steps * batch / len(data)))
    cfg = TrainConfig(epochs=epochs, batch_size=batch, lr=lr, lr_final=lr / 10, gamma=gamma, beta=0.8, seed=0,
                      val_every=max(1, epochs // 40))
    out.mkdir(parents=True, exist_ok=True)
    result = train_regressor(model, data, val, cfg, None, out, lambda line: print(line, flush=True))
    loss = RegressorLoss(gamma, 0.8)
    summary = {"views": views, "train_images": len(data), "epochs": epochs, "steps": epochs * math.ceil(len(data) / batch),
               "input": f"{WIDTH}x{HEIGHT}", "norm": config.backbone_norm, "batch": batch, "gamma": gamma, "lr": lr,
               "wall_s": result.wall_s, "best_epoch": result.best_epoch, "best_val": result.best_val,
               "val_last": evaluate(model, val, loss), "test_last": evaluate(model, test, loss),
               "test_best": evaluate(load_checkpoint(out / "regressor")[0], test, loss)}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    for key in ("best_val", "val_last", "test_last", "test_best"):
        e = summary[key]
        print(f"{key}: {e['position_m_mean']:.1f} m mean / {e['position_m_median']:.1f} median / {e['position_m_p90']:.1f} p90, "
              f"rotation {e['rotation_deg_mean']:.1f} deg mean")


def plot(out: Path, views: str, logs: list[Path]) -> None:
    """Eight views (top row) and the training curves of ``logs`` (bottom) into ``out``."""
    images = np.load(views)["images"]
    fig = Figure(figsize=(12, 6))
    grid = fig.add_gridspec(2, 8, height_ratios=(1, 4))
    for k, i in enumerate(np.linspace(0, len(images) - 1, 8).astype(int)):
        ax = fig.add_subplot(grid[0, k])
        ax.imshow(images[i])
        ax.set_axis_off()
    loss_ax, val_ax = fig.add_subplot(grid[1, :4]), fig.add_subplot(grid[1, 4:])
    for log in logs:
        rows = [line.split() for line in log.read_text().splitlines() if line.startswith("epoch ")]
        epochs = [int(r[1].split("/")[0]) for r in rows]
        loss_ax.plot(epochs, [float(r[3]) for r in rows], label=log.stem.removeprefix("log-"))
        checked = [(e, float(r[r.index("val") + 1])) for e, r in zip(epochs, rows) if "val" in r]  # val every k epochs
        val_ax.plot(*zip(*checked), label=log.stem.removeprefix("log-"))
    loss_ax.set(xlabel="epoch", ylabel="training loss (m + gamma x chord)", title="training loss")
    val_ax.set(xlabel="epoch", ylabel="val median position error (m)", title="survey val (24 images)")
    for ax in (loss_ax, val_ax):
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=90)


if __name__ == "__main__":
    if sys.argv[1] == "render":
        render(int(sys.argv[2]), Path(sys.argv[3]))
    elif sys.argv[1] == "plot":
        plot(Path(sys.argv[2]), sys.argv[3], [Path(a) for a in sys.argv[4:]])
    else:
        train(sys.argv[2], Path(sys.argv[3]), int(sys.argv[4]), *(float(a) for a in sys.argv[5:7]))
