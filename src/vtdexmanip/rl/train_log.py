"""Training progress: TensorBoard tag names, the rich progress bar and plain log lines for files and pipes."""

from __future__ import annotations

import time


def tb_name(key: str) -> str:
    mapping = {"success_rate": "Train/success_rate", "mean_return": "Train/mean_return",
               "mean_progress_max": "Train/mean_max_progress", "mean_reward": "Train/mean_reward"}
    if key in mapping:
        return mapping[key]
    if key.startswith("reward_terms/"):
        return "Reward/" + key.split("/", 1)[1]
    if key.startswith("loss/"):
        return "Loss/" + key.split("/", 1)[1]
    return "Perf/" + key


def write_history_row(writer, history_path: str, row: dict) -> None:
    """One iteration's row: every number to TensorBoard (step = row["iteration"]), the row to history.jsonl."""
    import json

    for key, value in row.items():
        if key != "iteration" and isinstance(value, (int, float)):
            writer.add_scalar(tb_name(key), value, row["iteration"])
    with open(history_path, "a") as fh:
        fh.write(json.dumps(row) + "\n")


def history_rows_until(history_path: str, iteration: int) -> list[dict]:
    """The rows of history.jsonl up to `iteration` (later ones belong to a run that was not saved, or to a
    checkpoint after the one published); a half-written last line of a killed run is dropped."""
    import json

    kept = []
    with open(history_path) as fh:
        for line in fh:
            try:
                row = json.loads(line)
            except ValueError:
                continue
            if row["iteration"] <= iteration:
                kept.append(row)
    return kept


def describe_row(cfg, row: dict) -> str:
    sr = row["success_rate"]
    pm = row["mean_progress_max"]
    ret = row["mean_return"]
    return (f"{cfg.task}/{cfg.method} ret {ret if ret is None else f'{ret:7.1f}'} "
            f"succ {sr if sr is None else f'{sr:.2f}'} max {pm if pm is None else f'{pm:.2f}'}")


def progress_bar(quiet: bool):
    if quiet:
        return None
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    TimeRemainingColumn())


LOG_EVERY = 10
"""Without a terminal, print a summary line at least every this many iterations ..."""
LOG_SECONDS = 30.0
"""... or this many seconds, whichever comes first."""


class PlainLog:
    """One flushed plain line per ``LOG_EVERY`` iterations or ``LOG_SECONDS`` (for log files and pipes)."""

    def __init__(self, trainer, total: int):
        self.trainer, self.total = trainer, total
        self.t = time.time()
        self.it = trainer.iteration
        self.first = True

    def row(self, row: dict, last: bool = False) -> None:
        now = time.time()
        it = row["iteration"]
        if not (self.first or last or it - self.it >= LOG_EVERY or now - self.t >= LOG_SECONDS):
            return
        steps = (it - self.it) * self.trainer.preset.num_steps_per_env * self.trainer.env.num_envs
        rate = steps / max(now - self.t, 1e-9)
        fmt = lambda v: "-" if v is None else f"{v:.2f}"  # noqa: E731
        cfg = self.trainer.config
        print(f"{cfg.task}/{cfg.method} iteration {it}/{self.total} | env steps {row['env_steps']} | "
              f"mean reward {row['mean_reward']:.4f} | success {fmt(row['success_rate'])} | "
              f"max progress {fmt(row['mean_progress_max'])} | {rate:.0f} steps/s", flush=True)
        self.t, self.it, self.first = now, it, False
