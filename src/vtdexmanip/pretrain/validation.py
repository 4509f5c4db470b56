"""Validation of a pretraining run: per-sample losses over the validation split and the reconstruction
figure of every validation."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Subset

from ..atomic import atomic_path
from ..models.vt_mae import denormalize_pixel_predictions
from .distributed import _Dist, _all_reduce_sum, mask_generator


# =====================================================================================
# Evaluation and figures
# =====================================================================================


def _per_sample(value: torch.Tensor | None, batch: int, reduction: str) -> float:
    if value is None:
        return 0.0
    v = float(value.detach())
    return v / batch if reduction == "sum" else v


@torch.no_grad()
def evaluate(
    model: torch.nn.Module,
    dataset: Dataset,
    batch_size: int,
    device: torch.device | str = "cpu",
    seed: int = 0,
    rank: int = 0,
    world: int = 1,
    num_workers: int = 0,
    _dist: _Dist | None = None,
) -> dict[str, float] | None:
    """Mean per-sample losses over the *whole* dataset (split contiguously over ranks and
    all-reduced). Masks are seeded per batch, so repeated evaluations use the same masks.
    Returns ``{"loss", "img_loss", "tac_loss", "n"}`` or None for an empty dataset.

    (The original pretraining code reported the loss of the last validation batch only: its
    ``val_losses.append`` sits outside the batch loop.)"""
    n = len(dataset)
    if n == 0:
        return None
    dist = _dist or _Dist(world, rank)
    was_training = model.training
    model.eval()
    device = torch.device(device)
    reduction = getattr(model.config, "loss_reduction", "mean")
    idx = np.array_split(np.arange(n), dist.world)[dist.rank].tolist()
    sums = torch.zeros(4, dtype=torch.float64)
    if idx:
        loader = DataLoader(Subset(dataset, idx), batch_size=batch_size, shuffle=False, num_workers=num_workers)
        for b, (img, tac) in enumerate(loader):
            img, tac = img.to(device, non_blocking=True), tac.to(device, non_blocking=True)
            k = img.shape[0]
            out = model(img, tac, generator=mask_generator(seed, b, dist.rank, device, stream=1))
            sums += torch.tensor([
                _per_sample(out.loss, k, reduction) * k,
                _per_sample(out.img_loss, k, reduction) * k,
                _per_sample(out.tac_loss, k, reduction) * k,
                float(k),
            ], dtype=torch.float64)
    sums = _all_reduce_sum(sums.to(device if device.type == "cuda" else "cpu"), dist).cpu()
    model.train(was_training)
    total = float(sums[3])
    return {"loss": float(sums[0]) / total, "img_loss": float(sums[1]) / total,
            "tac_loss": float(sums[2]) / total, "n": int(total)}


_TAC_COLS = ("L", "R", "M", "I", "T")
_TAC_ROWS = ("dist", "mid", "prox", "knu/palm")


@torch.no_grad()
def reconstruction_figure(
    model: torch.nn.Module,
    img: torch.Tensor,
    tac: torch.Tensor,
    path: str | os.PathLike,
    title: str = "",
    seed: int = 0,
) -> Path:
    """PNG of the MAE's reconstructions of a few samples (one column each).

    Image models: rows *masked input* (hidden patches grey), *reconstruction* (predicted
    normalised pixels mapped back with each patch's own mean/std), *target*. Tactile models: rows
    *tactile target* and *tactile reconstruction* as 4x5 glove grids (rows distal, middle,
    proximal, knuckle/palm; columns little..thumb), sensors hidden from the encoder marked x.
    Written with matplotlib's Agg canvas (no pyplot state is touched) via a temporary file.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from ..constants import IMAGENET_MEAN, IMAGENET_STD

    was_training = model.training
    model.eval()
    device = next(model.parameters()).device
    img, tac = img.to(device), tac.to(device)
    out = model(img, tac, generator=mask_generator(seed, 0, 0, device, stream=2))
    model.train(was_training)
    cfg = model.config
    b = img.shape[0] if getattr(model, "has_image", False) else tac.shape[0]
    has_img, has_tac = getattr(model, "has_image", False), getattr(model, "has_tactile", False)
    rows: list[tuple[str, Any]] = []
    if has_img:
        mean = torch.tensor(IMAGENET_MEAN, device=device).view(1, 3, 1, 1)
        std = torch.tensor(IMAGENET_STD, device=device).view(1, 3, 1, 1)

        def rgb(x: torch.Tensor) -> np.ndarray:
            return (x * std + mean).clamp(0, 1).permute(0, 2, 3, 1).float().cpu().numpy()

        p, g = cfg.patch_size, cfg.grid_size
        recon = rgb(denormalize_pixel_predictions(out.img_pred, img, p))
        target = rgb(img)
        hidden = out.img_mask.reshape(b, g, g).repeat_interleave(p, 1).repeat_interleave(p, 2).bool().cpu().numpy()
        masked = target.copy()
        masked[hidden] = 0.5
        rows += [("masked input", masked), ("reconstruction", recon), ("target", target)]
    if has_tac:
        n = cfg.n_tactile
        shape = (4, 5) if n == 20 else (1, n)
        t_target = tac.reshape(b, *shape).float().cpu().numpy()
        t_pred = out.tac_pred.reshape(b, *shape).float().cpu().numpy()
        t_hidden = out.tac_mask.reshape(b, *shape).bool().cpu().numpy()
        rows += [("tactile target", (t_target, t_hidden)), ("tactile recon.", (t_pred, t_hidden))]

    fig = Figure(figsize=(2.1 * b + 1.0, 2.0 * len(rows) + 0.5), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(rows), b, squeeze=False)
    im_for_bar = None
    for r, (label, data) in enumerate(rows):
        for c in range(b):
            ax = axes[r][c]
            if isinstance(data, tuple):
                values, hid = data
                im_for_bar = ax.imshow(values[c], vmin=0.0, vmax=1.0, cmap="viridis")
                ys, xs = np.nonzero(hid[c])
                ax.scatter(xs, ys, marker="x", s=22, c="red", linewidths=1.2)
                if values.shape[1:] == (4, 5):
                    ax.set_xticks(range(5), _TAC_COLS, fontsize=7)
                    ax.set_yticks(range(4), _TAC_ROWS if c == 0 else [""] * 4, fontsize=7)
                else:
                    ax.set_xticks([])
                    ax.set_yticks([])
            else:
                ax.imshow(data[c])
                ax.set_xticks([])
                ax.set_yticks([])
            if c == 0:
                ax.set_ylabel(label, fontsize=9)
    if im_for_bar is not None:
        tac_axes = [axes[r][c] for r in range(len(rows)) if isinstance(rows[r][1], tuple) for c in range(b)]
        fig.colorbar(im_for_bar, ax=tac_axes, shrink=0.8, label="contact (0-1)")
    if title:
        fig.suptitle(title, fontsize=10)
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    return path
