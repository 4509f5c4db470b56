"""The runs and cells of a report: run folders read into `RunRecord`s (their results from ``bench.json`` or a
plain ``eval.json``, their properties from ``config.json``), grouped into `Cell`s by task, method, grid variant,
evaluation condition and the run properties the paper's tables vary; seeds share a cell only when their package
version and config hash agree (`bench.report` says the rest)."""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field

from .records import BENCH_FILE, config_hash, read_json

PROPERTY_DEFAULTS = {"protocol": 2, "camera": "ego", "tac_threshold": 0.01, "tac_noise": 0.0, "tac_hysteresis": None, "mask": None,
                     "eval_noise": None, "eval_hysteresis": None, "eval_threshold": None, "eval_mask": None}
"""Run properties that the paper's tables vary, and their values in the paper's main setting."""
SPLITS = ("seen", "unseen")


@dataclass
class RunRecord:
    path: str
    task: str
    method: str
    seed: int
    variant: str
    version: str
    config_hash: str
    config: dict
    props: dict
    results: dict  # condition name -> {"props": {...eval props}, "splits": {split: {success_rate, episodes}}}
    iteration: int | None
    source: str  # bench.json / eval.json / none


@dataclass
class Cell:
    task: str
    method: str
    variant: str
    condition: str
    props: dict
    version: str
    config_hash: str
    runs: list = field(default_factory=list)  # (RunRecord, {split: {...}})
    label: str = ""

    def seeds(self) -> list[int]:
        return sorted(r.seed for r, _ in self.runs)

    def values(self, split: str) -> list[float]:
        return [100.0 * res[split]["success_rate"] for _, res in self.runs if split in res]

    def scores(self, split: str, sampled: bool = False) -> list[float]:
        """Per-seed success rates in [0, 1], sorted by seed (sampled actions: None where not evaluated)."""
        key = "sampled_success_rate" if sampled else "success_rate"
        return [res[split].get(key) for r, res in sorted(self.runs, key=lambda x: x[0].seed) if split in res]

    def stat(self, split: str) -> tuple[float | None, float | None, int]:
        vals = self.values(split)
        if not vals:
            return None, None, 0
        mean = sum(vals) / len(vals)
        std = math.sqrt(sum((v - mean) ** 2 for v in vals) / (len(vals) - 1)) if len(vals) > 1 else None
        return mean, std, len(vals)

    def episodes(self, split: str) -> str:
        eps = sorted({int(res[split]["episodes"]) for _, res in self.runs if split in res})
        if not eps:
            return "-"
        return str(eps[0]) if len(eps) == 1 else f"{eps[0]}-{eps[-1]}"


def _props_of(run_cfg: dict) -> dict:
    tac = run_cfg.get("tactile") or {}
    hyst = tac.get("hysteresis")
    return {"protocol": int(run_cfg.get("protocol", 1)), "camera": run_cfg.get("camera", "ego"), "tac_threshold": float(tac.get("threshold", 0.01)),
            "tac_noise": float(tac.get("noise_std") or 0.0),
            "tac_hysteresis": [float(x) for x in hyst] if hyst else None, "mask": tac.get("mask")}


def _eval_props(overrides: dict) -> dict:
    hyst = overrides.get("tac_hysteresis")
    return {"eval_noise": overrides.get("tac_noise"), "eval_hysteresis": [float(x) for x in hyst] if hyst else None,
            "eval_threshold": overrides.get("tac_threshold"), "eval_mask": overrides.get("mask")}


def find_runs(roots: list[str]) -> tuple[list[RunRecord], list[str]]:
    """Every run folder below `roots`; returns the records and notes on folders that could not be read."""
    records, notes = [], []
    for root in roots:
        if not os.path.isdir(root):
            raise FileNotFoundError(f"{root} is not a folder (give the folder that holds the run folders)")
        for dirpath, dirnames, filenames in os.walk(root):
            dirnames[:] = sorted(d for d in dirnames if d != "checkpoints" and ".old-" not in d)
            if "config.json" not in filenames:
                continue
            dirnames[:] = []  # a run folder holds no runs
            rec = _read_run(dirpath, notes)
            if rec is not None:
                records.append(rec)
    return records, notes


def _read_run(path: str, notes: list[str]) -> RunRecord | None:
    config = read_json(os.path.join(path, "config.json"))
    if not config or "run" not in config:
        notes.append(f"{path}: config.json unreadable or not a training run's; skipped")
        return None
    run = config["run"]
    bench = read_json(os.path.join(path, BENCH_FILE))
    results, iteration, source = {}, None, "none"
    if bench and bench.get("eval"):
        source = BENCH_FILE
        iteration = bench.get("iteration")
        for name, cond in bench["eval"]["conditions"].items():
            results[name] = {"props": _eval_props(cond.get("overrides") or {}), "splits": cond["splits"]}
    else:
        ev = read_json(os.path.join(path, "eval.json"))
        if ev and ev.get("splits"):
            source = "eval.json"
            iteration = ev.get("iteration")
            results["default"] = {"props": _eval_props({}), "splits": {
                sp: {"success_rate": r["success_rate"], "episodes": r["episodes"]}
                for sp, r in ev["splits"].items() if sp in SPLITS}}
    version = (bench or {}).get("version") or "unknown"
    chash = config_hash(config)
    return RunRecord(path=path, task=run["task"], method=run["method"], seed=int(run.get("seed", 0)),
                     variant=(bench or {}).get("variant") or "default", version=version, config_hash=chash,
                     config=config, props=_props_of(run), results=results, iteration=iteration, source=source)


def build_cells(records: list[RunRecord]) -> tuple[list[Cell], list[str]]:
    """Group runs into cells (never across versions or configs); returns the cells and notes."""
    cells: dict[tuple, Cell] = {}
    for rec in records:
        for cname, res in rec.results.items():
            props = {**rec.props, **res["props"]}
            key = (rec.task, rec.method, rec.variant, cname, json.dumps(props, sort_keys=True), rec.version,
                   rec.config_hash)
            cell = cells.get(key)
            if cell is None:
                cell = cells[key] = Cell(rec.task, rec.method, rec.variant, cname, props, rec.version, rec.config_hash)
            cell.runs.append((rec, res["splits"]))
    notes = []
    by_place: dict[tuple, list[Cell]] = {}
    for key, cell in cells.items():
        by_place.setdefault(key[:5], []).append(cell)
    for place, group in by_place.items():
        base = _method_label(group[0])
        if len(group) == 1:
            group[0].label = base
            continue
        diffs = _differences(group)
        for cell, diff in zip(group, diffs):
            cell.label = f"{base} [{diff}]"
        notes.append(f"{place[0]} / {base}: {len(group)} groups of runs differ in code version or config and are "
                     "not averaged together: " + "; ".join(
                         f"[{d}] {', '.join(r.path for r, _ in c.runs)}"
                         for c, d in zip(group, diffs)))
    for cell in cells.values():
        seeds = cell.seeds()
        if len(set(seeds)) != len(seeds):
            notes.append(f"{cell.task} / {cell.label}: seed repeated in one cell ({seeds}): "
                         + ", ".join(r.path for r, _ in cell.runs))
    return sorted(cells.values(), key=lambda c: (c.task, c.method, c.variant, c.condition, c.label)), notes


def _method_label(cell: Cell) -> str:
    label = cell.method
    if cell.variant != "default":
        label += f"/{cell.variant}"
    if cell.condition != "default":
        label += f" @{cell.condition}"
    return label


def _flat(d, prefix=""):
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _differences(group: list[Cell]) -> list[str]:
    """Short labels for cells at the same place: the version, else the config keys whose values differ."""
    if len({c.version for c in group}) > 1 and len({c.config_hash for c in group}) == 1:
        return [f"version {c.version}" for c in group]
    from .records import hashed_config

    flats = [_flat(hashed_config(c.runs[0][0].config)) for c in group]
    keys = sorted({k for f in flats for k in f if any(f.get(k) != g.get(k) for g in flats)})
    labels = []
    for c, f in zip(group, flats):
        parts = list(dict.fromkeys(f"{k.split('.')[-1]}={f.get(k)}" for k in keys))  # run. and preset. repeat
        if len(parts) > 3:
            parts = parts[:3] + [f"+{len(parts) - 3} more"]
        if len({x.version for x in group}) > 1:
            parts.append(f"version {c.version}")
        labels.append(", ".join(parts) or f"config {c.config_hash}")
    return labels


def matches(cell: Cell, match: dict) -> bool:
    for key in ("task", "method", "variant"):
        if key in match and getattr(cell, key) != match[key]:
            return False
    for key, default in PROPERTY_DEFAULTS.items():
        want = match.get(key, default)
        have = cell.props.get(key, default)
        if isinstance(want, float) or isinstance(have, float):
            if want is None or have is None or not math.isclose(float(want), float(have), rel_tol=1e-9):
                if not (want is None and have is None):
                    return False
        elif want != have:
            return False
    return True


def cells_for(cells: list[Cell], match: dict) -> list[Cell]:
    found = [c for c in cells if matches(c, match)]
    if "variant" not in match and any(c.variant == "default" for c in found):
        found = [c for c in found if c.variant == "default"]
    return found
