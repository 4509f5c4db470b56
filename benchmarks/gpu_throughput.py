"""Env throughput of the warp back end (MuJoCo Warp) against raw `mujoco_warp.step` on the same model.

For each world count N: env steps/s of `VTDexEnv.step` with ``backend="warp"`` (actions -> targets,
Warp physics, observations, tactile bits, rewards, resets) in the array mode ``--array-backend`` (default
``torch``: the device-resident env, ``EnvConfig(array_backend="torch")``, actions prepared as a tensor on the
Warp device outside the timing, observations and rewards left there as tensors; ``numpy``: host mirrors and
numpy task code, float32 numpy actions), the raw policy-step rate of bare `mujoco_warp.step` x substeps +
`forward` on the same per-world model and Data (the physics floor: CUDA-graph launched on a GPU, eager on the
CPU), and their ratio; with ``--cpu-baseline`` also the cpu back end (C MuJoCo, `mujoco.batch`) on the same
task and N. On CUDA the clock stops after the device has finished. Prints one JSON object.

    python benchmarks/gpu_throughput.py --device cuda:0 --worlds 1024 4096 16384      # on a GPU
    python benchmarks/gpu_throughput.py --device cpu --worlds 4 16 --steps 10 [--array-backend numpy]

``--vision`` adds end-to-end env steps/s with images, on a second env of the same task and N built with the
env's own camera observation (``EnvConfig(camera=--camera, image_size=--image-size, renderer="warp")``: the
warp renderer draws every world's camera from the device state each step) whose ``obs["image"]`` goes
through a frozen ViT-S/16 (timm, random weights: the cost is the architecture's) under bf16 autocast on the
Warp device. In torch mode the image is the env's uint8 (N, H, W, 3) tensor on the device (no host copy);
in numpy mode it is the env's host numpy array, uploaded to the device per step (on a GPU), as numpy-mode
training does. The rate includes physics, render and encoder; the raw baseline is the state-only one above.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np

import vtdexmanip  # noqa: F401  (sets MUJOCO_GL)
from vtdexmanip.tasks.base import EnvConfig, VTDexEnv
from vtdexmanip.tasks.registry import make_task


class Bench:
    """Actions and the device synchronisation of one env in its array mode."""

    def __init__(self, env: VTDexEnv):
        import torch

        self.torch = torch
        self.env = env
        wp_device = env.sim.device if env.cfg.backend == "warp" else None
        self.tdevice = torch.device("cuda", wp_device.ordinal) if wp_device is not None and wp_device.is_cuda \
            else torch.device("cpu")
        self.as_tensor = env.cfg.array_backend == "torch"

    def actions(self, steps: int, rng):
        a = rng.uniform(-1, 1, size=(steps + 1, self.env.num_envs, self.env.num_actions)).astype(np.float32)
        return self.torch.as_tensor(a, device=self.tdevice) if self.as_tensor else a

    def sync(self) -> None:
        if self.tdevice.type == "cuda":
            self.torch.cuda.synchronize(self.tdevice)
        if self.env.cfg.backend == "warp":
            self.env.sim.wp.synchronize_device(self.env.sim.device)


def env_rate(env: VTDexEnv, steps: int, rng, step_fn=None) -> float:
    """env steps/s over `steps` policy steps (one more before the clock: compilation, graph capture);
    `step_fn(obs)` runs after every step (the vision encoder)."""
    bench = Bench(env)
    actions = bench.actions(steps, rng)
    obs = env.step(actions[0])[0]
    if step_fn is not None:
        step_fn(obs)
    bench.sync()
    t0 = time.perf_counter()
    for i in range(steps):
        obs = env.step(actions[i + 1])[0]
        if step_fn is not None:
            step_fn(obs)
    bench.sync()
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


class ViTEncoder:
    """A frozen ViT-S/16 (timm, random weights) on the env's device, fed the env's ``obs["image"]``
    (uint8 (N, H, W, 3): a device tensor in torch mode, a host array in numpy mode) under bf16 autocast."""

    def __init__(self, env: VTDexEnv, size: int, bf16: bool = True):
        import timm
        import torch

        self.torch = torch
        self.tdevice = Bench(env).tdevice
        self.encoder = timm.create_model("vit_small_patch16_224", pretrained=False, num_classes=0,
                                         img_size=size).to(self.tdevice).eval()
        self.bf16 = bf16

    def __call__(self, obs):
        torch = self.torch
        frames = torch.as_tensor(obs["image"], device=self.tdevice)  # no copy for a device tensor
        x = frames.permute(0, 3, 1, 2).float().div_(255.0)  # (N, 3, H, W)
        with torch.inference_mode(), torch.autocast(self.tdevice.type, dtype=torch.bfloat16, enabled=self.bf16):
            return self.encoder(x)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="bottle_cap")
    p.add_argument("--device", default=None, help="Warp device (cpu, cuda, cuda:0; default: Warp's)")
    p.add_argument("--array-backend", choices=("numpy", "torch"), default="torch",
                   help="env array mode on the warp back end (default torch: the device-resident env)")
    p.add_argument("--worlds", type=int, nargs="+", default=[1024, 4096, 16384])
    p.add_argument("--steps", type=int, default=100, help="timed policy steps per measurement")
    p.add_argument("--cpu-baseline", action="store_true", help="also the cpu back end on the same task and N")
    p.add_argument("--threads", type=int, default=0, help="threads of the cpu baseline (0 = all cores)")
    p.add_argument("--nconmax", type=int, default=48)
    p.add_argument("--njmax", type=int, default=None)
    p.add_argument("--vision", action="store_true",
                   help="also env steps/s with the env's camera images (warp renderer) + ViT-S bf16")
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

        def warp_env(**camera):
            t = time.perf_counter()
            env = VTDexEnv(make_task(args.task), EnvConfig(
                num_envs=n, backend="warp", device=device, nthread=args.threads, warp_nconmax=args.nconmax,
                warp_njmax=args.njmax, array_backend=args.array_backend, **camera))
            env.reset(seed=0)
            return env, round(time.perf_counter() - t, 2)

        env, build = warp_env()
        row = {"worlds": n, "array_backend": args.array_backend, "groups": env.sim.ngroups, "build_s": build}
        row["env_steps_per_s"] = env_rate(env, args.steps, rng)
        row["raw_warp_steps_per_s"] = raw_warp_rate(env, args.steps, rng)
        row["ratio_env_to_raw"] = row["env_steps_per_s"] / row["raw_warp_steps_per_s"]
        env.close()
        if args.vision:
            venv, row["vision_build_s"] = warp_env(camera=args.camera, image_size=args.image_size, renderer="warp")
            encoder = ViTEncoder(venv, args.image_size)
            row["vision_env_steps_per_s"] = env_rate(venv, args.vision_steps or args.steps, rng, step_fn=encoder)
            row["vision_ratio_to_raw"] = row["vision_env_steps_per_s"] / row["raw_warp_steps_per_s"]
            row["image_size"] = args.image_size
            venv.close()
        if args.cpu_baseline:
            cpu = VTDexEnv(make_task(args.task), EnvConfig(num_envs=n, nthread=args.threads))
            cpu.reset(seed=0)
            row["cpu_backend_env_steps_per_s"] = env_rate(cpu, args.steps, rng)
            row["warp_over_cpu"] = row["env_steps_per_s"] / row["cpu_backend_env_steps_per_s"]
            cpu.close()
        rows.append(row)
        print(json.dumps(row), flush=True)
    out = {"task": args.task, "device": device, "array_backend": args.array_backend,
           "host": platform.processor() or platform.machine(), "load_avg_1min": round(os.getloadavg()[0], 2),
           "steps": args.steps, "substeps": 2, "results": rows}
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
