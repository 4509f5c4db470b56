"""The `bench` and `report` subcommands (registered by `vtdexmanip.cli`)."""

from __future__ import annotations

import argparse


def cmd_bench(args) -> int:
    from .grid import load_grid
    from .runner import dry_run, run_grid

    if args.max_concurrent is not None and args.max_concurrent < 1:
        raise ValueError(f"--max-concurrent must be >= 1, got {args.max_concurrent}")
    if args.address and args.num_cpus is not None:
        raise ValueError("--num-cpus sizes the local Ray; a cluster given with --address has its own CPUs "
                         "(set them with `ray start --num-cpus`)")
    grid = load_grid(args.grid, out=args.out, train={"backend": args.backend, "device": args.device})
    if args.dry_run:
        dry_run(grid, args.max_concurrent, args.num_cpus)
        return 0
    summary = run_grid(grid, address=args.address, max_concurrent=args.max_concurrent, num_cpus=args.num_cpus)
    print(f"grid {grid.name}: {len(summary['done'])} run(s) finished now, {len(summary['skipped'])} skipped "
          f"(finished before), {len(summary['incomplete'])} stopped by their time budget, "
          f"{len(summary['failed'])} failed" + (f": {', '.join(summary['failed'])}" if summary["failed"] else ""))
    print(f"runs in {grid.out}; tables: vtdex report {grid.out} --out DIR")
    return 1 if summary["failed"] else 0


def cmd_report(args) -> int:
    from .report import write_report

    for path in write_report(args.runs_dir, args.out):
        print(f"written: {path}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="run a task x method x seed grid (grids/*.yaml) on Ray")
    p.add_argument("grid", metavar="GRID.yaml")
    p.add_argument("--address", default=None,
                   help="an existing Ray cluster (HOST:PORT of `ray start --head`); default: a local Ray")
    p.add_argument("--num-cpus", type=int, default=None, help="CPUs of the local Ray (default: all cores)")
    p.add_argument("--max-concurrent", type=int, default=None, help="at most this many runs at a time")
    p.add_argument("--out", default=None, help="root of the run folders (default: the grid's out)")
    p.add_argument("--dry-run", action="store_true", help="list the runs and their estimated cost; run nothing")
    p.add_argument("--backend", choices=["cpu", "warp"], default=None,
                   help="physics of every run (default: the grid's train.backend, else cpu); part of a run's identity")
    p.add_argument("--device", default=None,
                   help="Warp device of --backend warp (cpu, cuda:0); not part of a run's identity")
    p.set_defaults(func=cmd_bench)
    p = sub.add_parser("report", help="Tables 2-7 (Markdown + CSV) and Figure 3 (PNG) from run folders")
    p.add_argument("runs_dir", metavar="RUNS_DIR", nargs="+", help="folders searched for run folders")
    p.add_argument("--out", required=True, help="folder for tables.md, table*.csv, cells.csv, figure3.png")
    p.set_defaults(func=cmd_report)
