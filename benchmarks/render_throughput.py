"""Rendering throughput of the batched renderers, and the cost of rendering in a full env step.

For 16 and 64 BottleCap envs at 224x224 and 84x84: frames/s of
  * ``egl``: one EGL context in this process (Mesa llvmpipe on a CPU machine),
  * ``egl-procs``: one EGL context per worker process (2 workers), state in / images out by shared memory,
and env steps/s of `VTDexEnv.step` with the ``ego`` camera against the same env without one.

    python benchmarks/render_throughput.py [--json] [--envs 16 64] [--sizes 224 84] [--steps 10]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import vtdexmanip  # noqa: F401  (MUJOCO_GL=egl before mujoco)
from vtdexmanip.sim.render import BatchRenderer
from vtdexmanip.tasks.base import EnvConfig, VTDexEnv
from vtdexmanip.tasks.bottle_cap import BottleCapTask


def frames_per_s(env: VTDexEnv, size: int, workers: int, steps: int) -> float:
    r = BatchRenderer(env.object_models, env.object_index, "ego", size, workers=workers)
    try:
        r.render(env.sim.qpos, env.sim.mocap_pos, env.sim.mocap_quat)  # warm-up
        t0 = time.perf_counter()
        for _ in range(steps):
            r.render(env.sim.qpos, env.sim.mocap_pos, env.sim.mocap_quat)
        return steps * env.num_envs / (time.perf_counter() - t0)
    finally:
        r.close()


def env_steps_per_s(num_envs: int, camera: str | None, size: int, workers: int, steps: int) -> float:
    env = VTDexEnv(BottleCapTask(), EnvConfig(num_envs=num_envs, camera=camera, image_size=size,
                                              render_workers=workers))
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    env.step(rng.uniform(-1, 1, (num_envs, 20)))
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step(rng.uniform(-1, 1, (num_envs, 20)))
    rate = steps * num_envs / (time.perf_counter() - t0)
    env.close()
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", type=int, nargs="+", default=[16, 64])
    parser.add_argument("--sizes", type=int, nargs="+", default=[224, 84])
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    rows = []
    for n in args.envs:
        env = VTDexEnv(BottleCapTask(), EnvConfig(num_envs=n))
        env.reset(seed=0)
        for size in args.sizes:
            for name, workers in (("egl", 0), ("egl-procs", args.workers)):
                rows.append({"renderer": name, "workers": workers, "num_envs": n, "size": size,
                             "frames_per_s": round(frames_per_s(env, size, workers, args.steps), 1)})
    env_rows = []
    for workers in (0, args.workers):
        with_cam = env_steps_per_s(16, "ego", 224, workers, args.steps)
        without = env_steps_per_s(16, None, 224, 0, 10 * args.steps)
        env_rows.append({"num_envs": 16, "size": 224, "render_workers": workers,
                         "env_steps_per_s_with_camera": round(with_cam, 1),
                         "env_steps_per_s_without": round(without, 1), "ratio": round(with_cam / without, 4)})
    result = {"render": rows, "env_step": env_rows}
    if args.json:
        print(json.dumps(result, indent=2))
        return
    print(f"{'renderer':>10} {'workers':>7} {'envs':>5} {'size':>5} {'frames/s':>9}")
    for r in rows:
        print(f"{r['renderer']:>10} {r['workers']:7d} {r['num_envs']:5d} {r['size']:5d} {r['frames_per_s']:9.1f}")
    for r in env_rows:
        print(f"BottleCap 16 envs, ego 224x224, {r['render_workers']} render workers: "
              f"{r['env_steps_per_s_with_camera']:.1f} env steps/s vs {r['env_steps_per_s_without']:.1f} without "
              f"a camera (ratio {r['ratio']:.4f})")


if __name__ == "__main__":
    main()
