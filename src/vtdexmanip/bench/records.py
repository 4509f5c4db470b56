"""What a benchmark run records about itself: code version, config hash, its result file.

``config_hash`` is computed from a run's ``config.json`` (so it exists for every run folder, old ones
too): the training options that change results (task, method, preset and its PPO numbers, envs,
iterations, tactile model, camera, objects, weights, the task's scene numbers and the physics step),
not where the run lives or how many threads it used. Two runs with equal hashes and versions may be
averaged in one table cell; the report never averages others.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess

BENCH_FILE = "bench.json"
"""A run's benchmark record, written atomically by `vtdex bench` once the run is trained and evaluated."""
ATTEMPTS_FILE = "bench_attempts.jsonl"
"""One line per attempt (Ray worker, node, process id, iteration it started from)."""
LOG_FILE = "bench.log"

RUN_FIELDS_IGNORED = {"out", "nthread", "torch_threads", "max_minutes", "checkpoint_minutes", "render_workers",
                      "seed", "object_files"}
"""RunConfig fields that do not change what a run learns (seed: seeds are what a cell averages over;
object_files: absolute paths differ between machines, the objects' names stay in the hash)."""


def package_version() -> str:
    from .. import __version__

    return __version__


def git_commit() -> str | None:
    """The commit of the source tree the package is imported from, when it is a git checkout."""
    here = os.path.dirname(os.path.abspath(__file__))
    try:
        out = subprocess.run(["git", "-C", here, "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def hashed_config(config: dict) -> dict:
    """The part of a run's config.json that its results depend on."""
    run = {k: v for k, v in config.get("run", {}).items() if k not in RUN_FIELDS_IGNORED}
    if run.get("objects"):
        run["objects"] = [os.path.basename(str(o)) for o in run["objects"]]
    preset = {k: v for k, v in config.get("preset", {}).items() if k != "save_interval"}
    return {"run": run, "preset": preset, "task_config": config.get("task_config", {}),
            "env": config.get("env", {})}


def config_hash(config: dict) -> str:
    blob = json.dumps(hashed_config(config), sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def read_json(path: str) -> dict | None:
    try:
        with open(path) as fh:
            return json.load(fh)
    except (OSError, ValueError):
        return None


def history_last_iteration(run_dir: str) -> int:
    """The last complete iteration in a run's history.jsonl (0 when none)."""
    last = 0
    try:
        with open(os.path.join(run_dir, "history.jsonl")) as fh:
            for line in fh:
                try:
                    last = int(json.loads(line)["iteration"])
                except (ValueError, KeyError):
                    continue
    except OSError:
        pass
    return last
