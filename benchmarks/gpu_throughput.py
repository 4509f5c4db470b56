"""Env throughput of the warp back end (MuJoCo Warp) against raw `mujoco_warp.step` on the same model.

For each world count N: env steps/s of `VTDexEnv.step` with ``backend="warp"`` (actions -> targets,
Warp physics, host mirrors, observations, tactile bits, rewards, resets), the raw policy-step rate of
bare `mujoco_warp.step` x substeps + `forward` on the same per-world model and Data (the physics floor:
CUDA-graph launched on a GPU, eager on the CPU), and their ratio; with ``--cpu-baseline`` also the cpu
back end (C MuJoCo, `mujoco.batch`) on the same task and N. Prints one JSON object.

    python benchmarks/gpu_throughput.py --device cuda --worlds 1024 4096 16384      # on a GPU
    python benchmarks/gpu_throughput.py --device cpu --worlds 4 16 --steps 20 --cpu-baseline

Vision (224x224 images from mujoco_warp's batch renderer into a frozen ViT-S in bf16) is not measured
yet: the env's renderer is the EGL one of the cpu back end (see the report of issue 13).
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np

import vtdexmanip  # noqa: F401  (sets MUJOCO_GL)
from vtdexmanip.tasks.base import EnvConfig, VTDexEnv
from vtdexmanip.tasks.registry import make_task


def env_rate(env: VTDexEnv, steps: int, rng) -> float:
    actions = rng.uniform(-1, 1, size=(steps + 1, env.num_envs, env.num_actions))
    env.step(actions[0])  # compiles / captures outside the timing
    t0 = time.perf_counter()
    for i in range(steps):
        env.step(actions[i + 1])
    return steps * env.num_envs / (time.perf_counter() - t0)


def raw_warp_rate(env: VTDexEnv, steps: int, rng) -> float:
    """Policy steps/s of bare mujoco_warp stepping on the env's own groups, ctrl written on the device."""
    sim = env.sim
    wp = sim.wp
    lo, hi = env.ctrl_lo, env.ctrl_hi
    ctrl = [np.array(g.d.ctrl.numpy()) for g in sim.groups]
    for g, c in zip(sim.groups, ctrl):
        c[:, env.act_ids] = lo + 0.5 * (rng.uniform(-1, 1, (g.nworld, env.num_actions)) + 1) * (hi - lo)
        g.d.ctrl.assign(wp.array(c.astype(np.float32), device=sim.device))
        g.step(env.cfg.substeps)  # warm-up (and graph capture on a GPU)
    wp.synchronize_device(sim.device)
    t0 = time.perf_counter()
    for _ in range(steps):
        for g in sim.groups:
            g.step(env.cfg.substeps)
    wp.synchronize_device(sim.device)
    return steps * env.num_envs / (time.perf_counter() - t0)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="bottle_cap")
    p.add_argument("--device", default=None, help="Warp device (cpu, cuda, cuda:0; default: Warp's)")
    p.add_argument("--worlds", type=int, nargs="+", default=[1024, 4096, 16384])
    p.add_argument("--steps", type=int, default=100, help="timed policy steps per measurement")
    p.add_argument("--cpu-baseline", action="store_true", help="also the cpu back end on the same task and N")
    p.add_argument("--threads", type=int, default=0, help="threads of the cpu baseline (0 = all cores)")
    p.add_argument("--nconmax", type=int, default=48)
    p.add_argument("--njmax", type=int, default=256)
    args = p.parse_args(argv)

    import warp as wp

    wp.init()
    device = str(wp.get_device(args.device))
    rows = []
    for n in args.worlds:
        rng = np.random.default_rng(0)
        t = time.perf_counter()
        env = VTDexEnv(make_task(args.task), EnvConfig(num_envs=n, backend="warp", device=device, nthread=args.threads))
        env.sim.groups  # noqa: B018
        env.reset(seed=0)
        build = time.perf_counter() - t
        row = {"worlds": n, "groups": env.sim.ngroups, "build_s": round(build, 2)}
        row["env_steps_per_s"] = env_rate(env, args.steps, rng)
        row["raw_warp_steps_per_s"] = raw_warp_rate(env, args.steps, rng)
        row["ratio_env_to_raw"] = row["env_steps_per_s"] / row["raw_warp_steps_per_s"]
        env.close()
        if args.cpu_baseline:
            cpu = VTDexEnv(make_task(args.task), EnvConfig(num_envs=n, nthread=args.threads))
            cpu.reset(seed=0)
            row["cpu_backend_env_steps_per_s"] = env_rate(cpu, args.steps, rng)
            row["warp_over_cpu"] = row["env_steps_per_s"] / row["cpu_backend_env_steps_per_s"]
            cpu.close()
        rows.append(row)
        print(json.dumps(row), flush=True)
    out = {"task": args.task, "device": device, "host": platform.processor() or platform.machine(),
           "steps": args.steps, "substeps": 2, "results": rows,
           "vision": "not measured: batch renderer + frozen ViT-S path not wired into the env yet"}
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
