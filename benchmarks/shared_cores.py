"""Two trainings side by side: how much slower is each than the same training alone?

Every grid runs trainings next to each other, and torch's intra-op threads (and OpenMP threads that
spin while waiting) can make a run many times slower when another run shares the cores. For each
thread setting this runs one `vtdex train` alone ("quiet"), then two identical ones at once
("shared"), all in this invocation, and prints the mean PPO iteration time of each and the ratio
quiet / shared (1 = no slowdown; 0.5 = what two runs on a fair share of the cores would give).

    python benchmarks/shared_cores.py [--task bottle_cap] [--method t] [--envs 64] [--iterations 12] [--json]

Settings measured:
  default      the CLI's defaults (`--threads 0 --torch-threads 0`)
  legacy       every library at its own default: all cores for physics, torch's intra-op default,
               OpenMP's default wait policy (active spinning) — the settings before issue 9
  one-thread   `--threads 1 --torch-threads 1`
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

SETTINGS = {
    "default": ([], {}),
    "legacy": (["--threads", "0", "--torch-threads", "0"], {"VTDEX_LEGACY_THREADS": "1"}),
    "one-thread": (["--threads", "1", "--torch-threads", "1"], {}),
}


def _cmd(out: str, a, extra: list[str]) -> list[str]:
    return [sys.executable, "-m", "vtdexmanip.cli", "train", "--task", a.task, "--method", a.method,
            "--num-envs", str(a.envs), "--iterations", str(a.iterations), "--out", out, "--quiet", *extra]


def _iteration_time(out: str, skip: int = 2) -> float:
    rows = [json.loads(x) for x in open(os.path.join(out, "history.jsonl")) if x.strip()]
    rows = rows[skip:] or rows
    return sum(r["collect_s"] + r["learn_s"] for r in rows) / len(rows)


def measure(name: str, a, root: str) -> dict:
    extra, env_add = SETTINGS[name]
    env = {**os.environ, **env_add}
    if name == "legacy":
        env.pop("OMP_NUM_THREADS", None)
        env.pop("OMP_WAIT_POLICY", None)
    quiet_out = os.path.join(root, f"{name}_quiet")
    subprocess.run(_cmd(quiet_out, a, extra), env=env, check=True, stdout=subprocess.DEVNULL)
    quiet = _iteration_time(quiet_out)
    outs = [os.path.join(root, f"{name}_shared{i}") for i in range(2)]
    procs = [subprocess.Popen(_cmd(o, a, extra), env=env, stdout=subprocess.DEVNULL) for o in outs]
    for p in procs:
        if p.wait() != 0:
            raise RuntimeError(f"{name}: a shared run failed (exit {p.returncode})")
    shared = [_iteration_time(o) for o in outs]
    return {"setting": name, "quiet_iteration_s": round(quiet, 3),
            "shared_iteration_s": [round(s, 3) for s in shared],
            "ratio_quiet_over_shared": [round(quiet / s, 3) for s in shared]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="bottle_cap")
    p.add_argument("--method", default="t")
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--iterations", type=int, default=12)
    p.add_argument("--settings", nargs="+", default=list(SETTINGS), choices=list(SETTINGS))
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    results = []
    with tempfile.TemporaryDirectory() as root:
        for name in a.settings:
            t0 = time.perf_counter()
            results.append(measure(name, a, root))
            results[-1]["wall_s"] = round(time.perf_counter() - t0, 1)
    if a.json:
        print(json.dumps({"cores": os.cpu_count(), "results": results}, indent=2))
        return
    print(f"{a.task}/{a.method}, {a.envs} envs, {a.iterations} iterations per run, {os.cpu_count()} cores")
    for r in results:
        print(f"  {r['setting']:>10}: quiet {r['quiet_iteration_s']:.2f} s/iteration, shared "
              f"{', '.join(f'{s:.2f}' for s in r['shared_iteration_s'])} s -> ratio "
              f"{', '.join(f'{x:.2f}' for x in r['ratio_quiet_over_shared'])}")


if __name__ == "__main__":
    main()
