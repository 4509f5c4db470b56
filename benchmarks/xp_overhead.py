"""Cost of the array-namespace layer (vtdexmanip.xp) on the CPU (numpy) path, as ratios in one process.

Issue 13 asks that making the task code device-agnostic keep the CPU path at >= 0.9x its env steps/s.
This times, in the same process and interleaved (A, B, A, B, ... so that load on shared cores hits both):

* each ported function on numpy inputs of an env batch's size: today's version against the version at
  `--baseline` (a git revision from before the port; its functions are read with ``git show`` and compiled
  here), reported as ``speed_ratio`` = baseline time / today's time;
* the same functions on float64 CPU tensors (``torch_cpu_us``: what "torch ops throughout" would cost
  the CPU back end, whose state is numpy);
* the dispatch alone (`namespace(x)`, `namespace(x, y)`) next to a function body;
* full `VTDexEnv.step` env steps/s of the default task built with `vtdexmanip.envs.make_vec`, once with
  today's functions and once with the baseline's patched in everywhere the package refers to them.

    OMP_NUM_THREADS=1 python benchmarks/xp_overhead.py [--baseline 4a9fff9] [--envs 64] [--nthread 1]

Prints one JSON object. It also checks that both versions give bit-identical numpy results.
"""

from __future__ import annotations

import __future__
import argparse
import ast
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

import vtdexmanip  # noqa: F401  (sets MUJOCO_GL)
from vtdexmanip import tactile
from vtdexmanip.envs import make_vec
from vtdexmanip.sim import quat
from vtdexmanip.tasks import base, bottle_cap, common, faucet, table_reorient
from vtdexmanip.xp import namespace

ROOT = Path(__file__).resolve().parents[1]

# file -> names ported to the namespace layer (module-level functions and the tactile model class)
PORTED = {
    "src/vtdexmanip/sim/quat.py": (quat, ["quat_mul", "quat_conj", "quat_rotate", "quat_rotate_inverse", "yaw_quat",
                                         "rotation_distance", "tilt_cos"]),
    "src/vtdexmanip/tactile.py": (tactile, ["force_to_voltage", "voltage_to_force", "TactileModel"]),
    "src/vtdexmanip/tasks/common.py": (common, ["angle_term", "tip_height_term", "distance_term", "spin_term",
                                               "world_angular_velocity"]),
    "src/vtdexmanip/tasks/base.py": (base, ["action_term", "success_term"]),
    "src/vtdexmanip/tasks/table_reorient.py": (table_reorient, ["rotation_term"]),
    "src/vtdexmanip/tasks/bottle_cap.py": (bottle_cap, ["velocity_term"]),
    "src/vtdexmanip/tasks/faucet.py": (faucet, ["velocity_term"]),
}


def key(path: str, name: str) -> str:
    """A ported name, qualified by its file's stem where two files define it (``bottle_cap.velocity_term``)."""
    dup = sum(name in names for _, names in PORTED.values()) > 1
    return f"{Path(path).stem}.{name}" if dup else name


def today_objects() -> dict[str, object]:
    return {key(path, name): getattr(module, name) for path, (module, names) in PORTED.items() for name in names}


def baseline_objects(rev: str) -> dict[str, object]:
    """The ported names as defined at git revision `rev`, compiled from that revision's source.

    Only the named definitions are taken (plus the module constants they read); they are executed in a
    namespace holding numpy and today's module globals, so that anything else they call is today's.
    """
    out = {}
    for path, (module, names) in PORTED.items():
        src = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:{path}"], check=True, capture_output=True,
                             text=True).stdout
        tree = ast.parse(src)
        keep = [node for node in tree.body
                if (isinstance(node, (ast.FunctionDef, ast.ClassDef)) and node.name in names)
                or (isinstance(node, ast.Assign) and all(isinstance(t, (ast.Name, ast.Tuple)) for t in node.targets)
                    and isinstance(node.value, (ast.Constant, ast.Tuple)))]
        glob = dict(vars(module))
        glob["np"] = np
        code = compile(ast.Module(body=keep, type_ignores=[]), f"{rev}:{path}", "exec",
                       flags=__future__.annotations.compiler_flag, dont_inherit=True)
        exec(code, glob)
        if "world_angular_velocity" in names:  # it calls quat_rotate: the baseline's, not today's
            glob["quat_rotate"] = out["quat_rotate"]
        for name in names:
            out[key(path, name)] = glob[name]
    return out


def unit_quats(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def function_cases(n: int, rng) -> dict[str, tuple]:
    """name -> (arguments, callable(fns, *args)) on numpy inputs the size of an n-env batch."""
    q1, q2, v = unit_quats(rng, n), unit_quats(rng, n), rng.normal(size=(n, 3))
    f = np.abs(rng.normal(0.02, 0.05, size=(n, 20)))
    cases = {
        "quat_mul": ((q1, q2), lambda F, a, b: F["quat_mul"](a, b)),
        "quat_conj": ((q1,), lambda F, a: F["quat_conj"](a)),
        "quat_rotate": ((q1, v), lambda F, a, b: F["quat_rotate"](a, b)),
        "quat_rotate_inverse": ((q1, v), lambda F, a, b: F["quat_rotate_inverse"](a, b)),
        "yaw_quat": ((v[:, 0],), lambda F, a: F["yaw_quat"](a)),
        "rotation_distance": ((q1, q2), lambda F, a, b: F["rotation_distance"](a, b)),
        "tilt_cos": ((q1,), lambda F, a: F["tilt_cos"](a)),
        "world_angular_velocity": ((q1, v), lambda F, a, b: F["world_angular_velocity"](a, b)),
        "force_to_voltage": ((f,), lambda F, a: F["force_to_voltage"](a)),
        "voltage_to_force": ((f + 0.03,), lambda F, a: F["voltage_to_force"](a)),
        "angle_term": ((v[:, 0] * 4,), lambda F, a: F["angle_term"](a, 7.0)),
        "tip_height_term": ((rng.uniform(0.3, 0.6, (n, 5)), rng.uniform(0.3, 0.6, n)),
                            lambda F, a, b: F["tip_height_term"](a, b)),
        "distance_term": ((np.abs(v[:, 0]),), lambda F, a: F["distance_term"](a)),
        "spin_term": ((v[:, 1] * 10,), lambda F, a: F["spin_term"](a, 10.0)),
        "action_term": ((rng.uniform(-1, 1, (n, 20)),), lambda F, a: F["action_term"](a)),
        "success_term": ((rng.random(n) > 0.5,), lambda F, a: F["success_term"](a)),
        "rotation_term": ((v[:, 2],), lambda F, a: F["rotation_term"](a, 0.1)),
        "bottle_cap.velocity_term": ((v[:, 0] * 8, rng.random((n, 20)) > 0.97),
                                     lambda F, a, b: F["bottle_cap.velocity_term"](a, b, 10.0, True)),
        "faucet.velocity_term": ((v[:, 1] * 12,), lambda F, a: F["faucet.velocity_term"](a, 10.0)),
    }
    for label, cfg in (("tactile_bits", tactile.TactileConfig(noise_std=0.01)),
                       ("tactile_bits_hysteresis", tactile.TactileConfig(noise_std=0.01, hysteresis=(0.01, 0.03)))):
        models = {}

        def bits(F, a, cfg=cfg, models=models):
            cls, host = F["TactileModel"], isinstance(a, np.ndarray)
            if (cls, host) not in models:
                rng = np.random.default_rng(0) if host else torch.Generator().manual_seed(0)
                models[cls, host] = cls(n, 20, cfg, rng=rng)
            return models[cls, host].bits(a)
        cases[label] = ((f,), bits)
    return cases


def per_call_us(fn, args, calls: int) -> float:
    t0 = time.perf_counter()
    for _ in range(calls):
        fn(*args)
    return (time.perf_counter() - t0) / calls * 1e6


def time_functions(today: dict, old: dict, n: int, rounds: int, calls: int) -> tuple[dict, bool]:
    """Per-call times of today's numpy path, the baseline's, and today's functions on float64 CPU tensors
    (the other design the issue names: torch ops throughout, numpy state wrapped by torch.from_numpy)."""
    rng = np.random.default_rng(0)
    results, identical = {}, True
    for name, (args, call) in function_cases(n, rng).items():
        a = call(today, *args)
        b = call(old, *args)
        identical &= bool(type(a) is type(b) and a.dtype == b.dtype and a.tobytes() == b.tobytes())
        targs = tuple(torch.from_numpy(x) for x in args)
        t_new, t_old, t_torch = [], [], []
        with torch.no_grad():
            call(today, *targs)
            for _ in range(rounds):  # interleaved
                t_new.append(per_call_us(lambda *x: call(today, *x), args, calls))
                t_old.append(per_call_us(lambda *x: call(old, *x), args, calls))
                t_torch.append(per_call_us(lambda *x: call(today, *x), targs, calls))
        new, base_, tt = statistics.median(t_new), statistics.median(t_old), statistics.median(t_torch)
        results[name] = {"today_us": round(new, 3), "baseline_us": round(base_, 3),
                         "speed_ratio": round(base_ / new, 3),
                         "torch_cpu_us": round(tt, 3)}
    return results, identical


def time_dispatch(n: int, rounds: int, calls: int) -> dict:
    x, y = np.zeros((n, 4)), np.zeros((n, 3))
    one = statistics.median(per_call_us(namespace, (x,), calls) for _ in range(rounds))
    two = statistics.median(per_call_us(namespace, (x, y), calls) for _ in range(rounds))
    body = statistics.median(per_call_us(quat.quat_mul, (x, x), calls) for _ in range(rounds))
    return {"namespace_1_arg_us": round(one, 3), "namespace_2_args_us": round(two, 3),
            "quat_mul_us": round(body, 3), "dispatch_share_of_quat_mul": round(two / body, 4)}


def patch_everywhere(mapping: dict[int, object]) -> list[tuple[object, str, object]]:
    """Point every vtdexmanip module attribute that is one of today's ported objects at its replacement."""
    undo = []
    for name, module in list(sys.modules.items()):
        if not (name == "vtdexmanip" or name.startswith("vtdexmanip.")) or module is None:
            continue
        for attr, value in list(vars(module).items()):
            new = mapping.get(id(value))
            if new is not None:
                undo.append((module, attr, value))
                setattr(module, attr, new)
    return undo


def env_rates(task: str, n: int, nthread: int, today: dict, old: dict, blocks: int, steps: int) -> dict:
    env = make_vec(task, num_envs=n, nthread=nthread, seed=0)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(steps, n, env.num_actions))
    to_old = {id(today[k]): old[k] for k in today}
    rates = {"today": [], "baseline": []}
    patched = []

    def run(which: str) -> None:
        undo = patch_everywhere(to_old) if which == "baseline" else []
        patched.append(len(undo))
        old_cls = env.tactile_model.__class__
        if which == "baseline":
            env.tactile_model.__class__ = old["TactileModel"]
        try:
            env.step(actions[0])
            t0 = time.perf_counter()
            for i in range(steps):
                env.step(actions[i])
            rates[which].append(steps * n / (time.perf_counter() - t0))
        finally:
            env.tactile_model.__class__ = old_cls
            for module, attr, value in undo:
                setattr(module, attr, value)

    for _ in range(blocks):
        run("today")
        run("baseline")
    env.close()
    today_rate, base_rate = statistics.median(rates["today"]), statistics.median(rates["baseline"])
    return {"task": task, "num_envs": n, "nthread": nthread, "blocks": blocks, "steps_per_block": steps,
            "today_env_steps_per_s": round(today_rate, 1), "baseline_env_steps_per_s": round(base_rate, 1),
            "ratio_today_over_baseline": round(today_rate / base_rate, 4),
            "module_attributes_patched_for_baseline": max(patched)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--baseline", default="4a9fff9", help="git revision with the numpy-only functions")
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--nthread", type=int, default=1)
    p.add_argument("--task", default="bottle_cap")
    p.add_argument("--rounds", type=int, default=7)
    p.add_argument("--calls", type=int, default=2000)
    p.add_argument("--blocks", type=int, default=10)
    p.add_argument("--steps", type=int, default=100)
    args = p.parse_args()
    torch.set_num_threads(1)

    old = baseline_objects(args.baseline)
    today = today_objects()
    functions, identical = time_functions(today, old, args.envs, args.rounds, args.calls)
    out = {
        "baseline": args.baseline,
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
        "numpy_results_bit_identical": identical,
        "dispatch": time_dispatch(args.envs, args.rounds, args.calls),
        "functions": functions,
        "min_function_speed_ratio": min(r["speed_ratio"] for r in functions.values()),
        "sum_today_us": round(sum(r["today_us"] for r in functions.values()), 2),
        "sum_baseline_us": round(sum(r["baseline_us"] for r in functions.values()), 2),
        "sum_torch_cpu_us": round(sum(r["torch_cpu_us"] for r in functions.values()), 2),
        "env_step": env_rates(args.task, args.envs, args.nthread, today, old, args.blocks, args.steps),
    }
    # one env step (all envs) in microseconds, for scale against the sums above
    out["env_step"]["today_step_us"] = round(args.envs / out["env_step"]["today_env_steps_per_s"] * 1e6, 1)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
