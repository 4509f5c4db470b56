"""Task registry: command-line ids, Gymnasium ids and constructors."""

from __future__ import annotations

from .base import Task
from .bottle_cap import BottleCapTask

TASKS: dict[str, type[Task]] = {cls.name: cls for cls in (BottleCapTask,)}


def get_task_class(name: str) -> type[Task]:
    if name not in TASKS:
        import difflib

        close = difflib.get_close_matches(name, list(TASKS), n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise ValueError(f"unknown task {name!r}; available tasks: {', '.join(TASKS)}.{hint}")
    return TASKS[name]


def make_task(name: str, config=None) -> Task:
    return get_task_class(name)(config)


def task_table() -> list[dict]:
    rows = []
    for name, cls in TASKS.items():
        task = cls()
        rows.append({
            "task": name, "gym_id": cls.gym_id, "title": cls.title, "episode_length": cls.episode_length,
            "action_dim": 20 * len(cls.hand_prefixes), "seen": task.object_names("seen"),
            "unseen": task.object_names("unseen"),
        })
    return rows
