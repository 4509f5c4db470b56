"""Benchmark grids: a YAML file of tasks x methods x seeds x study variants, expanded into runs.

A grid file (see ``grids/*.yaml``)::

    name: cpu_table2
    out: runs/bench/cpu_table2          # run folders <out>/<task>/<method>[/<variant>]/seed<k>
    tasks: [bottle_cap, faucet, lever]
    methods: [base, t]
    seeds: [0, 1, 2]
    train: {preset: quick, num_envs: 128, iterations: 600}   # `vtdex train` options of every run
    variants:                           # optional study variants (default: one, named "default")
      - {name: thr50, train: {tac_threshold: 0.5}, methods: [t]}
    evals:                              # optional evaluation conditions (default: the run's own settings)
      - {name: noise0.1, tac_noise: 0.1}
    eval: {episodes: 100, splits: [seen, unseen], num_envs: 50}   # episodes per split and seed
    resources: {cpus: 1, gpus: 0, custom: {}}                     # per run (Ray resources; cpus = threads)
    table: table2                       # the paper's table the grid is for (informational)
    max_retries: 3                      # re-runs of a run whose worker process or node died
    estimate: {env_steps_per_s: 2000}   # per run, for --dry-run's cost estimate

A relative ``out`` is relative to the current directory, like every other vtdex path; ``vtdex bench
--out DIR`` replaces it. Unknown keys, tasks and methods are errors that name the entry and the fix.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import os
from dataclasses import dataclass, field

TOP_KEYS = {"name", "description", "out", "tasks", "methods", "seeds", "train", "variants", "evals", "eval",
            "resources", "max_retries", "estimate", "table"}
TRAIN_KEYS = {
    # grid key: (vtdex train flag, kind)
    "preset": ("--preset", "str"), "num_envs": ("--num-envs", "int"), "iterations": ("--iterations", "int"),
    "checkpoint_minutes": ("--checkpoint-minutes", "float"), "max_minutes": ("--max-minutes", "float"),
    "tac_threshold": ("--tac-threshold", "float"), "tac_noise": ("--tac-noise", "float"),
    "tac_hysteresis": ("--tac-hysteresis", "pair"), "mask": ("--mask", "str"), "camera": ("--camera", "str"),
    "image_size": ("--image-size", "int"), "render_workers": ("--render-workers", "int"),
    "weights": ("--weights", "weights"), "random_weights": ("--random-weights", "flag"),
    "bf16": ("--bf16", "flag"), "action_ema": ("--action-ema", "float"), "symmetric": ("--symmetric", "flag"),
    "no_privileged": ("--no-privileged", "flag"), "object": ("--object", "list"),
    "backend": ("--backend", "str"), "device": ("--device", "str"), "dr": ("--dr", "flag"),
    "actor_privileged": ("--actor-privileged", "flag"), "asymmetric": ("--asymmetric", "flag"),
    "original_noise": ("--original-noise", "str"), "task_set": ("--task-set", "kv"), "ppo_set": ("--ppo-set", "kv"),
}
BACKENDS = ("cpu", "warp")
VARIANT_KEYS = {"name", "train", "tasks", "methods"}
EVAL_COND_KEYS = {"name", "tac_noise", "tac_hysteresis", "tac_threshold", "mask"}
EVAL_KEYS = {"episodes", "splits", "num_envs", "seed"}
RESOURCE_KEYS = {"cpus", "gpus", "custom"}
ESTIMATE_KEYS = {"env_steps_per_s", "eval_steps_per_s", "startup_s"}
DEFAULT_STEPS_PER_S = {"state": 2000.0, "vision": 50.0}
"""Env steps/s of one run with one CPU on the 2-core development machine (README, Performance): state and
tactile methods about 2k (128 envs, method t), image methods bounded by rendering (about 50)."""
STEPS_PER_ENV = {"quick": 32, "paper": 32}


class GridError(ValueError):
    """A grid file that cannot be run; the message names the file, the entry and the fix."""


@dataclass
class EvalCondition:
    name: str = "default"
    tac_noise: float | None = None
    tac_hysteresis: tuple[float, float] | None = None
    tac_threshold: float | None = None
    mask: str | None = None

    def overrides(self) -> dict:
        return {k: v for k, v in dataclasses.asdict(self).items() if k != "name" and v is not None}


@dataclass
class RunSpec:
    """One run of a grid: what to train, where, how to evaluate it, and what it may use."""

    grid: str
    task: str
    method: str
    seed: int
    variant: str
    run_dir: str
    train: dict
    evals: list[EvalCondition]
    episodes: int
    splits: list[str]
    eval_num_envs: int | None
    eval_seed: int
    cpus: float
    gpus: float
    custom: dict
    max_retries: int
    est_steps_per_s: float
    est_eval_steps_per_s: float
    startup_s: float

    @property
    def name(self) -> str:
        v = "" if self.variant == "default" else f"/{self.variant}"
        return f"{self.task}/{self.method}{v}/seed{self.seed}"

    @property
    def threads(self) -> int:
        return max(1, int(math.floor(self.cpus)))

    def train_argv(self, resume: bool) -> list[str]:
        """The `vtdex train` arguments of this run (``--resume`` when its folder already holds the run)."""
        argv = ["--task", self.task, "--method", self.method, "--seed", str(self.seed),
                "--threads", str(self.threads), "--torch-threads", str(self.threads), "--quiet"]
        argv += ["--resume", self.run_dir] if resume else ["--out", self.run_dir]
        for key, value in self.train.items():
            flag, kind = TRAIN_KEYS[key]
            if kind == "flag":
                argv += [flag] if value else []
            elif kind == "pair":
                argv += [flag, str(value[0]), str(value[1])]
            elif kind == "weights":
                for name, path in value.items():
                    argv += [flag, f"{name}={path}"]
            elif kind == "kv":
                for name, v in value.items():
                    argv += [flag, f"{name}={v}"]
            elif kind == "list":
                for item in value:
                    argv += [flag, str(item)]
            elif value is not None:
                argv += [flag, str(value)]
        return argv

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["evals"] = [dataclasses.asdict(e) for e in self.evals]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "RunSpec":
        d = dict(d)
        d["evals"] = [EvalCondition(**e) for e in d["evals"]]
        return cls(**d)

    def fingerprint(self) -> str:
        """What the run's results depend on (not where or with how many threads it runs): a finished run
        whose fingerprint matches is skipped on a rerun of the grid."""
        keep = {k: v for k, v in self.to_dict().items()
                if k in ("task", "method", "seed", "variant", "train", "evals", "episodes", "splits",
                         "eval_num_envs", "eval_seed")}
        keep["train"] = {k: v for k, v in keep["train"].items()
                         if k not in ("checkpoint_minutes", "max_minutes", "render_workers", "device")}
        return hashlib.sha256(json.dumps(keep, sort_keys=True, default=list).encode()).hexdigest()[:16]

    def estimate(self) -> dict:
        """Env steps and seconds this run needs (training + evaluation + process start)."""
        from ..rl.run_config import RunConfig

        cfg = RunConfig(task=self.task, method=self.method, preset=self.train.get("preset", "quick"),
                        num_envs=self.train.get("num_envs"), iterations=self.train.get("iterations"))
        p = cfg.resolved_preset()
        train_steps = p.iterations * p.num_envs * p.num_steps_per_env
        ep_len = _episode_length(self.task)
        eval_steps = len(self.evals) * len(self.splits) * self.episodes * ep_len
        seconds = train_steps / self.est_steps_per_s + eval_steps / self.est_eval_steps_per_s + self.startup_s
        return {"iterations": p.iterations, "num_envs": p.num_envs, "train_env_steps": train_steps,
                "eval_env_steps": eval_steps, "seconds": seconds}


@functools.lru_cache(maxsize=None)
def _episode_length(task: str) -> int:
    from ..tasks.registry import task_table

    for row in task_table():
        if row["task"] == task:
            return int(row["episode_length"])
    raise GridError(f"unknown task {task!r}")


@dataclass
class Grid:
    name: str
    path: str
    out: str
    specs: list[RunSpec] = field(default_factory=list)
    description: str = ""
    table: str | None = None


def _check_keys(where: str, got: dict, allowed: set, path: str) -> None:
    if not isinstance(got, dict):
        raise GridError(f"{path}: {where} must be a mapping (key: value), got {type(got).__name__}")
    bad = sorted(set(got) - allowed)
    if bad:
        import difflib

        hints = []
        for b in bad:
            close = difflib.get_close_matches(str(b), sorted(allowed), n=1)
            hints.append(f"{b!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
        raise GridError(f"{path}: unknown key{'s' if len(bad) > 1 else ''} {', '.join(hints)} in {where}; "
                        f"allowed: {', '.join(sorted(allowed))}")


def _list_of(where: str, value, kind, path: str) -> list:
    if value is None:
        raise GridError(f"{path}: {where} is required (a list)")
    if not isinstance(value, list):
        value = [value]
    if not value:
        raise GridError(f"{path}: {where} is empty")
    for v in value:
        if not isinstance(v, kind) or isinstance(v, bool):
            raise GridError(f"{path}: {where} entries must be {kind.__name__}, got {v!r}")
    return value


def _check_train(where: str, train: dict, path: str) -> dict:
    _check_keys(where, train, set(TRAIN_KEYS), path)
    out = {}
    for key, value in train.items():
        kind = TRAIN_KEYS[key][1]
        try:
            if value is None:
                out[key] = None
            elif kind == "int":
                if isinstance(value, bool) or int(value) != value:
                    raise TypeError
                out[key] = int(value)
            elif kind == "float":
                out[key] = float(value)
            elif kind == "flag":
                if not isinstance(value, bool):
                    raise TypeError
                out[key] = value
            elif kind == "pair":
                if len(value) != 2:
                    raise TypeError
                out[key] = [float(value[0]), float(value[1])]
            elif kind == "weights":  # absolute: runs start in their own folders, perhaps on other nodes
                if not isinstance(value, dict):
                    raise TypeError
                out[key] = {str(k): os.path.abspath(os.path.expanduser(str(v))) for k, v in value.items()}
            elif kind == "kv":
                if not isinstance(value, dict):
                    raise TypeError
                out[key] = {str(k): v for k, v in value.items()}
            elif kind == "list":  # object names, or files PATH[@SCALE] (made absolute)
                items = [str(v) for v in (value if isinstance(value, list) else [value])]
                out[key] = [os.path.abspath(v) if os.path.exists(v.rsplit("@", 1)[0]) else v for v in items]
            else:
                out[key] = str(value)
        except (TypeError, ValueError):
            expect = {"int": "an integer", "float": "a number", "flag": "true or false", "pair": "[LOW, HIGH]",
                      "weights": "a mapping NAME: PATH", "kv": "a mapping KEY: VALUE", "list": "a list", "str": "a string"}[kind]
            raise GridError(f"{path}: {where}.{key} must be {expect}, got {value!r}") from None
    if out.get("preset") not in (None, "quick", "paper"):
        raise GridError(f"{path}: {where}.preset must be quick or paper, got {out['preset']!r}")
    if out.get("camera") not in (None, "ego", "arm", "third"):
        raise GridError(f"{path}: {where}.camera must be ego, arm or third, got {out['camera']!r}")
    if out.get("mask") not in (None, "vis", "tac"):
        raise GridError(f"{path}: {where}.mask must be vis or tac, got {out['mask']!r}")
    if out.get("backend") not in (None, *BACKENDS):
        raise GridError(f"{path}: {where}.backend must be one of {', '.join(BACKENDS)}, got {out['backend']!r}")
    for key in ("num_envs", "iterations"):
        if out.get(key) is not None and out[key] < 1:
            raise GridError(f"{path}: {where}.{key} must be >= 1, got {out[key]}")
    return out


def load_grid(path: str, out: str | None = None, train: dict | None = None) -> Grid:
    """Read and check a grid file; every run it expands to is validated (tasks, methods, keys, values).
    `train` (grid train keys, e.g. ``{"backend": "warp", "device": "cuda:0"}`` from `vtdex bench
    --backend/--device`) overrides the file's train options of every run."""
    import yaml

    if not os.path.isfile(path):
        raise FileNotFoundError(f"grid file {path} not found (the shipped grids are in grids/*.yaml)")
    with open(path, "rb") as fh:
        raw = fh.read()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise GridError(f"{path}: not a text file (byte 0x{raw[err.start]:02x} at offset {err.start} is not UTF-8); "
                        "a grid file is a YAML text file with tasks, methods, seeds, ... (see grids/*.yaml)") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise GridError(f"{path}: not valid YAML: {err}") from None
    if not isinstance(data, dict):
        raise GridError(f"{path}: a grid file is a mapping with tasks, methods, seeds, ... (see grids/*.yaml)")
    _check_keys("the grid", data, TOP_KEYS, path)
    from ..models.methods import METHODS
    from ..tasks.registry import task_table

    known_tasks = [r["task"] for r in task_table()]
    name = str(data.get("name") or os.path.splitext(os.path.basename(path))[0])
    tasks = _list_of("tasks", data.get("tasks"), str, path)
    methods = _list_of("methods", data.get("methods"), str, path)
    seeds = _list_of("seeds", data.get("seeds"), int, path)
    for t in tasks:
        if t not in known_tasks:
            raise GridError(f"{path}: unknown task {t!r} in tasks; known tasks: {', '.join(known_tasks)} "
                            "(`vtdex tasks`)")
    for m in methods:
        if m not in METHODS:
            raise GridError(f"{path}: unknown method {m!r} in methods; known methods: {', '.join(METHODS)} "
                            "(`vtdex methods`)")
    train_opts = _check_train("train", data.get("train") or {}, path)
    overrides = _check_train("the command line", {k: v for k, v in (train or {}).items() if v is not None}, path)
    train = train_opts
    variants = data.get("variants") or [{"name": "default"}]
    if not isinstance(variants, list):
        raise GridError(f"{path}: variants must be a list of {{name: ..., train: {{...}}}}")
    seen_names = set()
    parsed_variants = []
    for k, v in enumerate(variants):
        _check_keys(f"variants[{k}]", v, VARIANT_KEYS, path)
        vname = str(v.get("name") or "")
        if not vname or "/" in vname or vname in seen_names:
            raise GridError(f"{path}: variants[{k}] needs a unique name without '/', got {vname!r}")
        seen_names.add(vname)
        vtrain = _check_train(f"variants[{k}].train", v.get("train") or {}, path)
        vtasks = _list_of(f"variants[{k}].tasks", v["tasks"], str, path) if "tasks" in v else tasks
        vmethods = _list_of(f"variants[{k}].methods", v["methods"], str, path) if "methods" in v else methods
        for t in vtasks:
            if t not in tasks:
                raise GridError(f"{path}: variants[{k}] ({vname}) names task {t!r}, which is not in tasks")
        for m in vmethods:
            if m not in methods:
                raise GridError(f"{path}: variants[{k}] ({vname}) names method {m!r}, which is not in methods")
        parsed_variants.append((vname, {**train, **vtrain, **overrides}, vtasks, vmethods))
    evals = []
    for k, e in enumerate(data.get("evals") or [{"name": "default"}]):
        _check_keys(f"evals[{k}]", e, EVAL_COND_KEYS, path)
        ename = str(e.get("name") or "")
        if not ename or any(c.name == ename for c in evals):
            raise GridError(f"{path}: evals[{k}] needs a unique name, got {ename!r}")
        hyst = e.get("tac_hysteresis")
        if hyst is not None and (not isinstance(hyst, list) or len(hyst) != 2):
            raise GridError(f"{path}: evals[{k}].tac_hysteresis must be [LOW, HIGH], got {hyst!r}")
        if e.get("mask") not in (None, "vis", "tac"):
            raise GridError(f"{path}: evals[{k}].mask must be vis or tac, got {e['mask']!r}")
        evals.append(EvalCondition(name=ename, tac_noise=_num(e, "tac_noise", path, k),
                                   tac_hysteresis=tuple(float(x) for x in hyst) if hyst else None,
                                   tac_threshold=_num(e, "tac_threshold", path, k), mask=e.get("mask")))
    ev = data.get("eval") or {}
    _check_keys("eval", ev, EVAL_KEYS, path)
    episodes = ev.get("episodes", 100)
    if not isinstance(episodes, int) or episodes < 0:
        raise GridError(f"{path}: eval.episodes must be an integer >= 0 (per split and seed; 0: no evaluation), "
                        f"got {episodes!r}")
    splits = _list_of("eval.splits", ev.get("splits", ["seen", "unseen"]), str, path)
    for s in splits:
        if s not in ("seen", "unseen"):
            raise GridError(f"{path}: eval.splits entries must be seen or unseen, got {s!r}")
    res = data.get("resources") or {}
    _check_keys("resources", res, RESOURCE_KEYS, path)
    cpus, gpus = float(res.get("cpus", 1)), float(res.get("gpus", 0))
    if cpus <= 0 or gpus < 0:
        raise GridError(f"{path}: resources.cpus must be > 0 and resources.gpus >= 0, got {cpus}, {gpus}")
    custom = res.get("custom") or {}
    if not isinstance(custom, dict):
        raise GridError(f"{path}: resources.custom must be a mapping NAME: AMOUNT (Ray custom resources)")
    est = data.get("estimate") or {}
    _check_keys("estimate", est, ESTIMATE_KEYS, path)
    max_retries = data.get("max_retries", 3)
    if not isinstance(max_retries, int) or max_retries < 0:
        raise GridError(f"{path}: max_retries must be an integer >= 0, got {max_retries!r}")
    root = out or str(data.get("out") or os.path.join("runs", "bench", name))
    from ..models.methods import get_method

    specs = []
    # seeds outermost: a grid stopped part-way has the same seeds done in every cell
    for seed, (vname, vtrain, vtasks, vmethods) in ((s, v) for s in seeds for v in parsed_variants):
        for task in vtasks:
            for method in vmethods:
                images = get_method(method).needs_images
                default_rate = DEFAULT_STEPS_PER_S["vision" if images else "state"]
                if True:
                    parts = [root, task, method] + ([] if vname == "default" else [vname]) + [f"seed{seed}"]
                    specs.append(RunSpec(
                        grid=name, task=task, method=method, seed=seed, variant=vname,
                        run_dir=os.path.abspath(os.path.join(*parts)), train=dict(vtrain), evals=list(evals),
                        episodes=episodes, splits=splits, eval_num_envs=ev.get("num_envs"),
                        eval_seed=int(ev.get("seed", 12345)), cpus=cpus, gpus=gpus,
                        custom={str(k): float(v) for k, v in custom.items()}, max_retries=max_retries,
                        est_steps_per_s=float(est.get("env_steps_per_s", default_rate)),
                        est_eval_steps_per_s=float(est.get("eval_steps_per_s", est.get("env_steps_per_s",
                                                                                       default_rate))),
                        startup_s=float(est.get("startup_s", 10.0))))
    dirs = [s.run_dir for s in specs]
    if len(set(dirs)) != len(dirs):
        raise GridError(f"{path}: two runs share a folder (repeated seeds?)")
    return Grid(name=name, path=path, out=os.path.abspath(root), specs=specs,
                description=str(data.get("description") or ""), table=data.get("table"))


def _num(entry: dict, key: str, path: str, k: int) -> float | None:
    v = entry.get(key)
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise GridError(f"{path}: evals[{k}].{key} must be a number, got {v!r}")
    return float(v)
