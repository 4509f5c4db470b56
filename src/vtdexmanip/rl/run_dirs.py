"""Run folders: claiming one for a new run (an existing run is refused, or moved aside with ``overwrite``),
starting a run in it (torch threads, seeds, its checkpoint folder) and writing its JSON files."""

from __future__ import annotations

import os
import sys
import time
from typing import Any

import numpy as np
import torch

from ..atomic import atomic_write_json as _atomic_write_json
from .env_factory import torch_threads_for
from .run_config import RunConfig


def atomic_write_json(path: str, obj: Any) -> None:
    _atomic_write_json(path, obj, default=_json_default)


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))


def start_run(config: RunConfig) -> tuple[str, str]:
    """Set a run's torch threads and seeds and create its checkpoint folder: (run_dir, checkpoint_dir)."""
    threads = torch_threads_for(config)
    if threads:
        torch.set_num_threads(threads)
    run_dir = config.run_dir()
    ckpt_dir = os.path.join(run_dir, "checkpoints")
    os.makedirs(ckpt_dir, exist_ok=True)
    torch.manual_seed(config.seed)
    np.random.seed(config.seed)
    return run_dir, ckpt_dir


def run_contents(run_dir: str) -> list[str]:
    """What makes ``run_dir`` a run folder that must not be overwritten (empty: it is not one)."""
    found = [name for name in ("config.json", "history.jsonl") if os.path.isfile(os.path.join(run_dir, name))]
    ckpt = os.path.join(run_dir, "checkpoints")
    if os.path.isdir(ckpt) and any(f.endswith(".pt") for f in os.listdir(ckpt)):
        found.append("checkpoints")
    return found


def claim_run_dir(run_dir: str, overwrite: bool) -> str | None:
    """Refuse an existing run folder, or with ``overwrite`` move it to ``<run_dir>.old-<timestamp>``."""
    found = run_contents(run_dir)
    if not found:
        return None
    if not overwrite:
        raise ValueError(f"{run_dir} already holds a run ({', '.join(found)}); continue it with "
                         f"`vtdex train --resume {run_dir}`, start over with --overwrite (the old folder is kept "
                         f"as {run_dir.rstrip(os.sep)}.old-<timestamp>) or choose another --out")
    base = f"{run_dir.rstrip(os.sep)}.old-{time.strftime('%Y%m%d-%H%M%S')}"
    dest, k = base, 1
    while os.path.exists(dest):
        dest, k = f"{base}-{k}", k + 1
    os.rename(run_dir, dest)
    print(f"vtdex train: moved the previous run {run_dir} to {dest}", file=sys.stderr, flush=True)
    return dest
