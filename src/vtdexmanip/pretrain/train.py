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

import json
import math
import os
import random
import time
import warnings
from contextlib import nullcontext
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from torch.utils.data import DataLoader

from ..models.vt_mae import (
    MODEL_CLASSES,
    adamw_param_groups,
    build_mae,
    config_from_dict,
    save_checkpoint,
)
from ..safe_load import safe_torch_load
from .distributed import (GlobalBatchSampler, _all_reduce_sum, _barrier, _Dist, _init_distributed, free_port,
                          mask_generator, spawn_local)
from .run_files import (TRAIN_FORMAT, _atomic_write_text, _link_or_copy, _read_metrics, _rng_state, _set_rng_state,
                        _write_metrics, original_style_config)
from .validation import _per_sample, evaluate, reconstruction_figure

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


# =====================================================================================
# Configuration and result
# =====================================================================================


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


# =====================================================================================
# Schedule
# =====================================================================================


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


# =====================================================================================
# The loop
# =====================================================================================


def _build_model(cfg: PretrainConfig) -> torch.nn.Module:
    overrides = dict(cfg.model_overrides or {})
    if cfg.model_kind in ("vt", "v"):
        overrides.setdefault("img_size", cfg.img_size)
    return build_mae(cfg.model_kind, **overrides)


def _datasets(cfg: PretrainConfig, img_size: int | None):
    from ..data.preprocess import PackedDataset

    needs_img = cfg.model_kind in ("vt", "v")
    kw = dict(normalize=needs_img, resize=img_size if needs_img else None)
    train = PackedDataset(cfg.data_dir, "train", **kw)
    val = PackedDataset(cfg.data_dir, "val", **kw)
    return train, val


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
    try:
        return _pretrain(locals_=dict(
            model_kind=model_kind, data_dir=data_dir, out_dir=out_dir, epochs=epochs, batch_size=batch_size,
            base_lr=base_lr, warmup_epochs=warmup_epochs, weight_decay=weight_decay, seed=seed, img_size=img_size,
            model_overrides=model_overrides, num_workers=num_workers, max_steps=max_steps,
            steps_per_epoch=steps_per_epoch, micro_batch_size=micro_batch_size, min_lr=min_lr,
            recon_images=recon_images, log_every=log_every,
        ), resume_dir=resume_dir, dist=dist, device=dev, say=say)
    finally:
        if dist.initialized_here:
            import torch.distributed as td

            td.destroy_process_group()


def _merge_resume(saved: PretrainConfig, given: dict[str, Any]) -> PretrainConfig:
    cfg = PretrainConfig.from_dict(saved.to_dict())
    conflicts = []
    for key, default in _SIGNATURE_DEFAULTS.items():
        value = given.get(key)
        saved_value = getattr(saved, key)
        if key == "model_overrides":
            value = dict(value or {})
            if value and value != saved_value:
                conflicts.append(f"{key}={value} (run has {saved_value})")
            continue
        if value is None or value == default or value == saved_value:
            continue
        conflicts.append(f"{key}={value!r} (run has {saved_value!r})")
    if given.get("model_kind") not in (None, saved.model_kind):
        conflicts.append(f"model_kind={given['model_kind']!r} (run has {saved.model_kind!r})")
    if conflicts:
        raise ValueError("cannot resume with different settings: " + ", ".join(conflicts))
    cfg.epochs = int(given["epochs"]) if given.get("epochs") is not None else saved.epochs
    cfg.max_steps = given.get("max_steps")
    cfg.num_workers = int(given.get("num_workers") or 0)
    if given.get("data_dir") is not None:
        cfg.data_dir = str(given["data_dir"])
    cfg.recon_images = int(given.get("recon_images", cfg.recon_images))
    cfg.log_every = int(given.get("log_every", cfg.log_every))
    return cfg


def _pretrain(locals_: dict[str, Any], resume_dir, dist: _Dist, device: torch.device, say) -> PretrainResult:
    ckpt = None
    src_run = None
    if resume_dir is not None:
        ckpt_path = _resolve_resume(resume_dir)
        ckpt = safe_torch_load(ckpt_path, "cpu", what="checkpoint")  # refuses pickled code, names the file
        if not isinstance(ckpt, dict) or ckpt.get("train_format") != TRAIN_FORMAT:
            raise ValueError(f"{ckpt_path} is not a vtdexmanip pretraining checkpoint (no training state)")
        src_run = ckpt_path.parent.parent if ckpt_path.parent.name == "checkpoints" else ckpt_path.parent
        cfg = _merge_resume(PretrainConfig.from_dict(ckpt["train_config"]), locals_)
        cfg.out_dir = str(locals_["out_dir"] if locals_["out_dir"] is not None else Path(resume_dir))
    else:
        missing = [k for k in ("model_kind", "data_dir", "out_dir") if locals_.get(k) in (None, "")]
        if missing:
            raise ValueError(f"pretrain needs {', '.join(missing)} (or resume_dir)")
        kind = str(locals_["model_kind"]).lower()
        if kind not in MODEL_CLASSES:
            raise ValueError(f"unknown model kind {locals_['model_kind']!r}; use one of {sorted(MODEL_CLASSES)}")
        cfg = PretrainConfig(
            model_kind=kind, data_dir=str(locals_["data_dir"]), out_dir=str(locals_["out_dir"]),
            epochs=int(locals_["epochs"]), batch_size=int(locals_["batch_size"]), base_lr=float(locals_["base_lr"]),
            warmup_epochs=locals_["warmup_epochs"], weight_decay=float(locals_["weight_decay"]),
            min_lr=float(locals_["min_lr"]), seed=int(locals_["seed"]), img_size=int(locals_["img_size"]),
            model_overrides=dict(locals_["model_overrides"] or {}), num_workers=int(locals_["num_workers"] or 0),
            max_steps=locals_["max_steps"], steps_per_epoch=locals_["steps_per_epoch"],
            micro_batch_size=locals_["micro_batch_size"], recon_images=int(locals_["recon_images"]),
            log_every=int(locals_["log_every"]),
        )

    # ---- validate ---------------------------------------------------------------------------
    if cfg.epochs < 1:
        raise ValueError(f"epochs must be >= 1, got {cfg.epochs}")
    if cfg.batch_size < 1 or cfg.batch_size % dist.world:
        raise ValueError(f"batch_size {cfg.batch_size} must be a positive multiple of the world size {dist.world}")
    per_rank = cfg.batch_size // dist.world
    micro = per_rank if cfg.micro_batch_size is None else int(cfg.micro_batch_size)
    if micro < 1 or per_rank % micro:
        raise ValueError(f"micro_batch_size {micro} must divide the per-rank batch {per_rank}")
    accum = per_rank // micro
    for key in ("max_steps", "steps_per_epoch"):
        v = getattr(cfg, key)
        if v is not None and int(v) < 1:
            raise ValueError(f"{key} must be >= 1, got {v}")
    out = Path(cfg.out_dir)
    ck_dir = out / "checkpoints"
    if ckpt is None and (ck_dir / "latest.pt").exists():
        raise ValueError(f"{out} already holds a pretraining run; continue it with resume_dir={str(out)!r} "
                         "(vtdex pretrain --resume) or choose another out_dir")

    # ---- model, optimiser, data ---------------------------------------------------------------
    if ckpt is not None:
        model = MODEL_CLASSES[ckpt["config"]["kind"]](config_from_dict(ckpt["config"]))
        model.load_state_dict(ckpt["model_state_dict"], strict=True)
    else:
        torch.manual_seed(cfg.seed)  # identical initial weights on every rank (DDP broadcasts anyway)
        random.seed(cfg.seed)
        np.random.seed(cfg.seed % 2**32)
        model = _build_model(cfg)
    model.to(device)
    reduction = getattr(model.config, "loss_reduction", "mean")
    img_size = getattr(model.config, "img_size", None)
    optimizer = torch.optim.AdamW(adamw_param_groups(model, cfg.weight_decay), lr=0.0, betas=tuple(cfg.betas))
    if ckpt is not None:
        optimizer.load_state_dict(ckpt["optimizer_state_dict"])
    train_set, val_set = _datasets(cfg, img_size)
    sampler = GlobalBatchSampler(train_set, cfg.batch_size, dist.world, dist.rank, cfg.seed)
    spe = sampler.full_batches if cfg.steps_per_epoch is None else min(sampler.full_batches, int(cfg.steps_per_epoch))
    if spe < 1:
        raise ValueError(
            f"the train split of {cfg.data_dir} has {len(train_set)} samples, fewer than one global batch of "
            f"{cfg.batch_size}; use a smaller batch_size or more data"
        )
    loader = DataLoader(train_set, batch_size=per_rank, sampler=sampler, drop_last=True,
                        num_workers=cfg.num_workers, pin_memory=device.type == "cuda",
                        persistent_workers=False)
    net: torch.nn.Module = model
    if dist.enabled:
        from torch.nn.parallel import DistributedDataParallel as DDP

        import inspect

        # the position-embedding buffers are fixed: no need to sync them on every forward
        sync_kw = ({"forward_sync_buffers": False} if "forward_sync_buffers" in inspect.signature(DDP).parameters
                   else {"broadcast_buffers": False})
        net = DDP(model, device_ids=[device.index] if device.type == "cuda" else None, **sync_kw)
    peak_lr = scaled_lr(cfg.base_lr, cfg.batch_size)
    warmup = cfg.resolved_warmup()

    # ---- counters ---------------------------------------------------------------------------
    if ckpt is not None:
        tr = ckpt["trainer"]
        step, epoch, batch_in_epoch = int(tr["step"]), int(tr["epoch"]), int(tr["batch_in_epoch"])
        # the saved sums are already summed over ranks: rank 0 carries them, the others restart at 0
        sums = tr["epoch_sums"].to(torch.float64).clone() if dist.main else torch.zeros(4, dtype=torch.float64)
        epoch_time = float(tr.get("epoch_time", 0.0))
        if int(tr["steps_per_epoch"]) != spe:
            raise ValueError(f"the run had {tr['steps_per_epoch']} steps per epoch, the data now gives {spe}; "
                             "resume with the same data and batch size")
        _set_rng_state(ckpt["rng"])
        metrics = [r for r in _read_metrics(src_run / "metrics.jsonl") if r["epoch"] <= epoch] if dist.main else []
        say(f"resumed {out} at step {step} (epoch {epoch} done, {batch_in_epoch} batches into the next)")
    else:
        step = epoch = batch_in_epoch = 0
        sums = torch.zeros(4, dtype=torch.float64)
        epoch_time = 0.0
        metrics = []
    if cfg.max_steps is not None and step >= cfg.max_steps:
        raise ValueError(f"the run is already at step {step} >= max_steps {cfg.max_steps}")
    if ckpt is not None and int(ckpt["trainer"].get("total_epochs", cfg.epochs)) != cfg.epochs:
        warnings.warn(f"resuming with epochs={cfg.epochs} (the run was planned for "
                      f"{ckpt['trainer'].get('total_epochs')}): the cosine schedule changes from here on",
                      RuntimeWarning, stacklevel=3)

    n_show = min(cfg.recon_images, len(val_set) if len(val_set) else len(train_set))
    show_set = val_set if len(val_set) else train_set
    show = [show_set[i] for i in np.linspace(0, len(show_set) - 1, n_show).round().astype(int)] if n_show else []

    def trainer_state(global_sums: torch.Tensor | None = None) -> dict[str, Any]:
        return {
            "step": step, "epoch": epoch, "batch_in_epoch": batch_in_epoch, "steps_per_epoch": spe,
            "total_epochs": cfg.epochs, "epoch_time": epoch_time,
            "epoch_sums": (sums if global_sums is None else global_sums).clone().cpu(),
            "world_size": dist.world,
        }

    def extra(global_sums: torch.Tensor | None = None) -> dict[str, Any]:
        e_float = step / spe
        return {
            "train_format": TRAIN_FORMAT,
            "optimizer_state_dict": optimizer.state_dict(),
            "scheduler": {"name": "linear-warmup+cosine-decay", "epoch_float": e_float, "peak_lr": peak_lr,
                          "lr": lr_at(e_float, peak_lr, warmup, cfg.epochs, cfg.min_lr),
                          "warmup_epochs": warmup, "total_epochs": cfg.epochs, "min_lr": cfg.min_lr,
                          "steps_per_epoch": spe},
            "trainer": trainer_state(global_sums),
            "rng": _rng_state(),
            "train_config": cfg.to_dict(),
        }

    def validate(label_epoch: int, train_row: dict[str, Any]) -> dict[str, Any]:
        t0 = time.perf_counter()
        res = evaluate(model, val_set, per_rank, device, cfg.seed, num_workers=cfg.num_workers, _dist=dist)
        row = {"epoch": label_epoch, "step": step, **train_row}
        row.update({"val_loss": None if res is None else res["loss"],
                    "val_img_loss": None if res is None else res["img_loss"],
                    "val_tac_loss": None if res is None else res["tac_loss"],
                    "val_samples": 0 if res is None else res["n"],
                    "val_time_s": round(time.perf_counter() - t0, 3)})
        if dist.main and show:
            imgs = torch.stack([s[0] for s in show])
            tacs = torch.stack([s[1] for s in show])
            vl = "n/a" if row["val_loss"] is None else f"{row['val_loss']:.4f}"
            reconstruction_figure(model, imgs, tacs, out / f"recon_epoch={label_epoch}.png",
                                  title=f"{cfg.model_kind.upper()}-MAE, epoch {label_epoch}, step {step}, val loss {vl}",
                                  seed=cfg.seed)
        return row

    # ---- rank 0 prepares the folder -----------------------------------------------------------
    if dist.main:
        ck_dir.mkdir(parents=True, exist_ok=True)
        _atomic_write_text(out / "model_config.json", json.dumps(original_style_config(model, cfg), indent=2))
    n_params = sum(p.numel() for p in model.parameters())
    say(f"pretrain {cfg.model_kind}: {n_params / 1e6:.2f}M parameters, {len(train_set)} train / {len(val_set)} val "
        f"samples, global batch {cfg.batch_size} (world {dist.world} x {accum} x {micro}), {spe} steps/epoch, "
        f"peak lr {peak_lr:.3g}, warm-up {warmup:g} epochs, device {device}")

    if ckpt is None:
        row = validate(0, {"lr": 0.0, "train_loss": None, "train_img_loss": None, "train_tac_loss": None})
        metrics.append(row)
        if dist.main:
            _write_metrics(out / "metrics.jsonl", metrics)
        say(f"epoch 0 (before training): val loss {row['val_loss']}")

    # ---- train --------------------------------------------------------------------------------
    stopped = False
    net.train()
    while epoch < cfg.epochs and not stopped:
        sampler.set_epoch(epoch, start_batch=batch_in_epoch, max_batches=spe)
        t_epoch = time.perf_counter()
        t_log, n_log = time.perf_counter(), 0
        for img, tac in loader:
            img = img.to(device, non_blocking=True)
            tac = tac.to(device, non_blocking=True)
            lr = lr_at(step / spe, peak_lr, warmup, cfg.epochs, cfg.min_lr)
            for group in optimizer.param_groups:
                group["lr"] = lr
            optimizer.zero_grad(set_to_none=True)
            step_sums = torch.zeros(4, dtype=torch.float64)
            for a in range(accum):
                sl = slice(a * micro, (a + 1) * micro)
                gen = mask_generator(cfg.seed, step, dist.rank * accum + a, device)
                sync = nullcontext() if (not dist.enabled or a == accum - 1) else net.no_sync()
                with sync:
                    o = net(img[sl], tac[sl], generator=gen)
                    if not torch.isfinite(o.loss):
                        raise FloatingPointError(f"non-finite loss {float(o.loss)} at step {step} (lr {lr:.3g})")
                    scale = float(dist.world) if reduction == "sum" else 1.0 / accum
                    (o.loss * scale).backward()
                k = img[sl].shape[0]
                step_sums += torch.tensor([_per_sample(o.loss, k, reduction) * k, _per_sample(o.img_loss, k, reduction) * k,
                                           _per_sample(o.tac_loss, k, reduction) * k, float(k)], dtype=torch.float64)
            optimizer.step()
            sums += step_sums
            step += 1
            batch_in_epoch += 1
            n_log += img.shape[0]
            if cfg.log_every and step % cfg.log_every == 0:
                dt = time.perf_counter() - t_log
                say(f"  epoch {epoch + 1} step {step} ({batch_in_epoch}/{spe}) loss "
                    f"{step_sums[0] / step_sums[3]:.4f} lr {lr:.3g} ({n_log * dist.world / max(dt, 1e-9):.1f} samples/s)")
                t_log, n_log = time.perf_counter(), 0
            if cfg.max_steps is not None and step >= cfg.max_steps:
                stopped = True
                break
        epoch_time += time.perf_counter() - t_epoch

        if batch_in_epoch < spe:  # stopped inside the epoch: checkpoint the position, no validation
            partial = _all_reduce_sum(sums.clone().to(device if device.type == "cuda" else "cpu"), dist).cpu()
            if dist.main:
                save_checkpoint(model, ck_dir / "latest.pt", extra(partial))
            say(f"stopped at step {step} (max_steps), {batch_in_epoch}/{spe} batches into epoch {epoch + 1}; "
                f"resume with resume_dir={str(out)!r}")
            break

        total = _all_reduce_sum(sums.clone().to(device if device.type == "cuda" else "cpu"), dist).cpu()
        epoch += 1
        train_row = {
            "lr": lr_at(step / spe, peak_lr, warmup, cfg.epochs, cfg.min_lr),
            "train_loss": float(total[0] / total[3]), "train_img_loss": float(total[1] / total[3]),
            "train_tac_loss": float(total[2] / total[3]), "train_time_s": round(epoch_time, 3),
            "train_samples_per_s": round(float(total[3]) / max(epoch_time, 1e-9), 3),
        }
        batch_in_epoch = 0
        sums.zero_()
        epoch_time = 0.0
        row = validate(epoch, train_row)
        metrics.append(row)
        if dist.main:
            _write_metrics(out / "metrics.jsonl", metrics)
            ex = extra()
            path = save_checkpoint(model, ck_dir / f"epoch={epoch}.pt", ex)
            _link_or_copy(path, ck_dir / "latest.pt", model, ex)
        vl = "n/a" if row["val_loss"] is None else f"{row['val_loss']:.4f}"
        say(f"epoch {epoch}/{cfg.epochs}: train loss {row['train_loss']:.4f}, val loss {vl}, "
            f"{row['train_samples_per_s']:.1f} samples/s")
        net.train()

    # ---- final model --------------------------------------------------------------------------
    enc = out / "encoder.pt"
    if dist.main:
        last_val = next((r["val_loss"] for r in reversed(metrics) if r.get("val_loss") is not None), None)
        save_checkpoint(model, enc, {"step": step, "epoch": epoch, "val_loss": last_val,
                                     "train_config": cfg.to_dict()})
        say(f"encoder written: {enc}")
    _barrier(dist)
    return PretrainResult(str(out), str(enc), step, epoch, metrics, stopped_early=stopped and epoch < cfg.epochs)
