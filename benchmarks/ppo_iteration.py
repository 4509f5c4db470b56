"""One PPO iteration of a frozen ViT-S method (V-Pretrain) on BottleCap against the same run with `base`.

16 envs, 224x224 ego images, quick-preset network; the encoder has random weights (timing only).
Prints the time of collection (physics + rendering + encoder + policy) and update for both, and the ratio.

    python benchmarks/ppo_iteration.py [--json] [--envs 16] [--steps 8] [--size 224] [--bf16]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
import warnings

import vtdexmanip  # noqa: F401
import vtdexmanip.rl.train as tr


def one_iteration(method: str, envs: int, steps: int, size: int, bf16: bool, workers: int) -> dict:
    tr.PRESETS["quick"] = dataclasses.replace(tr.PRESETS["quick"], num_steps_per_env=steps)
    cfg = tr.RunConfig(method=method, num_envs=envs, image_size=size, random_weights=True, bf16=bf16,
                       render_workers=workers, out=f"/tmp/vtdex_bench_{method}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        trainer = tr.Trainer(cfg, quiet=True)
    t0 = time.perf_counter()
    row = trainer.train(1)[0]
    total = time.perf_counter() - t0
    return {"method": method, "num_envs": envs, "steps_per_env": steps, "image_size": size,
            "collect_s": round(row["collect_s"], 3), "update_s": round(row["learn_s"], 3), "total_s": round(total, 3),
            "transitions_per_s": round(envs * steps / total, 2)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", type=int, default=16)
    p.add_argument("--steps", type=int, default=8)
    p.add_argument("--size", type=int, default=224)
    p.add_argument("--render-workers", type=int, default=0)
    p.add_argument("--bf16", action="store_true")
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    base = one_iteration("base", a.envs, a.steps, a.size, a.bf16, 0)
    vit = one_iteration("v_pretrain", a.envs, a.steps, a.size, a.bf16, a.render_workers)
    result = {"base": base, "v_pretrain": vit, "ratio_total": round(vit["total_s"] / base["total_s"], 1)}
    if a.json:
        print(json.dumps(result, indent=2))
        return
    for r in (base, vit):
        print(f"{r['method']:>10}: {r['num_envs']} envs x {r['steps_per_env']} steps, collect {r['collect_s']:.2f} s, "
              f"update {r['update_s']:.2f} s, {r['transitions_per_s']:.1f} transitions/s")
    print(f"frozen ViT-S at {a.size}x{a.size} / base: {result['ratio_total']}x the iteration time")


if __name__ == "__main__":
    main()
