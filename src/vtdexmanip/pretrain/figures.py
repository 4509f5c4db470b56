"""Figures of a pretraining run: the MAE's reconstructions of a few fixed samples after every validation."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..atomic import atomic_path
from ..models.vt_mae import denormalize_pixel_predictions
from .distributed import mask_generator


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


def figure_samples(val_set, train_set, n: int) -> list:
    """The `n` samples every reconstruction figure shows: spread evenly over the validation split (the train
    split when there is no validation data)."""
    n_show = min(n, len(val_set) if len(val_set) else len(train_set))
    show_set = val_set if len(val_set) else train_set
    return [show_set[i] for i in np.linspace(0, len(show_set) - 1, n_show).round().astype(int)] if n_show else []


def epoch_figure(model: torch.nn.Module, samples: list, out: Path, kind: str, epoch: int, step: int,
                 val_loss: float | None, seed: int) -> Path:
    """``<out>/recon_epoch=<epoch>.png``: the reconstructions of `samples` after the validation of `epoch`."""
    imgs = torch.stack([s[0] for s in samples])
    tacs = torch.stack([s[1] for s in samples])
    vl = "n/a" if val_loss is None else f"{val_loss:.4f}"
    return reconstruction_figure(model, imgs, tacs, out / f"recon_epoch={epoch}.png",
                                 title=f"{kind.upper()}-MAE, epoch {epoch}, step {step}, val loss {vl}", seed=seed)
