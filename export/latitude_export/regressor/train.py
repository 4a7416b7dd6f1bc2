"""Training loop of the pose regressor (paper section IV-B / V-B).

Adam with the learning rate decaying exponentially from ``lr`` (1e-4) to ``lr_final`` (2e-5)
over the run, as in the paper; each step takes a batch of real images and, when augmentation
is on, an equally sized random batch of the current NeRF-rendered views, with the loss
``L_real + beta * L_syn`` (:mod:`.loss`). Validation reports metric errors: position distance
in metres and geodesic rotation angle in degrees. Everything is seeded.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from latitude_edge.dataset.reader import Dataset, ImageRecord
from latitude_edge.geometry import geodesic_angle, quat_mean, quat_to_matrix
from latitude_edge.prior import prepare_image

from .augmentation import Synthesiser
from .checkpoint import save_checkpoint
from .loss import RegressorLoss, position_distance
from .network import PoseRegressor
from .pose_images import PoseImages, pose_images, to_uint8
from .roll_augmentation import RollAugmentation

Progress = Callable[[str], None]


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings: epochs, batch size, learning-rate range, loss weights, seed, how
    often to validate and to write ``checkpoints/epoch_<k>`` (epochs; 0 = never: ``regressor.*``
    always holds the best validation epoch)."""

    epochs: int = 100
    batch_size: int = 8
    lr: float = 1e-4
    lr_final: float = 2e-5
    gamma: float = 250.0
    beta: float = 0.8
    seed: int = 0
    val_every: int = 1
    checkpoint_every: int = 0

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1 or self.val_every < 1 or self.checkpoint_every < 0:
            raise ValueError("train: epochs, batch_size and val_every must be >= 1, checkpoint_every >= 0")
        if not (self.lr > 0 and 0 < self.lr_final <= self.lr):
            raise ValueError(f"train: expected 0 < lr_final <= lr, got lr={self.lr}, lr_final={self.lr_final}")


@dataclass
class TrainResult:
    """Per-epoch ``history`` rows, the best validation epoch and its metrics, wall time (s)."""

    history: list[dict[str, Any]] = field(default_factory=list)
    best_epoch: int | None = None
    best_val: dict[str, float] | None = None
    wall_s: float = 0.0
    render_s: float = 0.0


def load_pose_images(dataset: Dataset, records: Sequence[ImageRecord], height: int, width: int,
                     progress: Progress | None = None) -> PoseImages:
    """The records' photos at ``width x height`` (``prepare_image``: the onboard preprocessing)
    as uint8, with their metric DRB targets."""
    images = np.empty((len(records), height, width, 3), dtype=np.uint8)
    for k, record in enumerate(records):
        images[k] = to_uint8(prepare_image(dataset.load_rgb(record), height, width))
        if progress is not None and (k + 1 == len(records) or (k + 1) % 50 == 0):
            progress(f"loading images {k + 1}/{len(records)}")
    return pose_images(images, np.stack([r.c2w_metric for r in records]) if records else np.zeros((0, 3, 4)))


def mean_pose(data: PoseImages) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean position (3,) metres and the average rotation's quaternion (4,)
    (:func:`~latitude_edge.geometry.quat_mean`) of a set."""
    return data.positions.double().mean(0), quat_mean(data.quaternions.double())


@torch.no_grad()
def evaluate(model: PoseRegressor, data: PoseImages, loss: RegressorLoss, batch_size: int = 16) -> dict[str, float]:
    """Loss and metric errors of ``model`` (eval mode) on ``data``: position error (metres) and
    geodesic rotation error (degrees), mean / median / 90th percentile."""
    model.eval()
    pos_err, rot_err, losses = [], [], []
    for s in range(0, len(data), batch_size):
        images, p, q = data.batch(torch.arange(s, min(s + batch_size, len(data))))
        p_hat, q_hat = model(images)
        losses.append(float(loss((p_hat, q_hat, p, q)).real) * len(p))
        pos_err.append(position_distance(p_hat.double(), p.double()))
        rot_err.append(torch.rad2deg(geodesic_angle(quat_to_matrix(q_hat.double()), quat_to_matrix(q.double()))))
    pe, re = torch.cat(pos_err), torch.cat(rot_err)
    out = {"loss": sum(losses) / len(data)}
    for name, e in (("position_m", pe), ("rotation_deg", re)):
        out[f"{name}_mean"] = float(e.mean())
        out[f"{name}_median"] = float(e.median())
        out[f"{name}_p90"] = float(torch.quantile(e, 0.9))
    return out


def train_regressor(
    model: PoseRegressor,
    train: PoseImages,
    val: PoseImages | None,
    config: TrainConfig,
    synthesiser: Synthesiser | None = None,
    out_dir: Path | None = None,
    progress: Progress | None = None,
    roll: RollAugmentation | None = None,
) -> TrainResult:
    """Train ``model`` in place. With ``out_dir``: ``checkpoints/epoch_<k>`` every
    ``checkpoint_every`` epochs and ``regressor.*`` for the best validation loss (the last
    epoch without a validation set). ``progress`` receives one line per epoch / render.
    ``roll``: every training batch (real and synthetic) is rolled about the optical axis."""
    if len(train) == 0:
        raise ValueError("train: the training set is empty")
    torch.manual_seed(config.seed)
    generator = torch.Generator().manual_seed(config.seed)
    loss_fn = RegressorLoss(config.gamma, config.beta)
    optimiser = torch.optim.Adam(model.parameters(), lr=config.lr)
    steps_per_epoch = math.ceil(len(train) / config.batch_size)
    total_steps = config.epochs * steps_per_epoch
    decay = (config.lr_final / config.lr) ** (1.0 / max(1, total_steps - 1))
    scheduler = torch.optim.lr_scheduler.ExponentialLR(optimiser, decay)
    say = progress or (lambda line: None)
    result, start = TrainResult(), time.perf_counter()
    best_loss = math.inf
    for epoch in range(config.epochs):
        if synthesiser is not None:
            t0 = time.perf_counter()
            if synthesiser.refresh(epoch, lambda k, n: say(f"epoch {epoch}: rendering views {k}/{n}") if k == n or k % 10 == 0 else None):
                result.render_s += time.perf_counter() - t0
        row = _train_epoch(model, train, synthesiser.views if synthesiser is not None else None, loss_fn, optimiser,
                           scheduler, config.batch_size, generator, roll)
        row["epoch"] = epoch
        last = epoch == config.epochs - 1
        if val is not None and len(val) and (epoch % config.val_every == 0 or last):
            row["val"] = evaluate(model, val, loss_fn)
            if row["val"]["loss"] < best_loss:
                best_loss, result.best_epoch, result.best_val = row["val"]["loss"], epoch, row["val"]
                if out_dir is not None:
                    save_checkpoint(out_dir / "regressor", model, {"epoch": epoch, "val": row["val"], "train": asdict(config)})
        row["elapsed_s"] = time.perf_counter() - start
        result.history.append(row)
        say(_epoch_line(row, config.epochs))
        if out_dir is not None and config.checkpoint_every and ((epoch + 1) % config.checkpoint_every == 0 or last):
            save_checkpoint(out_dir / "checkpoints" / f"epoch_{epoch:04d}", model, {"epoch": epoch, "train": asdict(config)})
    if out_dir is not None and result.best_epoch is None:
        save_checkpoint(out_dir / "regressor", model, {"epoch": config.epochs - 1, "train": asdict(config)})
    result.wall_s = time.perf_counter() - start
    return result


def _train_epoch(model: PoseRegressor, train: PoseImages, syn: PoseImages | None, loss_fn: RegressorLoss,
                 optimiser: torch.optim.Optimizer, scheduler: torch.optim.lr_scheduler.LRScheduler,
                 batch_size: int, generator: torch.Generator, roll: RollAugmentation | None) -> dict[str, Any]:
    model.train()
    order = torch.randperm(len(train), generator=generator)
    sums = {"loss": 0.0, "loss_real": 0.0, "loss_syn": 0.0}
    lr = optimiser.param_groups[0]["lr"]
    for s in range(0, len(train), batch_size):
        index = order[s:s + batch_size]
        images, p, q = train.batch(index)
        if roll is not None:
            images, q = roll(images, q, generator)
        if syn is not None and len(syn):
            syn_images, p_syn, q_syn = syn.batch(torch.randint(len(syn), (len(index),), generator=generator))
            if roll is not None:
                syn_images, q_syn = roll(syn_images, q_syn, generator)
            p_hat, q_hat = model(torch.cat([images, syn_images]))
            n = len(index)
            terms = loss_fn((p_hat[:n], q_hat[:n], p, q), (p_hat[n:], q_hat[n:], p_syn, q_syn))
        else:
            p_hat, q_hat = model(images)
            terms = loss_fn((p_hat, q_hat, p, q))
        optimiser.zero_grad(set_to_none=True)
        terms.total.backward()
        optimiser.step()
        scheduler.step()
        for key, value in (("loss", terms.total), ("loss_real", terms.real), ("loss_syn", terms.syn)):
            sums[key] += float(value.detach()) * len(index)
    return {**{k: v / len(train) for k, v in sums.items()}, "lr": lr}


def _epoch_line(row: dict[str, Any], epochs: int) -> str:
    line = f"epoch {row['epoch'] + 1}/{epochs}  loss {row['loss']:.3f} (real {row['loss_real']:.3f}, syn {row['loss_syn']:.3f})"
    if "val" in row:
        v = row["val"]
        line += f"  val {v['position_m_median']:.2f} m / {v['rotation_deg_median']:.2f} deg (median)"
    return line + f"  {row['elapsed_s']:.0f} s"
