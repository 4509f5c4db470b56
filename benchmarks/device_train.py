"""Env steps/s of PPO training end to end, numpy mode against torch mode (``--array-backend torch``, issue 13).

Two runs of the same configuration (method ``--method``, default t, on ``--task``; warp back end on
``--device``; ``--num-envs`` worlds, the quick preset's PPO with ``--steps-per-env`` steps per env) are built in
this one process and trained one iteration at a time in turn (numpy, torch, numpy, ... so that load on shared
cores hits both alike), after one warm-up iteration each. Per iteration the trainer's own clocks give the
collection time (policy, env step, storage) and the update time; the rate is policy steps of all envs over their
sum (``end_to_end``) and over the collection alone (``collect``); medians over ``--rounds``. In torch mode the
policy runs on the env's device (on a GPU, rsl_rl's update too); numpy mode keeps the policy on the CPU, as
`vtdex train` does.

    OMP_NUM_THREADS=1 python benchmarks/device_train.py [--device cpu] [--num-envs 64] [--rounds 3]
    OMP_NUM_THREADS=1 python benchmarks/device_train.py --device cuda:0 --num-envs 4096   # on a GPU

Prints one JSON object (with the load average: on a busy machine only the ratio is meaningful).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import sys
import tempfile
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

import vtdexmanip.rl.train as tr  # noqa: E402
from vtdexmanip.rl.train import RunConfig, train  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="bottle_cap")
    p.add_argument("--method", default="t")
    p.add_argument("--device", default="cpu", help="Warp device (cpu, cuda:0)")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--steps-per-env", type=int, default=32)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--nthread", type=int, default=1)
    args = p.parse_args(argv)
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    tr.PRESETS["quick"] = dataclasses.replace(tr.PRESETS["quick"], num_steps_per_env=args.steps_per_env,
                                              save_interval=10**9)
    with tempfile.TemporaryDirectory() as tmp:
        trainers = {}
        for mode in ("numpy", "torch"):
            cfg = RunConfig(task=args.task, method=args.method, num_envs=args.num_envs, nthread=args.nthread,
                            backend="warp", device=args.device, array_backend=mode, iterations=0,
                            checkpoint_minutes=0, out=os.path.join(tmp, mode))
            trainers[mode] = train(cfg, quiet=True)
        rates = {mode: {"end_to_end": [], "collect": []} for mode in trainers}
        for r in range(args.rounds + 1):
            for mode, trainer in trainers.items():
                trainer.train(iterations=trainer.iteration + 1)
                row = json.loads(Path(trainer.history_path).read_text().splitlines()[-1])
                if r == 0:
                    continue  # warm-up (kernel loads, allocator, first CUDA graph)
                steps = args.steps_per_env * args.num_envs
                rates[mode]["end_to_end"].append(steps / (row["collect_s"] + row["learn_s"]))
                rates[mode]["collect"].append(steps / row["collect_s"])
    out = {"task": args.task, "method": args.method, "device": args.device, "num_envs": args.num_envs,
           "steps_per_env": args.steps_per_env, "rounds": args.rounds, "policy_device": trainers["torch"].vec.device,
           "loadavg": [round(x, 2) for x in os.getloadavg()], "cpus": os.cpu_count()}
    for mode, r in rates.items():
        out[mode] = {k: {"median": round(statistics.median(v), 1), "all": [round(x, 1) for x in v]}
                     for k, v in r.items()}
    for k in ("end_to_end", "collect"):
        out[f"ratio_{k}"] = round(out["torch"][k]["median"] / out["numpy"][k]["median"], 3)
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
