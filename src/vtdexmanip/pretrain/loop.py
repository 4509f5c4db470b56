"""The pretraining loop: model, optimiser and data of a resolved `PretrainConfig`, the optimiser steps with
micro-batches and DDP, per-epoch validation, checkpoints and the final encoder (see `train.py`)."""

from __future__ import annotations

import inspect
import json
import random
import time
import warnings
from contextlib import nullcontext
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from torch.utils.data import DataLoader

from ..models.vt_mae import MODEL_CLASSES, adamw_param_groups, build_mae, config_from_dict, save_checkpoint
from .config import PretrainConfig, PretrainResult, lr_at, scaled_lr
from .distributed import GlobalBatchSampler, _all_reduce_sum, _barrier, _Dist, mask_generator
from .figures import epoch_figure, figure_samples
from .run_files import (TRAIN_FORMAT, _atomic_write_text, _link_or_copy, _read_metrics, _rng_state, _set_rng_state,
                        _write_metrics, original_style_config)
from .validation import _per_sample, evaluate


def build_model(cfg: PretrainConfig) -> torch.nn.Module:
    overrides = dict(cfg.model_overrides or {})
    if cfg.model_kind in ("vt", "v"):
        overrides.setdefault("img_size", cfg.img_size)
    return build_mae(cfg.model_kind, **overrides)


def datasets(cfg: PretrainConfig, img_size: int | None):
    from ..data.preprocess import PackedDataset

    needs_img = cfg.model_kind in ("vt", "v")
    kw = dict(normalize=needs_img, resize=img_size if needs_img else None)
    return PackedDataset(cfg.data_dir, "train", **kw), PackedDataset(cfg.data_dir, "val", **kw)


class PretrainLoop:
    """One pretraining run in progress (a new one, or the one `ckpt` was saved from, in `src_run`)."""

    def __init__(self, cfg: PretrainConfig, dist: _Dist, device: torch.device, say: Callable[[str], None],
                 ckpt: dict | None = None, src_run: Path | None = None):
        self.cfg, self.dist, self.device, self.say, self.ckpt = cfg, dist, device, say, ckpt
        self._check_batches()
        self.out = Path(cfg.out_dir)
        self.ck_dir = self.out / "checkpoints"
        if ckpt is None and (self.ck_dir / "latest.pt").exists():
            raise ValueError(f"{self.out} already holds a pretraining run; continue it with "
                             f"resume_dir={str(self.out)!r} (vtdex pretrain --resume) or choose another out_dir")
        self._build()
        self._restore_counters(src_run)
        self.show = figure_samples(self.val_set, self.train_set, cfg.recon_images)

    # ---- setup ---------------------------------------------------------------------------------
    def _check_batches(self) -> None:
        cfg, dist = self.cfg, self.dist
        if cfg.epochs < 1:
            raise ValueError(f"epochs must be >= 1, got {cfg.epochs}")
        if cfg.batch_size < 1 or cfg.batch_size % dist.world:
            raise ValueError(f"batch_size {cfg.batch_size} must be a positive multiple of the world size {dist.world}")
        self.per_rank = cfg.batch_size // dist.world
        self.micro = self.per_rank if cfg.micro_batch_size is None else int(cfg.micro_batch_size)
        if self.micro < 1 or self.per_rank % self.micro:
            raise ValueError(f"micro_batch_size {self.micro} must divide the per-rank batch {self.per_rank}")
        self.accum = self.per_rank // self.micro
        for key in ("max_steps", "steps_per_epoch"):
            v = getattr(cfg, key)
            if v is not None and int(v) < 1:
                raise ValueError(f"{key} must be >= 1, got {v}")

    def _build(self) -> None:
        """Model, optimiser, data loader and (under torchrun) the DDP wrapper."""
        cfg, ckpt, device, dist = self.cfg, self.ckpt, self.device, self.dist
        if ckpt is not None:
            model = MODEL_CLASSES[ckpt["config"]["kind"]](config_from_dict(ckpt["config"]))
            model.load_state_dict(ckpt["model_state_dict"], strict=True)
        else:
            torch.manual_seed(cfg.seed)  # identical initial weights on every rank (DDP broadcasts anyway)
            random.seed(cfg.seed)
            np.random.seed(cfg.seed % 2**32)
            model = build_model(cfg)
        model.to(device)
        self.model = model
        self.reduction = getattr(model.config, "loss_reduction", "mean")
        img_size = getattr(model.config, "img_size", None)
        self.optimizer = torch.optim.AdamW(adamw_param_groups(model, cfg.weight_decay), lr=0.0,
                                           betas=tuple(cfg.betas))
        if ckpt is not None:
            self.optimizer.load_state_dict(ckpt["optimizer_state_dict"])
        self.train_set, self.val_set = datasets(cfg, img_size)
        self.sampler = GlobalBatchSampler(self.train_set, cfg.batch_size, dist.world, dist.rank, cfg.seed)
        full = self.sampler.full_batches
        self.spe = full if cfg.steps_per_epoch is None else min(full, int(cfg.steps_per_epoch))
        if self.spe < 1:
            raise ValueError(
                f"the train split of {cfg.data_dir} has {len(self.train_set)} samples, fewer than one global batch "
                f"of {cfg.batch_size}; use a smaller batch_size or more data"
            )
        self.loader = DataLoader(self.train_set, batch_size=self.per_rank, sampler=self.sampler, drop_last=True,
                                 num_workers=cfg.num_workers, pin_memory=device.type == "cuda",
                                 persistent_workers=False)
        self.net: torch.nn.Module = model
        if dist.enabled:
            from torch.nn.parallel import DistributedDataParallel as DDP

            # the position-embedding buffers are fixed: no need to sync them on every forward
            sync_kw = ({"forward_sync_buffers": False} if "forward_sync_buffers" in inspect.signature(DDP).parameters
                       else {"broadcast_buffers": False})
            self.net = DDP(model, device_ids=[device.index] if device.type == "cuda" else None, **sync_kw)
        self.peak_lr = scaled_lr(cfg.base_lr, cfg.batch_size)
        self.warmup = cfg.resolved_warmup()

    def _restore_counters(self, src_run: Path | None) -> None:
        cfg, ckpt, dist = self.cfg, self.ckpt, self.dist
        if ckpt is not None:
            tr = ckpt["trainer"]
            self.step, self.epoch, self.batch_in_epoch = int(tr["step"]), int(tr["epoch"]), int(tr["batch_in_epoch"])
            # the saved sums are already summed over ranks: rank 0 carries them, the others restart at 0
            self.sums = tr["epoch_sums"].to(torch.float64).clone() if dist.main else torch.zeros(4, dtype=torch.float64)
            self.epoch_time = float(tr.get("epoch_time", 0.0))
            if int(tr["steps_per_epoch"]) != self.spe:
                raise ValueError(f"the run had {tr['steps_per_epoch']} steps per epoch, the data now gives {self.spe}; "
                                 "resume with the same data and batch size")
            _set_rng_state(ckpt["rng"])
            self.metrics = ([r for r in _read_metrics(src_run / "metrics.jsonl") if r["epoch"] <= self.epoch]
                            if dist.main else [])
            self.say(f"resumed {self.out} at step {self.step} (epoch {self.epoch} done, {self.batch_in_epoch} "
                     "batches into the next)")
        else:
            self.step = self.epoch = self.batch_in_epoch = 0
            self.sums = torch.zeros(4, dtype=torch.float64)
            self.epoch_time = 0.0
            self.metrics = []
        if cfg.max_steps is not None and self.step >= cfg.max_steps:
            raise ValueError(f"the run is already at step {self.step} >= max_steps {cfg.max_steps}")
        if ckpt is not None and int(ckpt["trainer"].get("total_epochs", cfg.epochs)) != cfg.epochs:
            warnings.warn(f"resuming with epochs={cfg.epochs} (the run was planned for "
                          f"{ckpt['trainer'].get('total_epochs')}): the cosine schedule changes from here on",
                          RuntimeWarning, stacklevel=4)

    # ---- checkpoint contents ---------------------------------------------------------------------
    def lr(self) -> float:
        return lr_at(self.step / self.spe, self.peak_lr, self.warmup, self.cfg.epochs, self.cfg.min_lr)

    def trainer_state(self, global_sums: torch.Tensor | None = None) -> dict[str, Any]:
        return {
            "step": self.step, "epoch": self.epoch, "batch_in_epoch": self.batch_in_epoch,
            "steps_per_epoch": self.spe, "total_epochs": self.cfg.epochs, "epoch_time": self.epoch_time,
            "epoch_sums": (self.sums if global_sums is None else global_sums).clone().cpu(),
            "world_size": self.dist.world,
        }

    def extra(self, global_sums: torch.Tensor | None = None) -> dict[str, Any]:
        """What a checkpoint holds beside the model: optimiser, schedule position, counters, RNG, config."""
        cfg = self.cfg
        return {
            "train_format": TRAIN_FORMAT,
            "optimizer_state_dict": self.optimizer.state_dict(),
            "scheduler": {"name": "linear-warmup+cosine-decay", "epoch_float": self.step / self.spe,
                          "peak_lr": self.peak_lr, "lr": self.lr(), "warmup_epochs": self.warmup,
                          "total_epochs": cfg.epochs, "min_lr": cfg.min_lr, "steps_per_epoch": self.spe},
            "trainer": self.trainer_state(global_sums),
            "rng": _rng_state(),
            "train_config": cfg.to_dict(),
        }

    # ---- validation --------------------------------------------------------------------------------
    def validate(self, label_epoch: int, train_row: dict[str, Any]) -> dict[str, Any]:
        cfg = self.cfg
        t0 = time.perf_counter()
        res = evaluate(self.model, self.val_set, self.per_rank, self.device, cfg.seed, num_workers=cfg.num_workers,
                       _dist=self.dist)
        row = {"epoch": label_epoch, "step": self.step, **train_row}
        row.update({"val_loss": None if res is None else res["loss"],
                    "val_img_loss": None if res is None else res["img_loss"],
                    "val_tac_loss": None if res is None else res["tac_loss"],
                    "val_samples": 0 if res is None else res["n"],
                    "val_time_s": round(time.perf_counter() - t0, 3)})
        if self.dist.main and self.show:
            epoch_figure(self.model, self.show, self.out, cfg.model_kind, label_epoch, self.step, row["val_loss"],
                         cfg.seed)
        return row

    # ---- one optimiser step ------------------------------------------------------------------------
    def train_step(self, img: torch.Tensor, tac: torch.Tensor) -> tuple[torch.Tensor, float]:
        """One optimiser step over the rank's slice of a global batch, in micro-batches; returns the step's
        (loss * n, img loss * n, tac loss * n, n) sums and the learning rate."""
        cfg, dist, micro, accum = self.cfg, self.dist, self.micro, self.accum
        img = img.to(self.device, non_blocking=True)
        tac = tac.to(self.device, non_blocking=True)
        lr = self.lr()
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        self.optimizer.zero_grad(set_to_none=True)
        step_sums = torch.zeros(4, dtype=torch.float64)
        for a in range(accum):
            sl = slice(a * micro, (a + 1) * micro)
            gen = mask_generator(cfg.seed, self.step, dist.rank * accum + a, self.device)
            sync = nullcontext() if (not dist.enabled or a == accum - 1) else self.net.no_sync()
            with sync:
                o = self.net(img[sl], tac[sl], generator=gen)
                if not torch.isfinite(o.loss):
                    raise FloatingPointError(f"non-finite loss {float(o.loss)} at step {self.step} (lr {lr:.3g})")
                scale = float(dist.world) if self.reduction == "sum" else 1.0 / accum
                (o.loss * scale).backward()
            k = img[sl].shape[0]
            r = self.reduction
            step_sums += torch.tensor([_per_sample(o.loss, k, r) * k, _per_sample(o.img_loss, k, r) * k,
                                       _per_sample(o.tac_loss, k, r) * k, float(k)], dtype=torch.float64)
        self.optimizer.step()
        self.sums += step_sums
        self.step += 1
        self.batch_in_epoch += 1
        return step_sums, lr

    def _global_sums(self) -> torch.Tensor:
        return _all_reduce_sum(self.sums.clone().to(self.device if self.device.type == "cuda" else "cpu"),
                               self.dist).cpu()

    # ---- the run -------------------------------------------------------------------------------------
    def run(self) -> PretrainResult:
        cfg, dist, say, out = self.cfg, self.dist, self.say, self.out
        if dist.main:  # rank 0 prepares the folder
            self.ck_dir.mkdir(parents=True, exist_ok=True)
            _atomic_write_text(out / "model_config.json", json.dumps(original_style_config(self.model, cfg), indent=2))
        n_params = sum(p.numel() for p in self.model.parameters())
        say(f"pretrain {cfg.model_kind}: {n_params / 1e6:.2f}M parameters, {len(self.train_set)} train / "
            f"{len(self.val_set)} val samples, global batch {cfg.batch_size} (world {dist.world} x {self.accum} x "
            f"{self.micro}), {self.spe} steps/epoch, peak lr {self.peak_lr:.3g}, warm-up {self.warmup:g} epochs, "
            f"device {self.device}")
        if self.ckpt is None:
            row = self.validate(0, {"lr": 0.0, "train_loss": None, "train_img_loss": None, "train_tac_loss": None})
            self.metrics.append(row)
            if dist.main:
                _write_metrics(out / "metrics.jsonl", self.metrics)
            say(f"epoch 0 (before training): val loss {row['val_loss']}")
        stopped = False
        self.net.train()
        while self.epoch < cfg.epochs and not stopped:
            stopped = self._train_epoch()
            if self.batch_in_epoch < self.spe:  # stopped inside the epoch: checkpoint the position, no validation
                partial = self._global_sums()
                if dist.main:
                    save_checkpoint(self.model, self.ck_dir / "latest.pt", self.extra(partial))
                say(f"stopped at step {self.step} (max_steps), {self.batch_in_epoch}/{self.spe} batches into epoch "
                    f"{self.epoch + 1}; resume with resume_dir={str(out)!r}")
                break
            self._end_epoch()
            self.net.train()
        return self._finish(stopped)

    def _train_epoch(self) -> bool:
        """The rest of the current epoch (or up to max_steps: then True)."""
        cfg, dist = self.cfg, self.dist
        self.sampler.set_epoch(self.epoch, start_batch=self.batch_in_epoch, max_batches=self.spe)
        t_epoch = time.perf_counter()
        t_log, n_log = time.perf_counter(), 0
        stopped = False
        for img, tac in self.loader:
            step_sums, lr = self.train_step(img, tac)
            n_log += img.shape[0]
            if cfg.log_every and self.step % cfg.log_every == 0:
                dt = time.perf_counter() - t_log
                self.say(f"  epoch {self.epoch + 1} step {self.step} ({self.batch_in_epoch}/{self.spe}) loss "
                         f"{step_sums[0] / step_sums[3]:.4f} lr {lr:.3g} "
                         f"({n_log * dist.world / max(dt, 1e-9):.1f} samples/s)")
                t_log, n_log = time.perf_counter(), 0
            if cfg.max_steps is not None and self.step >= cfg.max_steps:
                stopped = True
                break
        self.epoch_time += time.perf_counter() - t_epoch
        return stopped

    def _end_epoch(self) -> None:
        """Epoch sums over all ranks, validation, metrics row, checkpoints."""
        cfg, dist = self.cfg, self.dist
        total = self._global_sums()
        self.epoch += 1
        train_row = {
            "lr": self.lr(),
            "train_loss": float(total[0] / total[3]), "train_img_loss": float(total[1] / total[3]),
            "train_tac_loss": float(total[2] / total[3]), "train_time_s": round(self.epoch_time, 3),
            "train_samples_per_s": round(float(total[3]) / max(self.epoch_time, 1e-9), 3),
        }
        self.batch_in_epoch = 0
        self.sums.zero_()
        self.epoch_time = 0.0
        row = self.validate(self.epoch, train_row)
        self.metrics.append(row)
        if dist.main:
            _write_metrics(self.out / "metrics.jsonl", self.metrics)
            ex = self.extra()
            path = save_checkpoint(self.model, self.ck_dir / f"epoch={self.epoch}.pt", ex)
            _link_or_copy(path, self.ck_dir / "latest.pt", self.model, ex)
        vl = "n/a" if row["val_loss"] is None else f"{row['val_loss']:.4f}"
        self.say(f"epoch {self.epoch}/{cfg.epochs}: train loss {row['train_loss']:.4f}, val loss {vl}, "
                 f"{row['train_samples_per_s']:.1f} samples/s")

    def _finish(self, stopped: bool) -> PretrainResult:
        """The final model (``encoder.pt``) and the result, on every rank."""
        cfg, out = self.cfg, self.out
        enc = out / "encoder.pt"
        if self.dist.main:
            last_val = next((r["val_loss"] for r in reversed(self.metrics) if r.get("val_loss") is not None), None)
            save_checkpoint(self.model, enc, {"step": self.step, "epoch": self.epoch, "val_loss": last_val,
                                              "train_config": cfg.to_dict()})
            self.say(f"encoder written: {enc}")
        _barrier(self.dist)
        return PretrainResult(str(out), str(enc), self.step, self.epoch, self.metrics,
                              stopped_early=stopped and self.epoch < cfg.epochs)
