"""``vtdex data ...``: check, prepare, synthesise and describe visual-tactile datasets.

Only argparse is imported at module level; each command imports what it needs, so building the
``vtdex`` parser stays cheap.
"""

from __future__ import annotations

import argparse
import json
import sys


def _threshold_args(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--threshold-v", type=float, default=0.2, metavar="VOLTS",
                   help="contact threshold in volts (default 0.2, as the original)")
    g.add_argument("--threshold-n", type=float, default=None, metavar="NEWTONS",
                   help="contact threshold in newtons, converted through the glove calibration")


def cmd_check(args) -> int:
    from .layout import check_dataset

    problems = check_dataset(args.dir, decode_images=not args.no_decode, trust_pickles=args.trust_pickles)
    errors = [p for p in problems if p.severity == "error"]
    if args.json:
        print(json.dumps([{"severity": p.severity, "kind": p.kind, "path": p.path, "message": p.message,
                           "vid": p.vid} for p in problems], indent=2))
    else:
        for p in problems:
            print(f"{p.severity.upper():7s} {p.kind}: {p.path}: {p.message}")
        warnings_ = len(problems) - len(errors)
        state = "FAILED" if errors else "OK"
        print(f"{state}: {args.dir}: {len(errors)} error(s), {warnings_} warning(s)")
    return 1 if errors else 0


def cmd_prepare(args) -> int:
    from .layout import DatasetError
    from .preprocess import PackedDataError, prepare

    try:
        summary = prepare(args.src, args.dst, seed=args.seed, val_fraction=args.val_fraction, size=args.size,
                          voltage_threshold=args.threshold_v, force_threshold=args.threshold_n,
                          shard_size=args.shard_size, workers=args.workers, strict=not args.skip_broken,
                          trust_pickles=args.trust_pickles, progress=None if args.quiet else print)
    except (DatasetError, PackedDataError) as err:
        print(f"vtdex data prepare: error: {err}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    if summary["broken"]:
        print(f"left out {len(summary['broken'])} broken trajectory(ies) (--skip-broken); `vtdex data check "
              f"{args.src}` lists every problem")
    print(f"threshold {summary['threshold']:.4g} V")
    for split, s in summary["splits"].items():
        print(f"  {split:5s}: {s['n_trajectories']} trajectories, {s['n_samples']} samples in {s['n_shards']} shard(s) "
              f"({s['written']} written, {s['skipped']} up to date)")
    print(f"written: {args.dst}")
    return 0


def cmd_synth(args) -> int:
    from .synth import synthesize

    res = synthesize(args.dst, args.episodes, tasks=args.tasks or None, frames_per_episode=args.frames,
                     size=args.size, seed=args.seed, noise_v=args.noise_v, render_every=args.render_every,
                     random_fraction=args.random_fraction, progress=None if args.quiet else print)
    if args.json:
        print(json.dumps({k: v for k, v in res.items() if k != "vids"}, indent=2))
        return 0
    print(f"{res['episodes']} episodes, {res['frames']} frames, {100 * res['contact_fraction']:.1f}% with contact "
          f"(any channel >= 0.2 V)")
    for name, t in res["per_task"].items():
        print(f"  {name}: {t['episodes']} episodes, {t['frames']} frames, {100 * t['contact_fraction']:.1f}% contact")
    print(f"written: {res['root']}")
    return 0


def cmd_stats(args) -> int:
    from .analysis import dataset_stats

    res = dataset_stats(args.dir, args.out, threshold=args.threshold_v, force_threshold=args.threshold_n)
    if args.json:
        print(json.dumps({k: v for k, v in res.items() if k != "frames_per_trajectory"}, indent=2, default=str))
        return 0
    print(f"{'class':20s} {'traj':>6s} {'objects':>8s} {'frames':>8s} {'on':>8s} {'off':>8s}")
    for c in res["classes"]:
        objs = res["objects_per_class"]
        n_obj = "-" if objs is None or objs.get(c) is None else str(objs[c])
        print(f"{c:20s} {res['trajectories_per_class'][c]:6d} {n_obj:>8s} {res['frames_per_class'][c]:8d} "
              f"{res['frames_on_per_class'][c]:8d} {res['frames_off_per_class'][c]:8d}")
    for name, path in res["figures"].items():
        print(f"written: {path}")
    return 0


def cmd_tsne(args) -> int:
    from .analysis import tsne_figure

    res = tsne_figure(args.dir, args.out, seed=args.seed, threshold=args.threshold_v, force_threshold=args.threshold_n)
    print(f"{len(res['vids'])} trajectories (perplexity {res['perplexity']:.3g}); "
          f"{len(res['skipped'])} without contact left out")
    print(f"written: {res['figure']}")
    return 0


def register(subparsers) -> None:
    """Add ``vtdex data {check, prepare, synth, stats, tsne}`` to the ``vtdex`` sub-parsers."""
    data = subparsers.add_parser("data", help="check, prepare, synthesise and describe pretraining datasets")
    sub = data.add_subparsers(dest="data_command", required=True)

    p = sub.add_parser("check", help="list every problem of a dataset in the released layout (exit 1 on errors)")
    p.add_argument("dir")
    p.add_argument("--no-decode", action="store_true", help="do not decode every frame (faster)")
    p.add_argument("--trust-pickles", action="store_true", help="allow arbitrary objects in tactile pickles")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_check)

    p = sub.add_parser("prepare", help="split, crop, binarise and pack a released-layout dataset for pretraining")
    p.add_argument("src")
    p.add_argument("dst")
    p.add_argument("--seed", type=int, default=0, help="split seed (default 0)")
    _threshold_args(p)
    p.add_argument("--val-fraction", type=float, default=0.2)
    p.add_argument("--size", type=int, default=240, help="square crop size in pixels (default 240)")
    p.add_argument("--shard-size", type=int, default=512)
    p.add_argument("--workers", type=int, default=0, help="frame-decoding processes (0 = in this process)")
    p.add_argument("--skip-broken", action="store_true",
                   help="leave out broken trajectories (also those with a sample frame that does not decode) "
                        "instead of failing")
    p.add_argument("--trust-pickles", action="store_true")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_prepare)

    p = sub.add_parser("synth", help="write simulated demonstrations in the released layout")
    p.add_argument("dst")
    p.add_argument("--episodes", type=int, required=True)
    p.add_argument("--tasks", nargs="+", default=None, help="task names (default: every available task)")
    p.add_argument("--frames", type=int, default=60, help="frames per episode (default 60)")
    p.add_argument("--size", type=int, default=240, help="frame size in pixels (default 240)")
    p.add_argument("--render-every", type=int, default=3, help="policy steps (60 Hz) per frame (default 3)")
    p.add_argument("--random-fraction", type=float, default=0.3, help="share of random-action segments")
    p.add_argument("--noise-v", type=float, default=0.01, help="Gaussian sensor noise in volts (default 0.01)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_synth)

    p = sub.add_parser("stats", help="per-task counts and figures of a released-layout dataset")
    p.add_argument("dir")
    p.add_argument("--out", required=True, metavar="FIG_DIR")
    _threshold_args(p)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_stats)

    p = sub.add_parser("tsne", help="t-SNE of per-trajectory tactile contact frequencies")
    p.add_argument("dir")
    p.add_argument("--out", required=True, metavar="FILE.png")
    p.add_argument("--seed", type=int, default=0)
    _threshold_args(p)
    p.set_defaults(func=cmd_tsne)
