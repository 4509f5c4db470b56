"""Learning curves of training runs: CSV per run and one PNG per task (`vtdex curves RUN... --out DIR`).

A run's ``history.jsonl`` has one row per PPO iteration; the curve is the rolling training success
(the last 200 finished episodes, as the original logs it) and the mean per-episode maximum task
progress against env steps. Deterministic success on seen and unseen objects, when the run folder
has an ``eval.json``, is marked at the run's final step.

An input may also be a CSV this module wrote (``<task>_<method>.csv``), so that a figure is redrawn from the
committed curves after the run folders are gone; ``evals_dir`` (``--evals DIR``) supplies the evaluation
markers as ``DIR/<task>_<method>.json`` for inputs without an ``eval.json``.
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


def csv_label(path: str) -> tuple[str, str]:
    """(task, method) of a curve CSV named ``<task>_<method>.csv`` (the longest task name that prefixes it)."""
    from .tasks.registry import TASK_MODULES

    stem = os.path.basename(path)[:-len(".csv")]
    tasks = sorted((t for t in TASK_MODULES if stem.startswith(t + "_") and len(stem) > len(t) + 1), key=len)
    if not tasks:
        raise ValueError(f"{path}: a curve CSV is named <task>_<method>.csv with a task of {sorted(TASK_MODULES)}")
    return tasks[-1], stem[len(tasks[-1]) + 1:]


def read_curve_csv(path: str) -> list[dict]:
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        if reader.fieldnames is None or list(reader.fieldnames[:2]) != list(COLUMNS[:2]):
            raise ValueError(f"{path} is not a curve CSV of `vtdex curves` (its header is not {','.join(COLUMNS)})")
        rows = []
        for r in reader:
            row = {c: (float(r[c]) if r.get(c) not in (None, "") else None) for c in COLUMNS}
            row["iteration"], row["env_steps"] = int(row["iteration"]), int(row["env_steps"])
            rows.append(row)
    return rows


def run_label(run_dir: str) -> tuple[str, str]:
    with open(os.path.join(run_dir, "config.json")) as fh:
        run = json.load(fh)["run"]
    return run["task"], run["method"]


def write_curves(run_dirs: list[str], out_dir: str, evals_dir: str | None = None) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .atomic import atomic_write_bytes

    os.makedirs(out_dir, exist_ok=True)
    written = []
    by_task: dict[str, list] = {}
    inputs = []
    for run in run_dirs:  # everything is read before anything is written (an input CSV may be an output)
        if run.endswith(".csv"):
            if not os.path.isfile(run):
                raise FileNotFoundError(f"{run} not found: give a run folder or a curve CSV of `vtdex curves`")
            (task, method), rows, ev_path = csv_label(run), read_curve_csv(run), None
        else:
            (task, method), rows = run_label(run), read_history(run)
            ev_path = os.path.join(run, "eval.json")
        if (ev_path is None or not os.path.exists(ev_path)) and evals_dir:
            ev_path = os.path.join(evals_dir, f"{task}_{method}.json")
        ev = None
        if ev_path is not None and os.path.exists(ev_path):
            with open(ev_path) as fh:
                ev = json.load(fh)
        inputs.append((task, method, rows, ev))
    for task, method, rows, ev in inputs:
        buf = io.StringIO()
        w = csv.writer(buf)
        w.writerow(COLUMNS)
        for r in rows:
            w.writerow([r.get(c) if r.get(c) is not None else "" for c in COLUMNS])
        path = os.path.join(out_dir, f"{task}_{method}.csv")
        atomic_write_bytes(path, buf.getvalue().encode())
        written.append(path)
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
