"""Per-episode outcomes of the published policies, recorded once and compared later.

A published number (``docs/results/**/eval.json``) is a sum over episodes; a change that moves one episode's
outcome moves it. `policy_outcomes` evaluates one published folder on a few episodes (every env's first episode, the
same number of envs per object and at least MIN_EPISODES per split, fixed reset seed, mean actions, the split
path its published evaluation takes) and
returns each episode's success, length, return and maximum progress; `compare` lists every episode that
differs from a recorded file. ``scripts/record_published_outcomes.py`` writes that file and
``tests/test_published_reproduce.py`` compares against it.
"""

from __future__ import annotations

import glob
import os
import shutil
import tempfile

RECORD_COMMAND = "PYTHONPATH=src OMP_NUM_THREADS=1 python scripts/record_published_outcomes.py"
"""How the recorded outcomes file is written again (after a deliberate change that moves published numbers)."""

SEED = 12345
MIN_EPISODES = 4  # per split: a split of fewer objects gets more envs per object
DIGITS = {"return": 3, "progress_max": 4}  # rounding of the float outcomes in the file


def published_policies(results_root: str) -> list[str]:
    """Every folder under `results_root` that holds a policy (``checkpoints/latest.pt``), as paths relative to
    the parent of `results_root`'s ``docs`` folder when there is one (``docs/results/...``), sorted."""
    root = os.path.abspath(results_root)
    base = os.path.dirname(os.path.dirname(root)) if os.path.basename(os.path.dirname(root)) == "docs" else root
    found = glob.glob(os.path.join(root, "**", "checkpoints", "latest.pt"), recursive=True)
    return sorted(os.path.relpath(os.path.dirname(os.path.dirname(f)), base) for f in found)


def policy_outcomes(folder: str, seed: int = SEED, min_episodes: int = MIN_EPISODES) -> dict:
    """Evaluate a copy of the published `folder` (read only) and return its per-episode outcomes:
    ``{"task", "method", "iteration", "episodes_per_object", "splits": {split: {object: [episode, ...]}}}`` with
    each episode a dict of success, length, return and progress_max (floats rounded by DIGITS). A run trained on
    its own objects is evaluated on those (split "train_objects"), any other on both built-in splits; each object
    gets ceil(`min_episodes` / objects of the smallest split) envs and each env's first episode counts."""
    from ..tasks.registry import get_task_class
    from .evaluate import evaluate
    from .run_config import run_config_from_dir

    cfg = run_config_from_dir(folder)
    if cfg.objects:
        smallest = len(cfg.objects)
    else:
        task = get_task_class(cfg.task)()
        smallest = min(len(task.object_names(sp)) for sp in ("seen", "unseen"))
    episodes = -(-min_episodes // smallest)
    with tempfile.TemporaryDirectory(prefix="vtdex_reproduce_") as tmp:
        copy = os.path.join(tmp, os.path.basename(os.path.normpath(folder)))
        shutil.copytree(folder, copy, ignore=shutil.ignore_patterns("eval*.json", "history.jsonl"))
        res = evaluate(copy, split=None if cfg.objects else "both", episodes=episodes, seed=seed,
                       episode_log=True)
    splits = {}
    for sp, r in res["splits"].items():
        splits[sp] = {name: [_episode(e) for e in log] for name, log in r["episode_log"].items()}
    return {"task": res["task"], "method": res["method"], "iteration": res["iteration"],
            "episodes_per_object": episodes, "splits": splits}


def _episode(e: dict) -> dict:
    return {"success": bool(e["success"]), "length": int(e["length"]),
            "return": round(float(e["return"]), DIGITS["return"]),
            "progress_max": round(float(e["progress_max"]), DIGITS["progress_max"])}


def compare(folder: str, recorded: dict, observed: dict) -> list[str]:
    """Every difference between a folder's recorded and observed outcomes, one line each, naming the folder,
    the split, the object and the episode."""
    lines = []
    for key in ("task", "method", "iteration", "episodes_per_object"):
        if recorded.get(key) != observed.get(key):
            lines.append(f"{folder}: {key} {observed.get(key)!r}, recorded {recorded.get(key)!r}")
    rec_splits, obs_splits = recorded.get("splits", {}), observed.get("splits", {})
    if set(rec_splits) != set(obs_splits):
        lines.append(f"{folder}: splits {sorted(obs_splits)}, recorded {sorted(rec_splits)}")
    for sp in sorted(set(rec_splits) & set(obs_splits)):
        rec, obs = rec_splits[sp], obs_splits[sp]
        if list(rec) != list(obs):
            lines.append(f"{folder} {sp}: objects {list(obs)}, recorded {list(rec)}")
        for name in [n for n in rec if n in obs]:
            if len(rec[name]) != len(obs[name]):
                lines.append(f"{folder} {sp}/{name}: {len(obs[name])} episodes, recorded {len(rec[name])}")
            for k, (r, o) in enumerate(zip(rec[name], obs[name])):
                diff = [f"{f} {o.get(f)!r} (recorded {r.get(f)!r})" for f in ("success", "length", "return",
                                                                             "progress_max") if r.get(f) != o.get(f)]
                if diff:
                    lines.append(f"{folder} {sp}/{name} episode {k}: " + ", ".join(diff))
    return lines
