"""A pretraining run's settings (`PretrainConfig`, stored in every checkpoint), its result and the
learning-rate schedule."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any


@dataclass
class PretrainConfig:
    """Everything that defines a pretraining run (stored in every checkpoint)."""

    model_kind: str = "vt"
    data_dir: str = ""
    out_dir: str = ""
    epochs: int = 400
    batch_size: int = 64
    """Global (effective) batch over all ranks and micro-batches; the original used 64."""
    base_lr: float = 1.5e-4
    warmup_epochs: float | None = None
    """Default: ``epochs / 20`` (the original's 20 of 400)."""
    weight_decay: float = 0.05
    betas: tuple[float, float] = (0.9, 0.95)
    min_lr: float = 0.0
    seed: int = 21
    img_size: int = 224
    model_overrides: dict[str, Any] = field(default_factory=dict)
    num_workers: int = 0
    max_steps: int | None = None
    """Hard stop after this many optimiser steps in total (checkpointed, resumable)."""
    steps_per_epoch: int | None = None
    """Cap on the batches of one epoch (the schedule and validation follow this shorter epoch)."""
    micro_batch_size: int | None = None
    """Per-rank micro-batch; default: the whole per-rank batch (no accumulation)."""
    recon_images: int = 4
    log_every: int = 10

    def resolved_warmup(self) -> float:
        return float(self.epochs) / 20.0 if self.warmup_epochs is None else float(self.warmup_epochs)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["betas"] = list(self.betas)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "PretrainConfig":
        known = {f for f in cls.__dataclass_fields__}
        values = {k: v for k, v in d.items() if k in known}
        if "betas" in values:
            values["betas"] = tuple(values["betas"])
        return cls(**values)


@dataclass
class PretrainResult:
    out_dir: str
    encoder_path: str
    step: int
    epoch: int
    """Completed epochs."""
    metrics: list[dict[str, Any]]
    """The rows of ``metrics.jsonl`` (epoch 0 = before training)."""
    stopped_early: bool = False

    @property
    def val_loss_start(self) -> float | None:
        return next((r["val_loss"] for r in self.metrics if r["epoch"] == 0), None)

    @property
    def val_loss_end(self) -> float | None:
        rows = [r for r in self.metrics if r.get("val_loss") is not None]
        return rows[-1]["val_loss"] if rows else None


def scaled_lr(base_lr: float, global_batch: int) -> float:
    """The peak learning rate: ``base_lr * global_batch / 256``."""
    return float(base_lr) * float(global_batch) / 256.0


def lr_at(epoch: float, peak_lr: float, warmup_epochs: float, total_epochs: float, min_lr: float = 0.0) -> float:
    """Linear warm-up from 0 to ``peak_lr`` over ``warmup_epochs``, then half a cosine down to
    ``min_lr`` at ``total_epochs``; ``epoch`` is fractional (``step / steps_per_epoch``)."""
    if warmup_epochs > 0 and epoch < warmup_epochs:
        return peak_lr * epoch / warmup_epochs
    if total_epochs <= warmup_epochs:
        return peak_lr
    progress = min(1.0, max(0.0, (epoch - warmup_epochs) / (total_epochs - warmup_epochs)))
    return min_lr + (peak_lr - min_lr) * 0.5 * (1.0 + math.cos(math.pi * progress))
