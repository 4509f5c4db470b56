"""One benchmark run as its own process: ``python -m vtdexmanip.bench.job run RUN_DIR SPEC.json``
trains it with `vtdex train` (``--resume`` when the folder holds the run), then, once it has reached its
iterations, evaluates it (``... job eval RUN_DIR SPEC.json`` does only the evaluation).

The evaluation step evaluates the trained run (`rl.evaluate.evaluate`, deterministic mean actions) under every
evaluation condition of the grid on every split, with ``ceil(episodes / objects)`` episodes per object
so that each split gets at least the grid's episodes per seed, and writes ``RUN_DIR/bench_eval.json``
atomically. (`evaluate` also leaves its usual ``eval*.json`` files; ``bench.json`` is the record.)
"""

from __future__ import annotations

import math
import os
import sys
import time

from ..atomic import atomic_write_json
from ..rl.run_config import PROTOCOL
from .grid import RunSpec
from .records import read_json

EVAL_FILE = "bench_eval.json"
OVERRIDE_KEYS = {"tac_noise": "noise_std", "tac_hysteresis": "hysteresis", "tac_threshold": "threshold",
                 "mask": "mask"}


def evaluate_run(spec: RunSpec) -> dict:
    from ..rl.evaluate import evaluate
    from ..rl.run_config import run_config_from_dir
    from ..tasks.registry import task_table

    counts = {r["task"]: {"seen": len(r["seen"]), "unseen": len(r["unseen"])} for r in task_table()}[spec.task]
    cfg = run_config_from_dir(spec.run_dir)
    out = {"conditions": {}, "episodes_per_split": spec.episodes, "deterministic": True, "sampled": True}
    t0 = time.time()
    for cond in spec.evals:
        overrides = None
        if cond.overrides():
            overrides = cfg.tactile.to_dict()  # RunConfig.tactile is a TactileConfig
            for key, value in cond.overrides().items():
                overrides[OVERRIDE_KEYS[key]] = tuple(value) if key == "tac_hysteresis" else value
        res = {}
        for split in spec.splits:
            per_object = math.ceil(spec.episodes / counts[split])
            r = evaluate(spec.run_dir, split=split, episodes=per_object, num_envs=spec.eval_num_envs,
                         seed=spec.eval_seed, tactile=overrides)
            s = r["splits"][split]
            sampled = evaluate(spec.run_dir, split=split, episodes=per_object, num_envs=spec.eval_num_envs,
                               seed=spec.eval_seed, tactile=overrides, stochastic=True)["splits"][split]
            res[split] = {"success_rate": s["success_rate"], "episodes": s["episodes"],
                          "sampled_success_rate": sampled["success_rate"],
                          "episodes_per_object": per_object, "iteration": r["iteration"],
                          "objects": {k: v["success_rate"] for k, v in s["objects"].items()}}
        out["conditions"][cond.name] = {"overrides": cond.overrides(), "tactile": overrides, "splits": res}
    out["seconds"] = time.time() - t0
    atomic_write_json(os.path.join(spec.run_dir, EVAL_FILE), out)
    return out


def check_resumable(spec: RunSpec) -> None:
    """Refuse to resume a run folder whose run was trained with other options than the grid now asks for
    (`vtdex train --resume` refuses such options too; this check runs first and names the grid entry)."""
    from ..rl.run_config import run_config_from_dir

    cfg = run_config_from_dir(spec.run_dir)
    t = spec.train
    want = {"tactile.threshold": t.get("tac_threshold", 0.01), "tactile.noise_std": t.get("tac_noise", 0.0),
            "tactile.hysteresis": t.get("tac_hysteresis"), "tactile.mask": t.get("mask"),
            "camera": t.get("camera", "ego"), "action_ema": t.get("action_ema", 1.0),
            "asymmetric": bool(t.get("asymmetric", False)), "privileged": not t.get("no_privileged", False),
            "bf16": t.get("bf16", False), "random_weights": t.get("random_weights", False),
            "protocol": PROTOCOL}
    if "image_size" in t:
        want["image_size"] = t["image_size"]
    have = {k: (getattr(cfg.tactile, k.split(".", 1)[1]) if k.startswith("tactile.") else getattr(cfg, k))
            for k in want}
    bad = []
    for key, w in want.items():
        h = have[key]
        if isinstance(h, (list, tuple)) or isinstance(w, (list, tuple)):
            same = h is not None and w is not None and [float(x) for x in h] == [float(x) for x in w]
            same = same or (h is None and w is None)
        elif isinstance(w, float) or isinstance(h, float):
            same = h is not None and w is not None and math.isclose(float(h), float(w))
        else:
            same = h == w
        if not same:
            bad.append(f"{key}: the run has {h!r}, the grid asks {w!r}")
    if {k: str(v) for k, v in (t.get("task_set") or {}).items()} != {k: str(v) for k, v in cfg.task_set.items()}:
        bad.append(f"task_set: the run has {cfg.task_set!r}, the grid asks {t.get('task_set') or {}!r}")
    if t.get("weights") and {k: os.path.abspath(v) for k, v in t["weights"].items()} != {
            k: os.path.abspath(v) for k, v in (cfg.weights or {}).items()}:
        bad.append(f"weights: the run has {cfg.weights!r}, the grid asks {t['weights']!r}")
    if bad:
        raise ValueError(f"cannot continue {spec.run_dir} for grid entry {spec.name}: it was trained with other "
                         "options (" + "; ".join(bad) + "). Move the folder away, or give the grid another out")


def main(argv: list[str]) -> int:
    if len(argv) != 3 or argv[0] not in ("run", "eval"):
        print("usage: python -m vtdexmanip.bench.job run|eval RUN_DIR SPEC.json", file=sys.stderr)
        return 2
    spec_d = read_json(argv[2])
    if spec_d is None:
        print(f"cannot read {argv[2]}", file=sys.stderr)
        return 2
    spec = RunSpec.from_dict(spec_d)
    if os.path.abspath(spec.run_dir) != os.path.abspath(argv[1]):
        print(f"{argv[2]} describes {spec.run_dir}, not {argv[1]}", file=sys.stderr)
        return 2
    if argv[0] == "run":
        from ..cli import main as vtdex_main
        from .records import history_last_iteration

        resume = os.path.isfile(os.path.join(spec.run_dir, "config.json"))
        if resume:
            try:
                check_resumable(spec)
            except ValueError as err:
                print(f"vtdex bench: error: {err}", file=sys.stderr)
                return 2
        train_argv = ["train"] + spec.train_argv(resume=resume)
        print("vtdex " + " ".join(train_argv), flush=True)
        code = vtdex_main(train_argv)
        if code != 0:
            return code
        target = spec.estimate()["iterations"]
        if history_last_iteration(spec.run_dir) < target or spec.episodes == 0:
            return 0  # stopped by its time budget (resumable), or no evaluation asked for
    t0 = time.time()
    evaluate_run(spec)
    print(f"evaluated in {time.time() - t0:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
