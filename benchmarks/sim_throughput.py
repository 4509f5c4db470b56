"""Batched env throughput against raw `mujoco.batch` stepping on the same compiled models.

Prints, for each env count: env steps/s of `VTDexEnv.step` (actions -> targets, batched
physics, observations, tactile bits, rewards, resets), raw `mujoco.batch.Batch.step`
policy-steps/s on the same models, substeps and threads, and their ratio. Then a
breakdown of one PPO iteration (physics, observation + reward, policy inference, update).

    python benchmarks/sim_throughput.py [--json] [--envs 16 64 128] [--steps 300] [--contacts]

`--contacts` also prints the cost of the contact model: env steps/s of the same BottleCap env with
today's elliptic cones / impratio 10 against the earlier pyramidal cones / impratio 1, same process.
"""

from __future__ import annotations

import argparse
import json
import time

import mujoco
import mujoco.batch
import numpy as np
import torch

import vtdexmanip  # noqa: F401  (sets MUJOCO_GL)
from vtdexmanip.sim import scene
from vtdexmanip.tasks.base import EnvConfig, VTDexEnv
from vtdexmanip.tasks.bottle_cap import BottleCapTask


def raw_batch_rate(env: VTDexEnv, steps: int, rng) -> float:
    """Policy steps/s of bare Batch.step on the env's own models, with random ctrl writes."""
    models = [env.object_models[k] for k in env.object_index]
    batch = mujoco.batch.Batch(models[0], nsim=len(models), nthread=env.sim.nthread, persistent=True)
    batch.set_models(models)
    ctrl = batch.bind("ctrl")
    lo, hi = env.ctrl_lo, env.ctrl_hi
    actions = rng.uniform(-1, 1, size=(steps, env.num_envs, env.num_actions))
    batch.step(nstep=env.cfg.substeps, stage=mujoco.mjtStage.mjSTAGE_ACC)
    t0 = time.perf_counter()
    for i in range(steps):
        ctrl[:, env.act_ids] = lo + 0.5 * (actions[i] + 1) * (hi - lo)
        batch.step(nstep=env.cfg.substeps, stage=mujoco.mjtStage.mjSTAGE_ACC)
    return steps * env.num_envs / (time.perf_counter() - t0)


def env_rate(env: VTDexEnv, steps: int, rng) -> float:
    actions = rng.uniform(-1, 1, size=(steps, env.num_envs, env.num_actions))
    env.step(actions[0])
    t0 = time.perf_counter()
    for i in range(steps):
        env.step(actions[i])
    return steps * env.num_envs / (time.perf_counter() - t0)


def ppo_breakdown(num_envs: int, nthread: int) -> dict:
    """Time the parts of one quick-preset PPO iteration of method `t`."""
    from vtdexmanip.rl.train import RunConfig, Trainer

    trainer = Trainer(RunConfig(method="t", num_envs=num_envs, nthread=nthread, out="/tmp/vtdex_bench_run"),
                      quiet=True)
    env, vec, alg = trainer.env, trainer.vec, trainer.alg
    timing = {"physics": 0.0, "obs_reward": 0.0, "inference": 0.0, "update": 0.0}
    orig_step = env.sim.step

    def timed_step(n):
        t = time.perf_counter()
        orig_step(n)
        timing["physics"] += time.perf_counter() - t

    env.sim.step = timed_step
    obs = vec.get_observations()
    t_iter = time.perf_counter()
    with torch.inference_mode():
        for _ in range(trainer.preset.num_steps_per_env):
            t = time.perf_counter()
            actions = alg.act(obs)
            timing["inference"] += time.perf_counter() - t
            t = time.perf_counter()
            obs, rew, dones, extras = vec.step(actions)
            timing["obs_reward"] += time.perf_counter() - t
            t = time.perf_counter()
            alg.process_env_step(obs, rew, dones, extras)
            timing["inference"] += time.perf_counter() - t
        alg.compute_returns(obs)
    t = time.perf_counter()
    alg.update()
    timing["update"] = time.perf_counter() - t
    total = time.perf_counter() - t_iter
    timing["obs_reward"] -= timing["physics"]
    timing = {k: round(v, 4) for k, v in timing.items()}
    timing["total"] = round(total, 4)
    timing["env_steps"] = num_envs * trainer.preset.num_steps_per_env
    return timing


def contact_model_cost(num_envs: int, nthread: int, steps: int, repeats: int, rng) -> dict:
    """env steps/s with pyramidal cones + impratio 1 and with elliptic cones + impratio 10 (interleaved)."""
    saved = scene.CONTACT_CONE, scene.IMPRATIO
    envs = {}
    try:
        for name, cone, imp in (("pyramidal_impratio1", "pyramidal", 1.0), ("elliptic_impratio10", "elliptic", 10.0)):
            scene.CONTACT_CONE, scene.IMPRATIO = cone, imp
            envs[name] = VTDexEnv(BottleCapTask(), EnvConfig(num_envs=num_envs, nthread=nthread))
            envs[name].reset(seed=0)
    finally:
        scene.CONTACT_CONE, scene.IMPRATIO = saved
    rates = {k: 0.0 for k in envs}
    for _ in range(repeats):
        for k, env in envs.items():
            rates[k] = max(rates[k], env_rate(env, steps, rng))
    out = {k: round(v) for k, v in rates.items()}
    out["ratio_elliptic_over_pyramidal"] = round(rates["elliptic_impratio10"] / rates["pyramidal_impratio1"], 3)
    out["num_envs"] = num_envs
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", type=int, nargs="+", default=[16, 64, 128])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--threads", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--contacts", action="store_true", help="also measure the contact model's cost")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    rows = []
    for n in args.envs:
        env = VTDexEnv(BottleCapTask(), EnvConfig(num_envs=n, nthread=args.threads))
        env.reset(seed=0)
        raw, rate = 0.0, 0.0
        for _ in range(args.repeats):  # interleaved, best of each: the machine's other load affects both alike
            raw = max(raw, raw_batch_rate(env, args.steps, rng))
            rate = max(rate, env_rate(env, args.steps, rng))
        rows.append({"num_envs": n, "threads": env.sim.nthread, "substeps": env.cfg.substeps,
                     "timestep": env.cfg.timestep, "env_steps_per_s": round(rate), "raw_steps_per_s": round(raw),
                     "raw_mj_steps_per_s": round(raw * env.cfg.substeps), "ratio": round(rate / raw, 3)})
    breakdown = ppo_breakdown(64, args.threads)
    result = {"bottle_cap": rows, "ppo_iteration_quick_t_64envs": breakdown,
              "torch_threads": torch.get_num_threads(), "mujoco": mujoco.__version__}
    if args.contacts:
        result["contact_model"] = contact_model_cost(64, args.threads, args.steps, args.repeats, rng)
    if args.json:
        print(json.dumps(result, indent=2))
        return
    print(f"BottleCap, mujoco {mujoco.__version__}, policy at 60 Hz ({rows[0]['substeps']} x "
          f"{rows[0]['timestep']:.5f} s substeps)")
    print(f"{'envs':>5} {'threads':>7} {'env steps/s':>12} {'raw steps/s':>12} {'mj_step/s':>10} {'ratio':>6}")
    for r in rows:
        print(f"{r['num_envs']:5d} {r['threads']:7d} {r['env_steps_per_s']:12d} {r['raw_steps_per_s']:12d} "
              f"{r['raw_mj_steps_per_s']:10d} {r['ratio']:6.3f}")
    b = breakdown
    print(f"one quick-preset PPO iteration of method t, 64 envs x 32 steps ({b['env_steps']} env steps): "
          f"total {b['total']:.3f} s = physics {b['physics']:.3f} + obs/reward {b['obs_reward']:.3f} + "
          f"policy inference {b['inference']:.3f} + update {b['update']:.3f}")
    if args.contacts:
        c = result["contact_model"]
        print(f"contact model, {c['num_envs']} envs: pyramidal/impratio 1 {c['pyramidal_impratio1']} env steps/s, "
              f"elliptic/impratio 10 {c['elliptic_impratio10']} (ratio {c['ratio_elliptic_over_pyramidal']})")


if __name__ == "__main__":
    main()
