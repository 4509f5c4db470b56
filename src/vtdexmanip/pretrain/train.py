"""Pretraining loop of the ViTac masked autoencoders (VT-JointPretrain, V-Pretrain, T-Pretrain).

:func:`pretrain` trains one of :mod:`vtdexmanip.models.vt_mae`'s MAEs on a folder written by
:func:`vtdexmanip.data.preprocess.prepare`, following the original optimisation (facts 6.3):

* AdamW, betas (0.9, 0.95), weight decay 0.05 only on parameters with ndim >= 2 that are not
  biases (:func:`~vtdexmanip.models.vt_mae.adamw_param_groups`);
* peak lr = ``base_lr * global_batch / 256`` (1.5e-4 * 64 / 256 = 3.75e-5 with the defaults);
* linear warm-up then cosine decay to ``min_lr`` (0), set before every optimiser step from the
  fractional epoch ``step / steps_per_epoch``;
* the MAE's own losses (all patches / all sensors; VT = img + 10 * tac).

Run folder (rank 0 writes everything)::

    <out>/model_config.json             model + training settings (original-style sections too)
    <out>/metrics.jsonl                 one row per epoch; epoch 0 = validation before training
    <out>/recon_epoch=<e>.png           reconstruction figure of every validation
    <out>/checkpoints/epoch=<e>.pt      model, optimizer, scheduler position, counters, RNG, config
    <out>/checkpoints/latest.pt         the newest of those (also written when max_steps stops a run)
    <out>/encoder.pt                    final model only; ``vt_mae.load_mae(<out>/encoder.pt)``

Every file is written to a temporary name and moved into place with ``os.replace``.

Determinism and distribution
----------------------------
``batch_size`` is the *global* batch. Under ``torchrun`` (``WORLD_SIZE`` > 1) the model is wrapped
in DistributedDataParallel (gloo on CPU, nccl on GPU) and every rank takes a contiguous slice of
each global batch (:class:`GlobalBatchSampler`, a ``DistributedSampler``). A rank's slice can be
split further into micro-batches (``micro_batch_size``, gradient accumulation, as the original's
``native_bsz``). The global batches depend only on ``(seed, epoch)``, and the MAE masks of micro-
batch ``k`` of global step ``s`` come from a generator seeded with ``(seed, s, k)``. So a run is
reproducible, a resumed run continues bit-for-bit (also from the middle of an epoch), and two ranks
with micro-batch ``m`` compute the same update as one process with two micro-batches of ``m``.

With V/T's ``"sum"`` loss reduction the loss of each micro-batch is scaled by the world size, so
that the all-reduced (averaged) gradient is the gradient of the sum over the global batch. Logged
losses are per-sample: for ``"sum"`` models they are divided by the micro-batch size.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable

import torch

from ..models.vt_mae import MODEL_CLASSES
from ..safe_load import safe_torch_load
from .config import PretrainConfig, PretrainResult, lr_at, scaled_lr
from .distributed import GlobalBatchSampler, _init_distributed, free_port, mask_generator, spawn_local
from .figures import reconstruction_figure
from .loop import PretrainLoop
from .run_files import TRAIN_FORMAT, original_style_config
from .validation import evaluate

__all__ = [
    "PretrainConfig",
    "PretrainResult",
    "TINY_OVERRIDES",
    "GlobalBatchSampler",
    "scaled_lr",
    "lr_at",
    "mask_generator",
    "evaluate",
    "reconstruction_figure",
    "original_style_config",
    "pretrain",
    "pretrain_config",
    "spawn_local",
    "free_port",
]

#: A small model for smoke tests (``vtdex pretrain --tiny``).
TINY_OVERRIDES: dict[str, Any] = {
    "encoder_depth": 2, "encoder_dim": 64, "encoder_heads": 4,
    "decoder_depth": 1, "decoder_dim": 32, "decoder_heads": 4,
}
_TINY_TACTILE = {"tactile_embed_dim": 64}

_SIGNATURE_DEFAULTS = {
    "batch_size": 64, "base_lr": 1.5e-4, "warmup_epochs": None, "weight_decay": 0.05, "seed": 21,
    "img_size": 224, "model_overrides": None, "micro_batch_size": None, "min_lr": 0.0, "steps_per_epoch": None,
}
"""`pretrain`'s defaults of the settings a resumed run keeps (giving the default means "the run's")."""


def _resolve_resume(resume_dir: str | os.PathLike) -> Path:
    p = Path(resume_dir)
    for cand in (p / "checkpoints" / "latest.pt", p / "latest.pt", p):
        if cand.is_file():
            return cand
    raise FileNotFoundError(f"no checkpoint to resume from in {p} (looked for checkpoints/latest.pt)")


def pretrain(
    model_kind: str | None,
    data_dir: str | os.PathLike | None,
    out_dir: str | os.PathLike | None,
    epochs: int,
    batch_size: int = 64,
    base_lr: float = 1.5e-4,
    warmup_epochs: float | None = None,
    weight_decay: float = 0.05,
    seed: int = 21,
    resume_dir: str | os.PathLike | None = None,
    img_size: int = 224,
    model_overrides: dict[str, Any] | None = None,
    num_workers: int = 0,
    max_steps: int | None = None,
    *,
    steps_per_epoch: int | None = None,
    micro_batch_size: int | None = None,
    min_lr: float = 0.0,
    device: str | torch.device | None = None,
    recon_images: int = 4,
    log_every: int = 10,
    log: Callable[[str], None] | None = print,
) -> PretrainResult:
    """Pretrain an MAE (``model_kind`` "vt", "v" or "t") on the packed folder ``data_dir``.

    ``epochs`` is the total number of epochs (also when resuming); ``batch_size`` the global
    batch; ``warmup_epochs`` defaults to ``epochs / 20``; ``model_overrides`` go to
    :func:`~vtdexmanip.models.vt_mae.build_mae` (``img_size`` is added for image models; images
    are resized to it). ``max_steps`` stops after that many optimiser steps in total, saving
    ``checkpoints/latest.pt`` (resume later with ``resume_dir``); ``steps_per_epoch`` shortens every
    epoch instead (the schedule, validation and checkpoints still happen per epoch).

    ``resume_dir`` continues the run in that folder (``out_dir`` defaults to it) from its
    ``checkpoints/latest.pt``: model, optimizer, step and epoch counters, the position inside the
    epoch, the running epoch sums and the RNG states are restored, so the continued run equals an
    uninterrupted one. The saved settings are used; passing a different value for one of them
    (other than ``epochs``, ``max_steps``, ``num_workers``, ``data_dir``) raises ``ValueError``,
    unless it is the signature default, which is ignored.

    Launched by ``torchrun`` (``WORLD_SIZE`` > 1) it trains with DistributedDataParallel; only rank
    0 writes files. Returns a :class:`PretrainResult` (on every rank).
    """
    say = (lambda msg: None) if log is None else log
    dist, dev = _init_distributed(torch.device(device) if device is not None else None)
    if not dist.main:
        say = lambda msg: None  # noqa: E731
    given = PretrainConfig(
        model_kind=model_kind, data_dir=data_dir, out_dir=out_dir, epochs=epochs, batch_size=batch_size,
        base_lr=base_lr, warmup_epochs=warmup_epochs, weight_decay=weight_decay, seed=seed, img_size=img_size,
        model_overrides=model_overrides, num_workers=num_workers, max_steps=max_steps,
        steps_per_epoch=steps_per_epoch, micro_batch_size=micro_batch_size, min_lr=min_lr,
        recon_images=recon_images, log_every=log_every)
    try:
        cfg, ckpt, src_run = pretrain_config(given, resume_dir)
        return PretrainLoop(cfg, dist, dev, say, ckpt=ckpt, src_run=src_run).run()
    finally:
        if dist.initialized_here:
            import torch.distributed as td

            td.destroy_process_group()


def pretrain_config(given: PretrainConfig, resume_dir: str | os.PathLike | None = None
                    ) -> tuple[PretrainConfig, dict | None, Path | None]:
    """The settings of the run `pretrain` was asked for: `given` (its arguments, unnormalised: ``None`` where
    not given) for a new run; with `resume_dir` the saved run's settings merged with `given` (see
    `pretrain`). Returns (config, the checkpoint to resume or None, the run folder it came from or None)."""
    if resume_dir is not None:
        ckpt_path = _resolve_resume(resume_dir)
        ckpt = safe_torch_load(ckpt_path, "cpu", what="checkpoint")  # refuses pickled code, names the file
        if not isinstance(ckpt, dict) or ckpt.get("train_format") != TRAIN_FORMAT:
            raise ValueError(f"{ckpt_path} is not a vtdexmanip pretraining checkpoint (no training state)")
        src_run = ckpt_path.parent.parent if ckpt_path.parent.name == "checkpoints" else ckpt_path.parent
        cfg = _merge_resume(PretrainConfig.from_dict(ckpt["train_config"]), given)
        cfg.out_dir = str(given.out_dir if given.out_dir is not None else Path(resume_dir))
        return cfg, ckpt, src_run
    missing = [k for k in ("model_kind", "data_dir", "out_dir") if getattr(given, k) in (None, "")]
    if missing:
        raise ValueError(f"pretrain needs {', '.join(missing)} (or resume_dir)")
    kind = str(given.model_kind).lower()
    if kind not in MODEL_CLASSES:
        raise ValueError(f"unknown model kind {given.model_kind!r}; use one of {sorted(MODEL_CLASSES)}")
    cfg = PretrainConfig(
        model_kind=kind, data_dir=str(given.data_dir), out_dir=str(given.out_dir), epochs=int(given.epochs),
        batch_size=int(given.batch_size), base_lr=float(given.base_lr), warmup_epochs=given.warmup_epochs,
        weight_decay=float(given.weight_decay), min_lr=float(given.min_lr), seed=int(given.seed),
        img_size=int(given.img_size), model_overrides=dict(given.model_overrides or {}),
        num_workers=int(given.num_workers or 0), max_steps=given.max_steps, steps_per_epoch=given.steps_per_epoch,
        micro_batch_size=given.micro_batch_size, recon_images=int(given.recon_images),
        log_every=int(given.log_every))
    return cfg, None, None


def _merge_resume(saved: PretrainConfig, given: PretrainConfig) -> PretrainConfig:
    cfg = PretrainConfig.from_dict(saved.to_dict())
    conflicts = []
    for key, default in _SIGNATURE_DEFAULTS.items():
        value = getattr(given, key)
        saved_value = getattr(saved, key)
        if key == "model_overrides":
            value = dict(value or {})
            if value and value != saved_value:
                conflicts.append(f"{key}={value} (run has {saved_value})")
            continue
        if value is None or value == default or value == saved_value:
            continue
        conflicts.append(f"{key}={value!r} (run has {saved_value!r})")
    if given.model_kind not in (None, saved.model_kind):
        conflicts.append(f"model_kind={given.model_kind!r} (run has {saved.model_kind!r})")
    if conflicts:
        raise ValueError("cannot resume with different settings: " + ", ".join(conflicts))
    cfg.epochs = int(given.epochs) if given.epochs is not None else saved.epochs
    cfg.max_steps = given.max_steps
    cfg.num_workers = int(given.num_workers or 0)
    if given.data_dir is not None:
        cfg.data_dir = str(given.data_dir)
    cfg.recon_images = int(given.recon_images)
    cfg.log_every = int(given.log_every)
    return cfg
