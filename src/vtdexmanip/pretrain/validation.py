"""Validation of a pretraining run: per-sample losses over the validation split (the reconstruction figure
of every validation is in `figures.py`)."""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Subset

from .distributed import _Dist, _all_reduce_sum, mask_generator
from .figures import reconstruction_figure  # noqa: F401  (its earlier home)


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
