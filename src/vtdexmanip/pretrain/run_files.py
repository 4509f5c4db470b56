"""Files of a pretraining run folder: metrics rows, the original-style model config, RNG state, and the
final encoder (see `train.py` for the layout)."""

from __future__ import annotations

import json
import os
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..atomic import atomic_write_text
from ..models.vt_mae import config_to_dict, save_checkpoint

TRAIN_FORMAT = "vtdexmanip.pretrain/v1"


# =====================================================================================
# Files
# =====================================================================================


def _atomic_write_text(path: Path, text: str) -> None:
    atomic_write_text(path, text)


def _write_metrics(path: Path, rows: list[dict[str, Any]]) -> None:
    _atomic_write_text(path, "".join(json.dumps(r) + "\n" for r in rows))


def _read_metrics(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]


def original_style_config(model: torch.nn.Module, cfg: PretrainConfig) -> dict[str, Any]:
    """``model_config.json``: the original's four sections (readable by
    ``vt_mae.config_from_original_json``) plus our exact model and training configs."""
    c = model.config
    kind = model.kind
    out: dict[str, Any] = {
        "encoder_decoder_cfg": {
            "encoder_depth": c.encoder_depth, "encoder_embed_dim": c.encoder_dim, "encoder_n_heads": c.encoder_heads,
            "decoder_depth": c.decoder_depth, "decoder_embed_dim": c.decoder_dim, "decoder_n_heads": c.decoder_heads,
        },
        "train_cfg": {
            "optimizer": "adamw", "schedule": "linear-warmup+cosine-decay", "base_lr": cfg.base_lr,
            "min_lr": cfg.min_lr, "effective_bsz": cfg.batch_size, "betas": list(cfg.betas),
            "weight_decay": cfg.weight_decay, "mlp_ratio": c.mlp_ratio, "norm_pixel_loss": True, "use_cls_token": True,
            "warmup_epochs": cfg.resolved_warmup(),
        },
        "input_cfg": {},
        "dataset_cfg": {"max_epochs": cfg.epochs},
    }
    inp, ds = out["input_cfg"], out["dataset_cfg"]
    if kind in ("vt", "v"):
        inp.update(patch_size=c.patch_size, mask_ratio=c.mask_ratio)
        ds.update(resolution=c.img_size, in_channels=c.in_chans)
    if kind in ("vt", "t"):
        inp.update(tactile_dim=c.n_tactile, tactile_en_dim=c.tactile_embed_dim, tactile_type="binary",
                   tactile_emb_type="separate", tactile_mask_ratio=c.tactile_mask_ratio)
        ds.update(tactile_dim=c.n_tactile)
    if kind == "vt":
        inp.update(tactile_set_to_ZERO=False, img_weight=c.img_weight, tac_weight=c.tac_weight)
    out["vtdexmanip"] = {"format": TRAIN_FORMAT, "model": config_to_dict(model), "train": cfg.to_dict()}
    return out


def _rng_state() -> dict[str, Any]:
    np_state = np.random.get_state()
    state = {
        "python": random.getstate(),
        "numpy": {"bit_generator": str(np_state[0]), "key": torch.from_numpy(np.asarray(np_state[1], dtype=np.int64)),
                  "pos": int(np_state[2]), "has_gauss": int(np_state[3]), "cached_gaussian": float(np_state[4])},
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = [s.cpu() for s in torch.cuda.get_rng_state_all()]
    return state


def _set_rng_state(state: dict[str, Any]) -> None:
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    n = state["numpy"]
    np.random.set_state((n["bit_generator"], n["key"].numpy().astype(np.uint32), n["pos"], n["has_gauss"],
                         n["cached_gaussian"]))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available() and len(state["cuda"]) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all(state["cuda"])


def _link_or_copy(src: Path, dst: Path, model, extra) -> None:
    """Make ``dst`` the same checkpoint as ``src`` atomically (hard link, else a second write)."""
    tmp = dst.with_name(f".{dst.name}.lnk-{os.getpid()}")
    try:
        if tmp.exists():
            tmp.unlink()
        os.link(src, tmp)
        os.replace(tmp, dst)
    except OSError:
        if tmp.exists():
            tmp.unlink()
        save_checkpoint(model, dst, extra)
