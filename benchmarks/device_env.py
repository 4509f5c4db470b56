"""Env steps/s of the device-resident env step (``EnvConfig(array_backend="torch")``, issue 13), as ratios.

Two comparisons, each in this one process and interleaved (A, B, A, B, ... so that load on shared cores hits
both sides alike); medians over ``--rounds``:

* ``warp``: the task (``--task``, default BottleCap) on the warp back end (``--device``, default Warp's CPU
  device), numpy mode (host mirrors, numpy task code) against torch mode (task code on the device tensors).
  Actions are prepared outside the timing, as a float32 numpy array and as a tensor on the device; on a GPU
  the clock stops after the device has finished. A further pass per round times `sim.step` inside the env
  steps, which gives the time per policy step spent beyond the physics (``us_per_step_beyond_physics``; in
  numpy mode the host mirror copies are part of `sim.step`). ``--camera ego`` (``--image-size``, default 64)
  adds camera observations, drawn by the warp renderer: numpy mode copies each frame to host numpy arrays,
  torch mode keeps them as uint8 tensors on the device; rendering is then part of the time beyond physics.
* ``resets`` (``--reset-baseline REV``): torch mode of this tree against torch mode at git revision REV (its
  ``src/vtdexmanip`` exported and imported as for ``cpu``), episodes cut to ``--reset-episode`` steps and the
  worlds' step counters staggered, so that worlds / episode of them reset in every step: at REV the resets ran
  the numpy reset code on the host and uploaded the rows; here they run on the device.
* ``cpu``: the default path (cpu back end, numpy) of this tree against the same env and task classes at git
  revision ``--baseline`` (its ``src/vtdexmanip`` exported with ``git archive`` and imported under another
  package name), to show that the torch mode left the numpy path's speed alone.

    OMP_NUM_THREADS=1 python benchmarks/device_env.py [--task bottle_cap] [--device cpu] [--worlds 64]
        [--camera ego --image-size 64] [--baseline 15b82e4] [--reset-baseline 0011fe3 --reset-episode 4]

Prints one JSON object (with the load average: on a busy machine only the ratios are meaningful).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import json
import os
import platform
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

import vtdexmanip  # noqa: F401  (sets MUJOCO_GL)
from vtdexmanip.tasks.base import EnvConfig, VTDexEnv
from vtdexmanip.tasks.registry import make_task

ROOT = Path(__file__).resolve().parents[1]


def _actions(n: int, num_actions: int, steps: int) -> np.ndarray:
    return np.random.default_rng(0).uniform(-1, 1, (steps, n, num_actions)).astype(np.float32)


def timed(env, actions, sync) -> float:
    """env steps/s over `actions` (one step before the clock: compilation, graph capture)."""
    env.step(actions[0])
    sync()
    t0 = time.perf_counter()
    for a in actions[1:]:
        env.step(a)
    sync()
    return (len(actions) - 1) * env.num_envs / (time.perf_counter() - t0)


def interleaved(runs: dict, rounds: int) -> dict:
    """{name: (env, actions, sync)} timed in turn `rounds` times; median and all rates per name."""
    rates = {name: [] for name in runs}
    for _ in range(rounds):
        for name, (env, actions, sync) in runs.items():
            rates[name].append(timed(env, actions, sync))
    return {name: {"median": statistics.median(r), "all": [round(x, 1) for x in r]} for name, r in rates.items()}


def beyond_physics_us(env: VTDexEnv, actions, sync) -> float:
    """Mean time per policy step spent outside `sim.step` (actions, state reads, observations, tactile bits,
    rewards, flags), measured on the same steps by timing `sim.step` inside them (on a GPU with a device
    synchronisation around it: a separate pass from the timed rates)."""
    sim = env.sim
    step = sim.step
    spent = [0.0]

    def timed_step(nstep):
        sync()
        t = time.perf_counter()
        step(nstep)
        sync()
        spent[0] += time.perf_counter() - t

    sim.step = timed_step
    try:
        sync()
        t0 = time.perf_counter()
        for a in actions[1:]:
            env.step(a)
        sync()
        total = time.perf_counter() - t0
    finally:
        del sim.step  # the instance attribute; the class method again
    return 1e6 * (total - spent[0]) / (len(actions) - 1)


def warp_modes(args) -> dict:
    import torch
    import warp as wp

    wp.init()
    device = str(wp.get_device(args.device))
    envs = {}
    for mode in ("numpy", "torch"):
        cfg = EnvConfig(num_envs=args.worlds, seed=0, nthread=args.nthread, backend="warp", device=device,
                        array_backend=mode, camera=args.camera, image_size=args.image_size)
        envs[mode] = VTDexEnv(make_task(args.task), cfg)
        envs[mode].reset(seed=0)
    acts = _actions(args.worlds, envs["numpy"].num_actions, args.steps + 1)
    tdev = envs["torch"].sim.qpos.device
    cuda = tdev.type == "cuda"

    def sync():
        if cuda:
            torch.cuda.synchronize(tdev)

    tacts = torch.as_tensor(acts, device=tdev)
    runs = {"numpy_mode": (envs["numpy"], acts, sync), "torch_mode": (envs["torch"], tacts, sync)}
    res = interleaved(runs, args.rounds)
    beyond = {mode: [] for mode in ("numpy", "torch")}
    for _ in range(args.rounds):
        for mode in beyond:
            env, a, _s = runs[f"{mode}_mode"]
            beyond[mode].append(beyond_physics_us(env, a, sync))
    out = {"task": args.task, "device": device, "worlds": args.worlds, "groups": envs["torch"].sim.ngroups,
           "camera": args.camera, "image_size": args.image_size if args.camera else None, "steps": args.steps,
           "env_steps_per_s": res,
           "torch_over_numpy": res["torch_mode"]["median"] / res["numpy_mode"]["median"],
           "us_per_step_beyond_physics": {k: round(statistics.median(v), 1) for k, v in beyond.items()}}
    for env in envs.values():
        env.close()
    return out


def reset_path(args, tmp: Path) -> dict:
    """Torch mode with frequent resets: this tree against revision ``--reset-baseline`` (see the docstring)."""
    import dataclasses

    import torch
    import warp as wp

    name = baseline_package(args.reset_baseline, tmp)
    old_base = importlib.import_module(f"{name}.tasks.base")
    task = make_task(args.task, overrides={"episode_length": args.reset_episode})
    module = type(task).__module__.rsplit(".", 1)[1]
    old_cls = getattr(importlib.import_module(f"{name}.tasks.{module}"), type(task).__name__)
    old_task = old_cls(dataclasses.replace(old_cls.default_config(), episode_length=args.reset_episode))
    device = str(wp.get_device(args.device))
    cfg = dict(num_envs=args.worlds, seed=0, nthread=args.nthread, backend="warp", device=device,
               array_backend="torch")
    envs = {"this_tree": VTDexEnv(task, EnvConfig(**cfg)),
            "baseline": old_base.VTDexEnv(old_task, old_base.EnvConfig(**cfg))}
    tdev = envs["this_tree"].sim.qpos.device
    acts = torch.as_tensor(_actions(args.worlds, envs["this_tree"].num_actions, args.steps + 1), device=tdev)
    for env in envs.values():
        env.reset(seed=0)
        env.progress_buf[:] = torch.arange(args.worlds, device=tdev) % args.reset_episode  # staggered episodes
    resets = []
    env = envs["this_tree"]
    for a in acts[:args.reset_episode]:
        *_, info = env.step(a)
        resets.append(len(info["episode"]["ids"]) if "episode" in info else 0)

    def sync():
        if tdev.type == "cuda":
            torch.cuda.synchronize(tdev)

    res = interleaved({k: (e, acts, sync) for k, e in envs.items()}, args.rounds)
    # the reset of one step's finished worlds alone (`_reset_envs`: the baseline's takes host ids, this tree's
    # the device index tensor the step hands it), interleaved, median over rounds of 20 calls
    n = max(1, args.worlds // args.reset_episode)
    ids = {"this_tree": torch.arange(n, device=tdev) * args.reset_episode,
           "baseline": np.arange(n) * args.reset_episode}

    def per_call_us(call):  # median-ready lists: microseconds per call of call(env, ids), 20 calls a round
        times = {k: [] for k in envs}
        for _ in range(args.rounds):
            for k, e in envs.items():
                sync()
                t0 = time.perf_counter()
                for _ in range(20):
                    call(k, e, ids[k])
                sync()
                times[k].append(1e6 * (time.perf_counter() - t0) / 20)
        return times

    per_reset = per_call_us(lambda k, e, i: e._reset_envs(i))
    # the reset's state writes without the forward: this tree's `_reset_sim_rows` on the device; the baseline's
    # on its host stage plus the upload of those rows (its `_reset_envs_device` less the forward)
    def old_writes(e, i):
        sim = e.sim
        e.sim = sim.host_stage
        try:
            e._reset_sim_rows(i)
        finally:
            e.sim = sim
        sim.upload(i)

    writes = {"this_tree": lambda e, i: e._reset_sim_rows(i), "baseline": old_writes}
    per_write = per_call_us(lambda k, e, i: writes[k](e, i))
    out = {"task": args.task, "device": device, "worlds": args.worlds, "episode_length": args.reset_episode,
           "us_per_reset_writes": {k: round(statistics.median(v), 1) for k, v in per_write.items()},
           "resets_per_step": statistics.mean(resets), "steps": args.steps, "baseline": args.reset_baseline,
           "env_steps_per_s": res, "this_over_baseline": res["this_tree"]["median"] / res["baseline"]["median"],
           "us_per_reset_of_one_step": {k: round(statistics.median(v), 1) for k, v in per_reset.items()}}
    for env in envs.values():
        env.close()
    return out


def baseline_package(rev: str, dest: Path) -> str:
    """Export `src/vtdexmanip` at git revision `rev` into `dest` as package ``vtdexmanip_<rev>``; its name."""
    tar = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "src/vtdexmanip"], check=True,
                         capture_output=True).stdout
    with tarfile.open(fileobj=io.BytesIO(tar)) as t:
        t.extractall(dest, filter="data")
    name = f"vtdexmanip_{rev}".replace("-", "_").replace(".", "_")
    (dest / "src" / "vtdexmanip").rename(dest / name)
    sys.path.insert(0, str(dest))
    return name


def cpu_path(args, tmp: Path) -> dict:
    name = baseline_package(args.baseline, tmp)
    old_base = importlib.import_module(f"{name}.tasks.base")
    task = make_task(args.task)
    module = type(task).__module__.rsplit(".", 1)[1]  # not the baseline's registry: it imports absolute names
    old_task = getattr(importlib.import_module(f"{name}.tasks.{module}"), type(task).__name__)
    cfg = dict(num_envs=args.cpu_envs, seed=0, nthread=args.nthread)
    new = VTDexEnv(task, EnvConfig(**cfg))
    old = old_base.VTDexEnv(old_task(), old_base.EnvConfig(**cfg))
    for env in (new, old):
        env.reset(seed=0)
    acts = _actions(args.cpu_envs, new.num_actions, args.cpu_steps + 1)
    # same code path, same results: both envs must still agree bit for bit after the timed steps
    res = interleaved({"this_tree": (new, acts, lambda: None), "baseline": (old, acts, lambda: None)}, args.rounds)
    same = np.array_equal(new.sim.qpos, old.sim.qpos) and np.array_equal(new.sim["sensordata"], old.sim["sensordata"])
    out = {"task": args.task, "backend": "cpu", "envs": args.cpu_envs, "steps": args.cpu_steps,
           "baseline": args.baseline, "env_steps_per_s": res, "state_bit_identical": bool(same),
           "this_over_baseline": res["this_tree"]["median"] / res["baseline"]["median"]}
    new.close()
    old.close()
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="bottle_cap", help="registry name of the task (every task has a torch mode)")
    p.add_argument("--device", default="cpu", help="Warp device of the warp comparison (cpu, cuda:0)")
    p.add_argument("--worlds", type=int, default=64)
    p.add_argument("--steps", type=int, default=30, help="timed policy steps per warp measurement")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--nthread", type=int, default=1)
    p.add_argument("--camera", default=None, choices=["ego", "arm", "third"],
                   help="camera observations in the warp comparison (warp renderer; default: none)")
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument("--baseline", default="15b82e4", help="git revision of the cpu comparison's baseline")
    p.add_argument("--cpu-envs", type=int, default=64)
    p.add_argument("--cpu-steps", type=int, default=200)
    p.add_argument("--skip-cpu", action="store_true")
    p.add_argument("--skip-warp", action="store_true")
    p.add_argument("--reset-baseline", default=None,
                   help="git revision whose torch mode reset on the host (0011fe3): run the resets comparison")
    p.add_argument("--reset-episode", type=int, default=4, help="episode length of the resets comparison")
    args = p.parse_args(argv)
    out = {"host": platform.processor() or platform.machine(), "cores": os.cpu_count(),
           "omp_num_threads": os.environ.get("OMP_NUM_THREADS"), "loadavg_before": os.getloadavg()}
    with contextlib.redirect_stdout(sys.stderr):  # Warp's kernel-load lines: stdout holds only the JSON
        if not args.skip_warp:
            out["warp"] = warp_modes(args)
        if args.reset_baseline:
            with tempfile.TemporaryDirectory() as tmp:
                out["resets"] = reset_path(args, Path(tmp))
        if not args.skip_cpu:
            with tempfile.TemporaryDirectory() as tmp:
                out["cpu"] = cpu_path(args, Path(tmp))
    out["loadavg_after"] = os.getloadavg()
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
