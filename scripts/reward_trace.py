"""Per-step rewards and reward terms of every task for a fixed seed and action sequence, to prove that a
refactor leaves the rewards unchanged.

    python scripts/reward_trace.py before.npz            # at the old commit (PYTHONPATH=<old tree>/src)
    python scripts/reward_trace.py after.npz             # at the new one
    python scripts/reward_trace.py --compare before.npz after.npz   # exit 1 unless byte-identical

Four envs per task, 620 policy steps of uniform random actions (rng seed 123) after ``reset(seed=7)``; env 0's
joint is pushed past success at steps 40-42 in BottleCap, Faucet and Lever so that the success term fires.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

TASKS = ["bottle_cap", "faucet", "lever", "table_reorient", "inhand_reorient", "handover"]
SUCCESS_JOINT = {"bottle_cap": ("cap_q", 6.05), "faucet": ("handle_q", 6.05), "lever": ("slide_q", 0.16)}


def record(path: str, steps: int) -> None:
    from vtdexmanip.tasks.base import EnvConfig, VTDexEnv
    from vtdexmanip.tasks.registry import make_task

    out = {}
    for name in TASKS:
        task = make_task(name)
        env = VTDexEnv(task, EnvConfig(num_envs=4, seed=0, nthread=1))
        env.reset(seed=7)
        rng = np.random.default_rng(123)
        out[f"{name}/episode_length"] = np.array(env.episode_length)
        rewards, terms, dones = [], {}, []
        for t in range(steps):
            if t in (40, 41, 42) and name in SUCCESS_JOINT:
                attr, value = SUCCESS_JOINT[name]
                env.sim.qpos[0, getattr(task, attr)] = value
            _, r, term, trunc, info = env.step(rng.uniform(-1, 1, size=(env.num_envs, env.num_actions)))
            rewards.append(r)
            dones.append(np.stack([term, trunc]))
            for k, v in info["reward_terms"].items():
                terms.setdefault(k, []).append(np.asarray(v, dtype=np.float64))
        out[f"{name}/reward"] = np.array(rewards)
        out[f"{name}/dones"] = np.array(dones)
        out[f"{name}/term_names"] = np.array(list(terms))
        for k, v in terms.items():
            out[f"{name}/term/{k}"] = np.array(v)
        print(f"{name}: terms {list(terms)}, return {float(np.sum(rewards)):.3f}, {int(np.array(dones).sum())} ends")
        env.close()
    np.savez(path, **out)


def compare(a_path: str, b_path: str) -> int:
    a, b = np.load(a_path), np.load(b_path)
    if sorted(a.files) != sorted(b.files):
        print(f"different arrays: {sorted(set(a.files) ^ set(b.files))}")
        return 1
    bad = [k for k in a.files if a[k].shape != b[k].shape or a[k].tobytes() != b[k].tobytes()]
    n = sum(a[k].size for k in a.files if "/term/" in k or k.endswith("/reward"))
    print(f"{len(a.files)} arrays, {n} reward / term values; not byte-identical: {bad or 'none'}")
    return 1 if bad else 0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", nargs="?")
    p.add_argument("--steps", type=int, default=620)
    p.add_argument("--compare", nargs=2, metavar=("A", "B"))
    a = p.parse_args()
    if a.compare:
        return compare(*a.compare)
    if not a.out:
        p.error("give OUT.npz or --compare A B")
    record(a.out, a.steps)
    return 0


if __name__ == "__main__":
    sys.exit(main())
