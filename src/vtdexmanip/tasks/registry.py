"""Task registry: command-line ids, Gymnasium ids and constructors.

Tasks are imported lazily from their own modules under `tasks/`.
"""

from __future__ import annotations

import importlib

from .base import Task

TASK_MODULES: dict[str, str] = {
    "bottle_cap": "vtdexmanip.tasks.bottle_cap:BottleCapTask",
    "faucet": "vtdexmanip.tasks.faucet:FaucetTask",
    "lever": "vtdexmanip.tasks.lever:LeverTask",
    "table_reorient": "vtdexmanip.tasks.table_reorient:TableReorientTask",
    "inhand_reorient": "vtdexmanip.tasks.inhand_reorient:InHandReorientTask",
    "handover": "vtdexmanip.tasks.handover:HandoverTask",
}


def _load(name: str) -> type[Task] | None:
    module, cls = TASK_MODULES[name].split(":")
    try:
        return getattr(importlib.import_module(module), cls)
    except ModuleNotFoundError as err:
        if err.name == module:
            return None  # not part of this version
        raise


def available_tasks() -> dict[str, type[Task]]:
    out = {}
    for name in TASK_MODULES:
        cls = _load(name)
        if cls is not None:
            out[name] = cls
    return out


def get_task_class(name: str) -> type[Task]:
    tasks = available_tasks()
    if name not in tasks:
        import difflib

        close = difflib.get_close_matches(name, list(tasks), n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise ValueError(f"unknown task {name!r}; available tasks: {', '.join(tasks)}.{hint}")
    return tasks[name]


def make_task(name: str, config=None) -> Task:
    return get_task_class(name)(config)


def task_table() -> list[dict]:
    rows = []
    for name, cls in available_tasks().items():
        task = cls()
        rows.append({
            "task": name, "gym_id": cls.gym_id, "title": cls.title, "episode_length": cls.episode_length,
            "action_dim": 20 * len(cls.hand_prefixes), "seen": task.object_names("seen"),
            "unseen": task.object_names("unseen"),
        })
    return rows
