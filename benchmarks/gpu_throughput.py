"""Env throughput of the warp back end (MuJoCo Warp) against raw `mujoco_warp.step` on the same model.

For each world count N: env steps/s of `VTDexEnv.step` with ``backend="warp"`` (actions -> targets,
Warp physics, host mirrors, observations, tactile bits, rewards, resets), the raw policy-step rate of
bare `mujoco_warp.step` x substeps + `forward` on the same per-world model and Data (the physics floor:
CUDA-graph launched on a GPU, eager on the CPU), and their ratio; with ``--cpu-baseline`` also the cpu
back end (C MuJoCo, `mujoco.batch`) on the same task and N. Prints one JSON object.

    python benchmarks/gpu_throughput.py --device cuda --worlds 1024 4096 16384      # on a GPU
    python benchmarks/gpu_throughput.py --device cpu --worlds 4 16 --steps 20 --cpu-baseline

``--vision`` adds end-to-end steps/s with images: after every env step each structure group renders its
worlds' camera (``--camera``, ``--image-size`` square, RGB) with mujoco_warp's ray-traced batch renderer,
and the images go, as torch tensors on the Warp device (`wp.to_torch`, no host copy), through a frozen
ViT-S/16 (timm, random weights: the cost is the architecture's) under bf16 autocast. The renderer is the
env's own (`sim.warp_render.WarpBatchRenderer`); the env's observation path copies frames to the host for
its numpy task code, this path does not.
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


class WarpVision:
    """The env's warp batch renderer (`sim.warp_render`, one context per structure group) + a frozen ViT-S in
    bf16 on the Warp device; frames go to the encoder as torch tensors, never through host memory."""

    def __init__(self, env: VTDexEnv, camera: str, size: int, bf16: bool = True):
        import timm
        import torch

        from vtdexmanip.sim.warp_render import WarpBatchRenderer

        self.torch = torch
        self.tdevice = "cuda" if env.sim.device.is_cuda else "cpu"
        self.renderer = WarpBatchRenderer(env.sim, camera, size)
        self.encoder = timm.create_model("vit_small_patch16_224", pretrained=False, num_classes=0,
                                         img_size=size).to(self.tdevice).eval()
        self.bf16 = bf16

    def features(self):
        torch = self.torch
        feats = []
        for frames in self.renderer.device_images(sync=False):  # the state WarpSim.step left on the device
            x = frames.permute(0, 3, 1, 2).float().div_(255.0)  # (n, 3, H, W)
            with torch.inference_mode(), torch.autocast(self.tdevice, dtype=torch.bfloat16, enabled=self.bf16):
                feats.append(self.encoder(x))
        return feats


def vision_rate(env: VTDexEnv, vision: WarpVision, steps: int, rng) -> float:
    actions = rng.uniform(-1, 1, size=(steps + 1, env.num_envs, env.num_actions))
    env.step(actions[0])
    vision.features()  # compiles the render kernels outside the timing
    t0 = time.perf_counter()
    for i in range(steps):
        env.step(actions[i + 1])
        feats = vision.features()
    float(feats[0].float().sum())  # waits for the device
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
    p.add_argument("--njmax", type=int, default=None)
    p.add_argument("--vision", action="store_true", help="also env steps/s with batch-rendered images + ViT-S bf16")
    p.add_argument("--camera", default="ego")
    p.add_argument("--image-size", type=int, default=224)
    p.add_argument("--vision-steps", type=int, default=None, help="timed steps with vision (default --steps)")
    args = p.parse_args(argv)

    import warp as wp

    wp.init()
    device = str(wp.get_device(args.device))
    rows = []
    for n in args.worlds:
        rng = np.random.default_rng(0)
        t = time.perf_counter()
        env = VTDexEnv(make_task(args.task), EnvConfig(num_envs=n, backend="warp", device=device, nthread=args.threads,
                                                       warp_nconmax=args.nconmax, warp_njmax=args.njmax))
        env.reset(seed=0)
        build = time.perf_counter() - t
        row = {"worlds": n, "groups": env.sim.ngroups, "build_s": round(build, 2)}
        row["env_steps_per_s"] = env_rate(env, args.steps, rng)
        row["raw_warp_steps_per_s"] = raw_warp_rate(env, args.steps, rng)
        row["ratio_env_to_raw"] = row["env_steps_per_s"] / row["raw_warp_steps_per_s"]
        if args.vision:
            t = time.perf_counter()
            vision = WarpVision(env, args.camera, args.image_size)
            row["vision_build_s"] = round(time.perf_counter() - t, 2)
            row["vision_env_steps_per_s"] = vision_rate(env, vision, args.vision_steps or args.steps, rng)
            row["vision_ratio_to_raw"] = row["vision_env_steps_per_s"] / row["raw_warp_steps_per_s"]
            row["image_size"] = args.image_size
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
           "steps": args.steps, "substeps": 2, "results": rows}
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
