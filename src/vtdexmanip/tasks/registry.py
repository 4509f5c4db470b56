"""Task registry: command-line ids, Gymnasium ids and constructors.

Tasks are imported lazily from their own modules under `tasks/`.
"""

from __future__ import annotations

import importlib
import math

from .contract import Task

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


def make_task(name: str, config=None, overrides: dict | None = None) -> Task:
    """The task `name`; `overrides` (``{field: value}``, values may be strings from the command line)
    replace fields of its default config (`task_config_with`)."""
    if overrides:
        if config is not None:
            raise ValueError("give a task config or overrides of the default one, not both")
        config = task_config_with(name, overrides)
    return get_task_class(name)(config)


def task_config_with(name: str, overrides: dict):
    """The default config of task `name` with `overrides` applied; each value is converted to the type of
    the field's default (``"2"`` -> 2.0 for a float field); ``"FIELD.ENTRY"`` sets one entry of a dict field
    (``reward_scales.distance`` -> 50.0) and keeps the others. Unknown fields and unconvertible values are a
    ValueError naming the task's fields."""
    import dataclasses

    base = get_task_class(name).default_config()
    fields = {f.name: getattr(base, f.name) for f in dataclasses.fields(base)}
    values = {}
    for key, value in overrides.items():
        if "." in key:  # one entry of a dict field, e.g. reward_scales.distance=50
            field_name, entry = key.split(".", 1)
            table = fields.get(field_name)
            if not isinstance(table, dict):
                dicts = [k for k, v in fields.items() if isinstance(v, dict)]
                raise ValueError(f"task {name!r}: {key!r} names an entry of {field_name!r}, which is not a dict field "
                                 f"of its config; its dict fields: {', '.join(dicts) or 'none'}")
            if entry not in table:
                raise ValueError(f"task {name!r}: {field_name} has no entry {entry!r}; its entries: {', '.join(table)}")
            try:
                number = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"task {name!r}: {key}={value!r} is not a number (default {table[entry]!r})") from None
            if not math.isfinite(number):
                raise ValueError(f"task {name!r}: {key}={value!r} must be finite")
            values[field_name] = {**values.get(field_name, table), entry: number}
            continue
        if key not in fields:
            import difflib

            close = difflib.get_close_matches(key, list(fields), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ValueError(f"task {name!r} has no config field {key!r}{hint}; its fields: {', '.join(fields)}")
        default = fields[key]
        try:
            if isinstance(default, bool):
                if isinstance(value, str) and value.lower() not in ("true", "false"):
                    raise ValueError
                values[key] = value if isinstance(value, bool) else value.lower() == "true"
            elif isinstance(default, (int, float)):
                values[key] = type(default)(float(value)) if isinstance(default, float) else int(value)
            elif isinstance(default, str):
                values[key] = str(value)
            elif isinstance(default, tuple) and all(isinstance(v, (int, float)) for v in default):
                items = value.split(",") if isinstance(value, str) else list(value)
                if len(items) != len(default):
                    raise ValueError
                values[key] = tuple(float(v) for v in items)
                if not all(math.isfinite(v) for v in values[key]):
                    raise ValueError
            else:
                raise TypeError
        except (TypeError, ValueError):
            raise ValueError(f"task {name!r}: {key}={value!r} is not a {type(default).__name__} "
                             f"(default {default!r})") from None
    return dataclasses.replace(base, **values)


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
