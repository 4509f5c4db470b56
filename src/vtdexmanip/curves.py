"""Learning curves of training runs: CSV per run and one PNG per task (`vtdex curves RUN... --out DIR`).

A run's ``history.jsonl`` has one row per PPO iteration; the curve is the rolling training success
(the last 200 finished episodes, as the original logs it) and the mean per-episode maximum task
progress against env steps. Deterministic success on seen and unseen objects, when the run folder
has an ``eval.json``, is marked at the run's final step.
"""

from __future__ import annotations

import csv
import io
import json
import os

COLUMNS = ("iteration", "env_steps", "success_rate", "mean_progress_max", "mean_return", "mean_reward")


def read_history(run_dir: str) -> list[dict]:
    path = os.path.join(run_dir, "history.jsonl")
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path} not found: {run_dir} is not a training run folder")
    rows = []
    with open(path) as fh:
        for line in fh:
            line = line.strip()
            if line:
                try:
                    rows.append(json.loads(line))
                except ValueError:  # a line cut short by a kill
                    continue
    return rows


def run_label(run_dir: str) -> tuple[str, str]:
    with open(os.path.join(run_dir, "config.json")) as fh:
        run = json.load(fh)["run"]
    return run["task"], run["method"]


def write_curves(run_dirs: list[str], out_dir: str) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .atomic import atomic_write_bytes

    os.makedirs(out_dir, exist_ok=True)
    written = []
    by_task: dict[str, list] = {}
    for run in run_dirs:
        task, method = run_label(run)
        rows = read_history(run)
        buf = io.StringIO()
        w = csv.writer(buf)
        w.writerow(COLUMNS)
        for r in rows:
            w.writerow([r.get(c) if r.get(c) is not None else "" for c in COLUMNS])
        path = os.path.join(out_dir, f"{task}_{method}.csv")
        atomic_write_bytes(path, buf.getvalue().encode())
        written.append(path)
        ev = None
        if os.path.exists(os.path.join(run, "eval.json")):
            with open(os.path.join(run, "eval.json")) as fh:
                ev = json.load(fh)
        by_task.setdefault(task, []).append((method, rows, ev))
    for task, runs in by_task.items():
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
        for method, rows, ev in runs:
            steps = [r["env_steps"] / 1e6 for r in rows]
            succ = [r["success_rate"] if r["success_rate"] is not None else 0.0 for r in rows]
            prog = [r["mean_progress_max"] if r["mean_progress_max"] is not None else 0.0 for r in rows]
            line, = axes[0].plot(steps, succ, label=f"{method} (training, rolling 200 episodes)")
            axes[1].plot(steps, prog, color=line.get_color(), label=method)
            if ev is not None:
                for split, marker in (("seen", "o"), ("unseen", "s")):
                    if split in ev["splits"]:
                        axes[0].plot([steps[-1]], [ev["splits"][split]["success_rate"]], marker, color=line.get_color(),
                                     label=f"{method} eval {split}")
        axes[0].set(xlabel="env steps (M)", ylabel="success", ylim=(-0.02, 1.02), title=f"{task}: success")
        axes[1].set(xlabel="env steps (M)", ylabel="mean per-episode max progress", title=f"{task}: progress")
        axes[0].legend(fontsize=7)
        axes[1].legend(fontsize=7)
        fig.tight_layout()
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110)
        plt.close(fig)
        path = os.path.join(out_dir, f"{task}.png")
        atomic_write_bytes(path, buf.getvalue())
        written.append(path)
    return written
