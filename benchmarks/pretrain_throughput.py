"""Pretraining throughput on the CPU: model step, data loading, and two-process DDP.

Three figures, each with its reference:

1. samples/s of one VT-MAE training step (forward, backward, AdamW) at 224x224 with the full
   ViT-S encoder (12x384) and 6x192 decoder;
2. samples/s of the ``PackedDataset`` loader (memory-mapped uint8 shards -> 224 resize ->
   ImageNet normalisation, through a DataLoader) against PIL decoding of the same frames, both as
   the source PNGs and as the 240x240 JPEGs the original preprocessing stored;
3. samples/s of a two-process gloo DistributedDataParallel step (one thread each) against one
   process on the same global batch (with all threads, and with one thread).

    python benchmarks/pretrain_throughput.py [--json] [--batch 16] [--steps 3] [--img-size 224]
        [--tiny] [--threads N] [--raw DIR --packed DIR] [--skip-ddp]

Without ``--raw/--packed`` a small dataset (4 trajectories x 48 frames of 320x240) is written to a
temporary folder and prepared there. ``--tiny`` swaps in a 2x64 / 1x32 model for a quick check.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from vtdexmanip.models.vt_mae import adamw_param_groups, build_mae
from vtdexmanip.pretrain.train import TINY_OVERRIDES, spawn_local


def _model(tiny: bool, img_size: int):
    kw = dict(TINY_OVERRIDES, tactile_embed_dim=64) if tiny else {}
    return build_mae("vt", img_size=img_size, **kw)


def _batch(n: int, img_size: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    img = torch.randn(n, 3, img_size, img_size, generator=g)
    tac = (torch.rand(n, 20, generator=g) > 0.7).float()
    return img, tac


def _timed_steps(model, opt, img, tac, steps: int, sync=None) -> float:
    """Seconds per optimiser step (after one untimed warm-up step)."""
    def one():
        opt.zero_grad(set_to_none=True)
        model(img, tac).loss.backward()
        opt.step()

    one()
    if sync:
        sync()
    t0 = time.perf_counter()
    for _ in range(steps):
        one()
    if sync:
        sync()
    return (time.perf_counter() - t0) / steps


def model_step_rate(batch: int, steps: int, img_size: int, tiny: bool, threads: int | None = None) -> float:
    old = torch.get_num_threads()
    if threads:
        torch.set_num_threads(threads)
    try:
        torch.manual_seed(0)
        model = _model(tiny, img_size).train()
        opt = torch.optim.AdamW(adamw_param_groups(model), lr=1e-5, betas=(0.9, 0.95))
        img, tac = _batch(batch, img_size)
        return batch / _timed_steps(model, opt, img, tac, steps)
    finally:
        torch.set_num_threads(old)


# ---------------------------------------------------------------------------------------------
# DDP
# ---------------------------------------------------------------------------------------------


def _ddp_worker(global_batch: int, steps: int, img_size: int, tiny: bool, result_path: str) -> None:
    import torch.distributed as td
    from torch.nn.parallel import DistributedDataParallel as DDP

    td.init_process_group("gloo", init_method="env://")
    rank, world = td.get_rank(), td.get_world_size()
    try:
        torch.manual_seed(0)
        model = DDP(_model(tiny, img_size).train())
        opt = torch.optim.AdamW(adamw_param_groups(model.module), lr=1e-5, betas=(0.9, 0.95))
        img, tac = _batch(global_batch, img_size)
        per = global_batch // world
        sl = slice(rank * per, (rank + 1) * per)
        sec = _timed_steps(model, opt, img[sl], tac[sl], steps, sync=td.barrier)
        if rank == 0:
            Path(result_path).write_text(json.dumps({"sec_per_step": sec, "world": world}))
    finally:
        td.destroy_process_group()


def ddp_rate(global_batch: int, steps: int, img_size: int, tiny: bool, world: int = 2) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "ddp.json")
        spawn_local(world, _ddp_worker, args=(global_batch, steps, img_size, tiny, path), threads=1)
        res = json.loads(Path(path).read_text())
    return global_batch / res["sec_per_step"]


# ---------------------------------------------------------------------------------------------
# Data loading
# ---------------------------------------------------------------------------------------------


def _make_raw(root: Path, n_traj: int = 4, n_frames: int = 48) -> None:
    from vtdexmanip.data.layout import write_raw_trajectory

    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:240, 0:320]
    for t in range(n_traj):
        frames = []
        for i in range(n_frames):
            base = np.stack([(xx + 3 * i) % 256, (yy + 5 * t) % 256, (xx + yy + i) % 256], axis=-1)
            noise = rng.integers(0, 24, size=base.shape)
            frames.append(np.clip(base + noise, 0, 255).astype(np.uint8))
        volts = rng.uniform(0.0, 0.5, size=(n_frames, 4, 5))
        write_raw_trajectory(root, f"{900000 + t}", frames, volts, "bench", 0)


def loader_rates(raw: Path, packed: Path, img_size: int, batch: int = 64) -> dict:
    from PIL import Image
    from torch.utils.data import DataLoader

    from vtdexmanip.data.layout import scan_dataset, scaled_center_crop
    from vtdexmanip.data.preprocess import PackedDataset

    ds = PackedDataset(packed, "train", normalize=True, resize=img_size, return_meta=False)
    n = len(ds)
    loader = DataLoader(ds, batch_size=batch, shuffle=True, num_workers=0, drop_last=False,
                        generator=torch.Generator().manual_seed(0))
    for _ in loader:  # warm the page cache once
        break
    t0 = time.perf_counter()
    seen = sum(img.shape[0] for img, _ in loader)
    packed_rate = seen / (time.perf_counter() - t0)

    ds_raw = PackedDataset(packed, "train")
    t0 = time.perf_counter()
    for i in range(n):
        ds_raw[i]
    memmap_rate = n / (time.perf_counter() - t0)

    # the same frames as source files
    by_vid = {t.vid: t for t in scan_dataset(raw)}
    files = []
    for i in range(n):
        traj = ds.trajectories[int(ds.traj[i])]
        t = by_vid[traj["vid"]]
        files.append(t.frame_paths[t.frame_idx.index(int(ds.frame[i]))])
    t0 = time.perf_counter()
    for p in files:
        with Image.open(p) as im:
            im.convert("RGB").load()
    png_rate = n / (time.perf_counter() - t0)

    jpegs = []
    for p in files:
        buf = io.BytesIO()
        Image.fromarray(scaled_center_crop(p, 240)).save(buf, format="JPEG", quality=95)
        jpegs.append(buf.getvalue())
    t0 = time.perf_counter()
    for data in jpegs:
        with Image.open(io.BytesIO(data)) as im:
            im.convert("RGB").load()
    jpeg_rate = n / (time.perf_counter() - t0)
    return {"samples": n, "packed_loader": packed_rate, "packed_uint8_getitem": memmap_rate,
            "pil_decode_png_source": png_rate, "pil_decode_jpeg240": jpeg_rate}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--batch", type=int, default=16, help="(global) batch of the model and DDP steps")
    ap.add_argument("--steps", type=int, default=3, help="timed steps (after one warm-up step)")
    ap.add_argument("--img-size", type=int, default=224)
    ap.add_argument("--tiny", action="store_true", help="tiny model instead of ViT-S")
    ap.add_argument("--raw", default=None, help="released-layout folder (with --packed)")
    ap.add_argument("--packed", default=None, help="its prepared folder")
    ap.add_argument("--skip-ddp", action="store_true")
    ap.add_argument("--threads", type=int, default=0, help="torch threads of the one-process figures (0 = default)")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    if (args.raw is None) != (args.packed is None):
        ap.error("--raw and --packed go together")

    res: dict = {"img_size": args.img_size, "batch": args.batch, "model": "tiny" if args.tiny else "ViT-S",
                 "threads": torch.get_num_threads(), "cpu_count": os.cpu_count()}
    say = (lambda *a: None) if args.json else print

    res["step_samples_per_s"] = model_step_rate(args.batch, args.steps, args.img_size, args.tiny)
    say(f"VT-MAE train step ({res['model']}, {args.img_size}px, batch {args.batch}, {res['threads']} threads): "
        f"{res['step_samples_per_s']:.2f} samples/s")

    with tempfile.TemporaryDirectory() as tmp:
        if args.raw is None:
            from vtdexmanip.data.preprocess import prepare

            raw, packed = Path(tmp) / "raw", Path(tmp) / "packed"
            _make_raw(raw)
            prepare(raw, packed, val_fraction=0.0)
        else:
            raw, packed = Path(args.raw), Path(args.packed)
        lr = loader_rates(raw, packed, args.img_size)
    res["loader"] = lr
    say(f"PackedDataset loader ({lr['samples']} samples, resize {args.img_size} + normalise): "
        f"{lr['packed_loader']:.0f} samples/s; uint8 __getitem__ alone {lr['packed_uint8_getitem']:.0f} samples/s")
    say(f"PIL decode of the same frames: source PNG {lr['pil_decode_png_source']:.0f} samples/s, "
        f"240px JPEG (original's stored format) {lr['pil_decode_jpeg240']:.0f} samples/s")
    say(f"  ratio loader / PNG decode {lr['packed_loader'] / lr['pil_decode_png_source']:.2f}, "
        f"loader / JPEG decode {lr['packed_loader'] / lr['pil_decode_jpeg240']:.2f}, "
        f"loader / model step {lr['packed_loader'] / res['step_samples_per_s']:.1f}")

    if not args.skip_ddp:
        one_1t = model_step_rate(args.batch, args.steps, args.img_size, args.tiny, threads=1)
        ddp = ddp_rate(args.batch, args.steps, args.img_size, args.tiny)
        res["ddp"] = {"two_process_gloo": ddp, "one_process_all_threads": res["step_samples_per_s"],
                      "one_process_one_thread": one_1t}
        say(f"DDP 2 processes x 1 thread (gloo), global batch {args.batch}: {ddp:.2f} samples/s")
        say(f"  one process, {res['threads']} threads: {res['step_samples_per_s']:.2f} samples/s "
            f"(ratio DDP / one {ddp / res['step_samples_per_s']:.2f}); one process, 1 thread: {one_1t:.2f} "
            f"samples/s (ratio {ddp / one_1t:.2f})")
    if args.json:
        print(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
