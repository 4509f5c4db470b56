"""Re-record published evaluations (``docs/results/**/eval*.json``) on the code and machine at hand.

Each file is evaluated again with the settings it records (episodes per object, reset seed, mean or sampled
actions, its split or its objects) and the number of envs given here (`--num-envs`, default 50: the published
folders' READMEs; 0 for `vtdex eval`'s default, which the feasibility controllers' evaluations use). The evaluation runs on a copy of the folder in a temporary directory, under the same
relative path, so the published folder is read only; its file is then replaced atomically by the new one.
Every re-recorded file gets an entry in the record (default ``docs/results/rerecorded.json``): the command, the
old and new success per split, the code's commit and the numeric platform. The record is rewritten after each
file, so an interrupted pass keeps what it did; `--skip-done` continues it.

    python scripts/rerecord_published.py docs/results/reference [--dry-run] [--skip-done]
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "src"))

from vtdexmanip.atomic import atomic_write_json  # noqa: E402

BUILT_IN_SPLITS = {"seen", "unseen"}


def eval_files(paths: list[str]) -> list[str]:
    """The evaluation files under `paths` (files or folders), relative to the repository root, sorted."""
    found = []
    for p in paths:
        full = os.path.join(ROOT, p)
        if os.path.isfile(full):
            found.append(os.path.relpath(full, ROOT))
        else:
            found += [os.path.relpath(f, ROOT) for f in glob.glob(os.path.join(full, "**", "eval*.json"),
                                                                  recursive=True)]
    return sorted(set(found))


def eval_args(rec: dict, num_envs: int) -> list[str]:
    """The `vtdex eval` options that repeat the evaluation recorded in `rec`."""
    splits = set(rec["splits"])
    args = ["--episodes", str(rec["episodes_per_object"])] + (["--num-envs", str(num_envs)] if num_envs else []) \
        + ["--seed", str(rec["seed"])]
    if splits <= BUILT_IN_SPLITS:
        args += ["--split", "both" if splits == BUILT_IN_SPLITS else splits.pop()]
    elif splits == {"objects"}:
        (res,) = rec["splits"].values()
        for spec in res.get("specs") or list(res["objects"]):
            args += ["--object", str(spec)]
    elif splits != {"train_objects"}:
        raise ValueError(f"unknown splits {sorted(splits)}")
    args.append("--stochastic" if rec.get("actions") == "sampled" else "--mean-only")
    return args


def rates(rec: dict) -> dict:
    return {sp: res["success_rate"] for sp, res in rec["splits"].items()}


def outcome_change(old: dict, new: dict) -> str:
    """"identical" where every object has the same episodes, success rate and mean maximum progress to the last
    bit, "same successes" where only a mean progress differs, else "moved"."""
    def objects(rec, *keys):
        return {sp: {n: [o[k] for k in keys] for n, o in r["objects"].items()} for sp, r in rec["splits"].items()}

    if objects(old, "episodes", "success_rate", "mean_progress_max") == \
            objects(new, "episodes", "success_rate", "mean_progress_max"):
        return "identical"
    return "same successes" if objects(old, "episodes", "success_rate") == objects(new, "episodes", "success_rate") \
        else "moved"


def commit() -> str:
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain", "--", "src"], cwd=ROOT, capture_output=True,
                           text=True).stdout.strip()
    return head + ("+dirty-src" if dirty else "")


def rerecord(rel: str, num_envs: int, python: str) -> dict:
    """Evaluate the copy of `rel`'s folder and replace `rel` with the new file; returns the record entry."""
    old = json.load(open(os.path.join(ROOT, rel)))
    run_rel = os.path.dirname(rel)
    args = eval_args(old, num_envs)
    with tempfile.TemporaryDirectory(prefix="rerecord_") as tmp:
        # without its evaluation files: the copy's new file is then the evaluation itself, not one written beside
        shutil.copytree(os.path.join(ROOT, run_rel), os.path.join(tmp, run_rel),
                        ignore=shutil.ignore_patterns("eval*.json"))
        env = {**os.environ, "PYTHONPATH": os.path.join(ROOT, "src"), "OMP_NUM_THREADS": "1"}
        cmd = [python, "-m", "vtdexmanip.cli", "eval", run_rel] + args
        t0 = time.time()
        out = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True)
        if out.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd[2:])} failed:\n{out.stdout[-2000:]}\n{out.stderr[-2000:]}")
        written = re.findall(r"^written: (.+)$", out.stdout, flags=re.M)
        if not written:
            raise RuntimeError(f"{' '.join(cmd[2:])} did not say where it wrote:\n{out.stdout[-2000:]}")
        new_path = os.path.join(tmp, written[-1].strip())
        new = json.load(open(new_path))
        if os.path.basename(new_path) != os.path.basename(rel):
            raise RuntimeError(f"{rel}: the evaluation wrote {os.path.basename(new_path)}, another file")
        atomic_write_json(os.path.join(ROOT, rel), new)
    return {"file": rel, "command": "vtdex eval " + " ".join([run_rel] + args), "old": rates(old),
            "new": rates(new), "outcomes": outcome_change(old, new), "commit": commit(),
            "platform": new.get("platform"),
            "wall_s": round(time.time() - t0, 1)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("paths", nargs="+", help="eval*.json files or folders holding them, relative to the repository")
    ap.add_argument("--num-envs", type=int, default=50,
                    help="envs per split (0: `vtdex eval`'s default, as `vtdex calibrate` evaluates controllers)")
    ap.add_argument("--record", default="docs/results/rerecorded.json")
    ap.add_argument("--skip-done", action="store_true", help="skip files the record already holds")
    ap.add_argument("--dry-run", action="store_true", help="print the commands only")
    args = ap.parse_args(argv)
    record_path = os.path.join(ROOT, args.record)
    record = json.load(open(record_path)) if os.path.exists(record_path) else {}
    record = {"about": "published evaluations re-recorded by scripts/rerecord_published.py: each file's command, "
                       "success per split before and after, whether its outcomes moved, the code and the platform",
              "evaluations": record.get("evaluations", [])}
    done = {e["file"] for e in record["evaluations"]}
    for rel in eval_files(args.paths):
        if args.skip_done and rel in done:
            continue
        if args.dry_run:
            print("vtdex eval " + " ".join([os.path.dirname(rel)] + eval_args(json.load(open(rel)), args.num_envs)))
            continue
        entry = rerecord(rel, args.num_envs, sys.executable)
        record["evaluations"] = [e for e in record["evaluations"] if e["file"] != rel] + [entry]
        record["evaluations"].sort(key=lambda e: e["file"])
        atomic_write_json(record_path, record)
        print(f"{rel}: {entry['old']} -> {entry['new']} ({entry['wall_s']} s)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
