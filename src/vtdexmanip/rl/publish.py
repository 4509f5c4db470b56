"""Publish a training run as a small, self-contained folder: what `vtdex eval` (and, with ``resumable``,
`vtdex train --resume`) needs, nothing else. Used for the reference runs and the calibration cards'
feasibility controllers, which live in the repository so that anyone can re-evaluate them.

    vtdex publish RUN_DIR --out docs/results/feasibility/faucet [--resumable] [--checkpoint PATH]

The folder holds ``config.json``, ``history.jsonl`` (up to the published checkpoint's iteration, floats to 6 digits), the run's evaluation JSONs and
``checkpoints/latest.pt``: the actor alone by default (under 1 MB; evaluates, cannot resume), or the
full checkpoint with ``resumable`` (optimizer and simulation state: the run continues exactly where it
stopped). ``published.json`` records the source, the iteration and a SHA-256 of what is published (config,
history, checkpoint); the evaluation JSONs are listed by name only. `vtdex eval` of a published folder never
replaces them: it writes its result beside them (`rl.evaluate.recorded_evaluation`).
"""

from __future__ import annotations

import fnmatch
import glob
import json
import os
import shutil
import tempfile

from ..atomic import atomic_write_json
from ..hashing import sha256_file
from .checkpointing import load_checkpoint, policy_only_checkpoint
from .train_log import history_rows_until

_EXTRA = ("eval*.json",)


def _copy_history_until(src: str, dst: str, iteration: int) -> None:
    """The run's history up to the published checkpoint's `iteration` (an earlier ``--checkpoint`` than the
    run's last gets no rows of the iterations after it), its floats kept to 6 significant digits: a
    7000-iteration history is 5.2 MB at full precision, 4 MB so."""
    rows = history_rows_until(src, iteration)
    with open(dst, "w") as fh:
        fh.writelines(json.dumps({k: float(f"{v:.6g}") if isinstance(v, float) else v for k, v in row.items()})
                      + "\n" for row in rows)


def publish_run(run_dir: str, out_dir: str, checkpoint: str | None = None, resumable: bool = False,
                overwrite: bool = False) -> dict:
    """Copy the run in `run_dir` to `out_dir` (see the module docstring); returns the manifest.

    The folder is built next to `out_dir` and moved into place at the end, so an interrupted publish
    leaves no half-written folder. An existing `out_dir` is replaced only with ``overwrite``.
    """
    run_dir = os.path.abspath(run_dir)
    out_dir = os.path.abspath(out_dir)
    config = os.path.join(run_dir, "config.json")
    if not os.path.isfile(config):
        raise FileNotFoundError(f"{run_dir} is not a run folder (no config.json); give a `vtdex train --out` folder")
    if out_dir == run_dir or out_dir.startswith(run_dir + os.sep):
        raise ValueError(f"--out {out_dir} is inside the run {run_dir}; publish to a folder outside it")
    if os.path.exists(out_dir) and os.listdir(out_dir) and not overwrite:
        raise ValueError(f"{out_dir} exists and is not empty; give --overwrite to replace it")
    src = checkpoint or os.path.join(run_dir, "checkpoints", "latest.pt")
    state = load_checkpoint(src)  # refuses missing, truncated or foreign files with a clear message
    if resumable and state.get("policy_only"):
        raise ValueError(f"{src} is a policy-only checkpoint; a resumable publish needs the run's full checkpoint")
    parent = os.path.dirname(out_dir)
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=f".{os.path.basename(out_dir)}.tmp-", dir=parent)
    try:
        shutil.copy2(config, os.path.join(tmp, "config.json"))
        history = os.path.join(run_dir, "history.jsonl")
        if os.path.isfile(history):
            _copy_history_until(history, os.path.join(tmp, "history.jsonl"), int(state.get("iteration", 0)))
        for pattern in _EXTRA:
            for f in sorted(glob.glob(os.path.join(run_dir, pattern))):
                shutil.copy2(f, os.path.join(tmp, os.path.basename(f)))
        dst = os.path.join(tmp, "checkpoints", "latest.pt")
        if resumable:
            os.makedirs(os.path.dirname(dst))
            shutil.copy2(src, dst)
        else:
            policy_only_checkpoint(src, dst)
        files, evaluations = {}, []
        for root, _, names in os.walk(tmp):
            for name in sorted(names):
                p = os.path.join(root, name)
                rel = os.path.relpath(p, tmp)
                if any(fnmatch.fnmatch(rel, pattern) for pattern in _EXTRA):
                    evaluations.append(rel)
                else:
                    files[rel] = {"sha256": sha256_file(p), "bytes": os.path.getsize(p)}
        manifest = {"source": run_dir, "checkpoint": os.path.abspath(src), "iteration": int(state.get("iteration", 0)),
                    "task": state.get("task"), "method": state.get("method"), "resumable": bool(resumable),
                    "files": files, "evaluations": sorted(evaluations)}
        atomic_write_json(os.path.join(tmp, "published.json"), manifest)
        if os.path.exists(out_dir):
            old = out_dir + f".old-{os.getpid()}"
            os.replace(out_dir, old)
            os.replace(tmp, out_dir)
            shutil.rmtree(old)
        else:
            os.replace(tmp, out_dir)
    finally:
        if os.path.exists(tmp):
            shutil.rmtree(tmp)
    return manifest


__all__ = ["publish_run"]
