"""Throughput of the frozen vision backbones (random weights; speed does not depend on them).

For each backbone, device and precision: the median wall time of ``backbone(uint8 batch)`` over a
few repeats after warm-up, i.e. preprocessing (float conversion, normalisation) plus the encoder,
reported as images/s and ms per image. Devices: the CPU, plus CUDA when a GPU is present. Precisions:
fp32 and bf16 autocast. Input images are ``N×224×224×3`` uint8 already on the device.

    python benchmarks/encoder_throughput.py [--json] [--batch 64] [--repeats 3] [--size 224]
        [--backbones resnet18 clip ...] [--devices cpu cuda] [--dtypes fp32 bf16] [--threads N]

On a small shared CPU, lower ``--batch`` (the per-image cost is what to compare).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
import warnings
from pathlib import Path

import torch

try:
    import vtdexmanip  # noqa: F401
except ImportError:  # running from a checkout without an installed package
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from vtdexmanip.models.vision import BACKBONES, build_backbone


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_backbone(bb, images: torch.Tensor, dtype: str, warmup: int, repeats: int) -> list[float]:
    device = images.device
    autocast = torch.autocast(device.type, dtype=torch.bfloat16, enabled=(dtype == "bf16"))
    times = []
    with torch.no_grad(), autocast:
        for i in range(warmup + repeats):
            _sync(device)
            t0 = time.perf_counter()
            bb(images)
            _sync(device)
            if i >= warmup:
                times.append(time.perf_counter() - t0)
    return times


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON document instead of a table")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--size", type=int, default=224)
    ap.add_argument("--backbones", nargs="+", default=list(BACKBONES), choices=list(BACKBONES))
    ap.add_argument("--devices", nargs="+", default=None, help="default: cpu, and cuda when available")
    ap.add_argument("--dtypes", nargs="+", default=["fp32", "bf16"], choices=["fp32", "bf16"])
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    args = ap.parse_args(argv)

    if args.threads:
        torch.set_num_threads(args.threads)
    devices = args.devices or (["cpu"] + (["cuda"] if torch.cuda.is_available() else []))
    warnings.filterwarnings("ignore")
    rows = []
    for dev_name in devices:
        device = torch.device(dev_name)
        gen = torch.Generator().manual_seed(0)
        images = torch.randint(0, 256, (args.batch, args.size, args.size, 3), dtype=torch.uint8, generator=gen)
        images = images.to(device)
        for name in args.backbones:
            bb = build_backbone(name, input_size=args.size).to(device)
            for dtype in args.dtypes:
                times = time_backbone(bb, images, dtype, args.warmup, args.repeats)
                sec = statistics.median(times)
                rows.append(
                    {
                        "backbone": name,
                        "device": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
                        "dtype": dtype,
                        "batch": args.batch,
                        "size": args.size,
                        "feature_shape": list(bb.feature_shape),
                        "s_per_batch": round(sec, 4),
                        "ms_per_image": round(1000 * sec / args.batch, 3),
                        "images_per_s": round(args.batch / sec, 1),
                        "repeats": len(times),
                    }
                )
                if not args.json:
                    r = rows[-1]
                    print(
                        f"{r['backbone']:9s} {r['device'][:24]:24s} {dtype:5s} batch {args.batch:3d}: "
                        f"{r['images_per_s']:9.1f} img/s  {r['ms_per_image']:8.2f} ms/img",
                        flush=True,
                    )
            del bb
            if device.type == "cuda":
                torch.cuda.empty_cache()
    meta = {
        "torch": torch.__version__,
        "cpu_threads": torch.get_num_threads(),
        "cuda": torch.cuda.is_available(),
        "input": f"uint8 N×{args.size}×{args.size}×3 on the device, preprocessing included",
    }
    if args.json:
        print(json.dumps({"meta": meta, "results": rows}, indent=2))
    else:
        print(f"# torch {meta['torch']}, {meta['cpu_threads']} CPU threads, CUDA: {meta['cuda']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
