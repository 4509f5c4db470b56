"""Record the per-episode outcomes of every published policy into tests/data/published_outcomes.json.

`tests/test_published_reproduce.py` evaluates the published folders (every folder under docs/results with a
``checkpoints/latest.pt``) on a few episodes and compares each episode's success, length, return and maximum
progress with this file. Run it again only after a deliberate change that moves published numbers, together
with re-recording those numbers (``scripts/rerecord_published.py``):

    PYTHONPATH=src OMP_NUM_THREADS=1 python scripts/record_published_outcomes.py [FOLDER ...]

With folders, only their entries are rewritten; the others are kept. The file is written atomically.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "src"))

from vtdexmanip.atomic import atomic_write_json  # noqa: E402
from vtdexmanip.rl.evaluate import numeric_platform  # noqa: E402
from vtdexmanip.rl.reproduce import MIN_EPISODES, RECORD_COMMAND, SEED, policy_outcomes, published_policies  # noqa: E402

OUT = os.path.join(ROOT, "tests", "data", "published_outcomes.json")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="*", help="published folders to record (default: all)")
    ap.add_argument("--out", default=OUT)
    args = ap.parse_args(argv)
    os.chdir(ROOT)
    every = published_policies(os.path.join(ROOT, "docs", "results"))
    folders = [os.path.normpath(f) for f in args.folders] or every
    unknown = [f for f in folders if f not in every]
    if unknown:
        raise SystemExit(f"not published policies (no checkpoints/latest.pt under docs/results): {', '.join(unknown)}")
    old = json.load(open(args.out)) if os.path.exists(args.out) and args.folders else {"policies": {}}
    policies = {k: v for k, v in old["policies"].items() if k in every}
    for f in folders:
        t0 = time.time()
        policies[f] = policy_outcomes(f)
        n = sum(len(eps) for sp in policies[f]["splits"].values() for eps in sp.values())
        print(f"{f}: {n} episodes, {time.time() - t0:.1f} s", flush=True)
    record = {"command": RECORD_COMMAND, "seed": SEED, "min_episodes_per_split": MIN_EPISODES,
              "counted": "every env's first episode", "actions": "mean", "platform": numeric_platform(),
              "policies": {k: policies[k] for k in sorted(policies)}}
    atomic_write_json(args.out, record)
    print(f"written: {os.path.relpath(args.out, ROOT)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
