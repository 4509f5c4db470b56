"""``vtdex pretrain``: train a VT / V / T masked autoencoder on a prepared (packed) folder.

Nothing heavy is imported at module level (torch is imported when the command runs).
"""

from __future__ import annotations

import os
import sys


def cmd_pretrain(args) -> int:
    from ..data.preprocess import PackedDataError

    try:
        return _run(args)
    except PackedDataError as err:
        print(f"vtdex pretrain: error: {err}", file=sys.stderr)
        return 2


def _run(args) -> int:
    from .train import TINY_OVERRIDES, pretrain

    if args.resume is None and (args.model is None or args.data is None):
        raise ValueError("--model and --data are required (unless --resume DIR is given)")
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    overrides = None
    if args.tiny:
        overrides = dict(TINY_OVERRIDES)
        if (args.model or "vt") in ("vt", "t"):
            overrides["tactile_embed_dim"] = 64
    kw = dict(num_workers=args.num_workers, max_steps=args.max_steps, steps_per_epoch=args.steps_per_epoch,
              device=args.device, log_every=args.log_every)
    if args.resume is None:
        out = args.out or os.path.join("runs", "pretrain", args.model)
        res = pretrain(args.model, args.data, out, args.epochs if args.epochs is not None else 400,
                       batch_size=args.batch_size or 64, base_lr=args.lr if args.lr is not None else 1.5e-4,
                       warmup_epochs=args.warmup_epochs, weight_decay=args.weight_decay if args.weight_decay is not None else 0.05,
                       seed=args.seed if args.seed is not None else 21, img_size=args.img_size or 224,
                       model_overrides=overrides, micro_batch_size=args.micro_batch_size, **kw)
    else:
        given = {k: v for k, v in dict(batch_size=args.batch_size, base_lr=args.lr, warmup_epochs=args.warmup_epochs,
                                       weight_decay=args.weight_decay, seed=args.seed, img_size=args.img_size,
                                       micro_batch_size=args.micro_batch_size, model_overrides=overrides).items()
                 if v is not None}
        res = pretrain(args.model, args.data, args.out, args.epochs, resume_dir=args.resume, **given, **kw)
    start, end = res.val_loss_start, res.val_loss_end
    fmt = lambda v: "n/a" if v is None else f"{v:.4f}"  # noqa: E731
    print(f"steps {res.step}, epochs {res.epoch}; val loss {fmt(start)} (epoch 0) -> {fmt(end)}")
    print(f"encoder: {res.encoder_path}")
    return 0


def register(subparsers) -> None:
    """Add ``vtdex pretrain`` to the ``vtdex`` sub-parsers."""
    p = subparsers.add_parser("pretrain", help="pretrain a VT / V / T masked autoencoder (torchrun-aware)")
    p.add_argument("--model", choices=["vt", "v", "t"], default=None, help="VT-JointPretrain, V-Pretrain, T-Pretrain")
    p.add_argument("--data", default=None, help="packed folder written by `vtdex data prepare`")
    p.add_argument("--epochs", type=int, default=None, help="total epochs, also when resuming (default 400)")
    p.add_argument("--batch-size", type=int, default=None, help="global batch (default 64)")
    p.add_argument("--micro-batch-size", type=int, default=None, help="per-process micro-batch (gradient accumulation)")
    p.add_argument("--lr", type=float, default=None, help="base lr, scaled by batch/256 (default 1.5e-4)")
    p.add_argument("--warmup-epochs", type=float, default=None, help="default epochs/20")
    p.add_argument("--weight-decay", type=float, default=None, help="default 0.05")
    p.add_argument("--seed", type=int, default=None, help="default 21")
    p.add_argument("--out", default=None, help="run folder (default runs/pretrain/<model>)")
    p.add_argument("--resume", default=None, metavar="DIR", help="continue the run in DIR from checkpoints/latest.pt")
    p.add_argument("--img-size", type=int, default=None, help="image size fed to the model (default 224)")
    p.add_argument("--tiny", action="store_true", help="a tiny model (2x64 encoder, 1x32 decoder) for smoke tests")
    p.add_argument("--max-steps", type=int, default=None, help="stop after this many optimiser steps (resumable)")
    p.add_argument("--steps-per-epoch", type=int, default=None, help="cap the batches of every epoch")
    p.add_argument("--num-workers", type=int, default=0, help="DataLoader workers")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = torch's default)")
    p.add_argument("--device", default=None, help="cpu, cuda, cuda:1 ... (default: cuda:LOCAL_RANK if available)")
    p.add_argument("--log-every", type=int, default=10, help="print every N steps (0 = per epoch only)")
    p.set_defaults(func=cmd_pretrain)
