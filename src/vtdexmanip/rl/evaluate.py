"""Deterministic evaluation of a trained run on its seen and unseen objects (or on its own / chosen objects)."""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import torch

from ..sim.user_objects import check_file_hashes, resolve_object_specs
from ..tactile import TactileConfig
from ..tasks.registry import get_task_class
from .checkpointing import load_checkpoint, load_policy, prepare_torch
from .env_factory import build_run_env
from .run_config import run_config_from_dir
from .run_dirs import atomic_write_json

TRAIN_OBJECTS = "train_objects"
"""The split label of a run evaluated on the objects it was trained on (`vtdex train --object ...`)."""
CHOSEN_OBJECTS = "objects"
"""The split label of an evaluation on objects named at evaluation (`vtdex eval RUN --object ...`)."""


def evaluate(run_dir: str, split: str | None = None, episodes: int = 100, num_envs: int | None = None,
             seed: int = 12345, checkpoint: str | None = None, tactile: TactileConfig | dict | None = None,
             objects=None, backend: str | None = None, device: str | None = None, stochastic: bool = False,
             array_backend: str | None = None, nthread: int | None = None, out: str | None = None,
             episode_log: bool = False) -> dict:
    """Roll out the mean action until every env has finished its first ceil(`episodes` / envs per object)
    episodes and report, per object, `episodes` of them taken round by round: every env's first episode, then
    every env's second, ... (whatever their lengths: the first episodes to finish would favour short ones). With
    `stochastic`:
    actions sampled from the policy's Gaussian, as in training, seeded by the run's seed; the file
    becomes ``eval_stochastic.json``; the benchmark's numbers are the mean action's).

    Success is the latched success of each finished episode. `checkpoint` (a file, e.g.
    ``RUN/checkpoints/model_<it>.pt``) replaces the run's ``latest.pt``. `tactile` (a `TactileConfig`, or
    a dict of its fields) replaces the run's tactile options at evaluation (noise, hysteresis, threshold,
    masking a modality). `backend` / `device` / `array_backend` replace the run's physics and array mode
    (default: the run's; a run in torch mode evaluated with backend "cpu" falls back to numpy). `nthread`: physics
    threads (0 = all cores; default: the run's). The policy and the frozen encoders are built once for all
    splits. Returns and writes ``RUN_DIR/eval.json`` (or ``eval_<tag>.json`` when options are overridden, and
    into the folder `out` instead of RUN_DIR where given): success rate per object and per split. A published
    evaluation is never replaced (`recorded_evaluation`: the file exists in a folder that `vtdex publish` wrote,
    or git tracks it): the result then goes beside it as ``<name>_<YYYYmmdd-HHMMSS>.json``, and
    ``result["kept"]`` names the file that stayed.

    Which objects: `objects` (built-in names or user files PATH[@SCALE]) are evaluated under the
    split label "objects" (the file becomes ``eval_objects=<names>.json``). Otherwise a run trained
    on `--object` is evaluated on those training objects under the label "train_objects"; their
    files must still have the sha256 recorded at training (else a ValueError names the file).
    Otherwise, and whenever `split` is given, the task's built-in splits: "seen", "unseen" or
    "both" (the default for runs trained on the seen split).

    With `episode_log` each split of the returned dict (not the file) also holds ``episode_log``: per object,
    its counted episodes in counting order as dicts of round, env, success, length, return and progress_max.
    """
    if split is not None and split not in ("seen", "unseen", "both"):
        raise ValueError(f"split must be seen, unseen or both, got {split!r}")
    if split is not None and objects:
        raise ValueError("give a split or objects to evaluate on, not both")
    if episodes < 1:
        raise ValueError("episodes must be >= 1")
    if num_envs is not None and num_envs < 1:
        raise ValueError(f"num_envs must be >= 1, got {num_envs}")
    if nthread is not None and nthread < 0:
        raise ValueError(f"threads must be >= 0 (0 = all cores), got {nthread}")
    cfg = run_config_from_dir(run_dir)
    if nthread is not None:
        cfg = dataclasses.replace(cfg, nthread=nthread)
    if backend is not None or device is not None:  # physics of the evaluation (default: the run's)
        cfg = dataclasses.replace(cfg, backend=backend or cfg.backend, device=device or cfg.device,
                                  array_backend=array_backend or ("numpy" if backend == "cpu" else cfg.array_backend))
    elif array_backend is not None:
        cfg = dataclasses.replace(cfg, array_backend=array_backend)
    state = load_checkpoint(checkpoint or run_dir)
    if state["task"] != cfg.task or state["method"] != cfg.method:
        raise ValueError(f"checkpoint {checkpoint} is for task {state['task']!r} / method {state['method']!r}, "
                         f"but the run {run_dir} is {cfg.task!r} / {cfg.method!r}")
    if objects:
        sets = {CHOSEN_OBJECTS: resolve_object_specs(objects)}
    elif split is None and cfg.objects:
        check_file_hashes(cfg.object_files, f"cannot evaluate {run_dir} on its training objects")
        sets = {TRAIN_OBJECTS: tuple(cfg.objects)}
    else:
        split = split or "both"
        sets = {sp: None for sp in (["seen", "unseen"] if split == "both" else [split])}
    tactile = None if tactile is None else TactileConfig.from_dict(tactile)
    prepare_torch(cfg)  # the trainer's torch threads and seeds, as when a Trainer was built here
    task = get_task_class(cfg.task)()
    result = {"run": run_dir, "task": cfg.task, "method": cfg.method, "iteration": int(state["iteration"]),
              "checkpoint": checkpoint or os.path.join(run_dir, "checkpoints", "latest.pt"),
              "episodes_per_object": episodes, "seed": seed, "tactile": (tactile or cfg.tactile).to_dict(),
              "actions": "sampled" if stochastic else "mean", "platform": numeric_platform(),
              "splits": {}}
    chosen_names: list[str] = []
    logs: dict[str, dict[str, list[dict]]] = {}
    policy = pipeline = None
    for sp, objs in sets.items():
        count = len(objs) if objs else len(task.object_names(sp))
        n_env = num_envs or max(count, min(64, count * episodes))
        n_env = int(np.ceil(n_env / count) * count)  # the same number of envs per object
        env, vec, _ = build_run_env(cfg, n_env, seed, "seen" if objs else sp, tactile=tactile, objects=objs,
                                    pipeline=pipeline, dr=False)  # success is measured in the nominal simulator
        pipeline = vec.pipeline  # the frozen encoders are loaded once, for the first split
        if policy is None:
            policy = load_policy(run_dir, state, checkpoint=checkpoint, obs=vec.get_observations(),
                                 num_actions=env.num_actions, config=cfg)
        names = _object_labels(env.objects, objs) if objs else task.object_names(sp)
        if sp == CHOSEN_OBJECTS:
            chosen_names = names
        obs = vec.get_observations()
        tally = EpisodeTally(n_env, len(names), episodes)
        with torch.inference_mode():
            while not tally.complete:
                actions = policy(obs, stochastic=stochastic)
                obs, _, _, _ = vec.step(actions)
                ep = env.last_episode
                if ep is None:
                    continue
                if isinstance(ep["object"], torch.Tensor):  # torch mode: read when episodes end
                    ep = {k: ep[k].cpu().numpy() for k in ("ids", "object", "success", "progress_max", "length",
                                                           "return")}
                tally.add(ep["ids"], ep["object"], ep["success"], ep["progress_max"], ep["length"], ep["return"])
        counts, succ, progress = tally.per_object()
        per_object = {n: {"success_rate": succ[i] / counts[i], "episodes": int(counts[i]),
                          "mean_progress_max": float(progress[i])} for i, n in enumerate(names)}
        result["splits"][sp] = {"success_rate": float(succ.sum() / counts.sum()), "episodes": int(counts.sum()),
                                "num_envs": n_env, "objects": per_object}
        if objs:
            result["splits"][sp]["specs"] = list(objs)
        if episode_log:
            logs[sp] = {n: tally.episode_log(i) for i, n in enumerate(names)}
        env.close()  # before the next split's env is built: one env alive at a time
        del env, vec, obs
    tags = [f"{k}={v}" for k, v in sorted((tactile.to_dict() if tactile else {}).items()) if v is not None]
    if chosen_names:
        tags.append("objects=" + "+".join(chosen_names))
    if stochastic:
        tags.append("stochastic")
    name = "eval.json" if tactile is None and not chosen_names and not stochastic else \
        "eval_" + "_".join(tags).replace(" ", "").replace(os.sep, "_") + ".json"
    path = os.path.join(out or run_dir, name)
    kept = None
    if recorded_evaluation(path):
        kept, path = path, _beside(path)
    if out:
        os.makedirs(out, exist_ok=True)
    atomic_write_json(path, result)
    result["file"] = path
    if kept:
        result["kept"] = kept
    for sp, log in logs.items():
        result["splits"][sp]["episode_log"] = log
    return result


def recorded_evaluation(path: str) -> bool:
    """Whether the evaluation file `path` is a published result that a new evaluation must not replace: it
    exists, and its folder was written by `vtdex publish` (``published.json``) or git tracks the file (the
    results committed under docs/results)."""
    if not os.path.isfile(path):
        return False
    folder = os.path.dirname(os.path.abspath(path))
    if os.path.isfile(os.path.join(folder, "published.json")):
        return True
    import subprocess

    try:
        tracked = subprocess.run(["git", "-C", folder, "ls-files", "--error-unmatch", "--", os.path.basename(path)],
                                 capture_output=True, timeout=30)
    except (OSError, subprocess.SubprocessError):  # no git here: nothing is tracked
        return False
    return tracked.returncode == 0


def _beside(path: str) -> str:
    """A new file next to `path`: ``<stem>_<YYYYmmdd-HHMMSS>.json`` (``-1``, ``-2``, ... if taken)."""
    import time

    stem = os.path.splitext(path)[0] + "_" + time.strftime("%Y%m%d-%H%M%S")
    candidate, k = stem + ".json", 1
    while os.path.exists(candidate):
        candidate, k = f"{stem}-{k}.json", k + 1
    return candidate


def numeric_platform() -> dict:
    """What an evaluation's floating-point results depend on besides the code and the run: the versions of
    the numeric libraries and the instruction set torch's CPU kernels dispatch to (``AVX2``, ``AVX512``, ...;
    the env var ``ATEN_CPU_CAPABILITY`` lowers it). A rollout is chaotic, so the last-bit differences between
    two kernel paths change which episodes succeed: an evaluation repeats bit for bit only where these match."""
    import platform

    import mujoco

    return {"machine": platform.machine(), "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "torch": torch.__version__, "mujoco": mujoco.__version__, "numpy": np.__version__}


class EpisodeTally:
    """Which finished episodes an evaluation counts: each env's first ceil(episodes / envs of its object)
    episodes, whatever their lengths, and per object the first `episodes` of those taken round by round (every
    env's first episode, then every env's second, ...; env order within a round). Counting the first episodes
    to *finish* instead would over-count short ones (early drops, quick successes) and miss long ones
    (timeouts). Env i shows object i % num_objects (`VTDexEnv.object_index`)."""

    def __init__(self, num_envs: int, num_objects: int, episodes: int):
        if num_envs < num_objects:
            raise ValueError(f"{num_envs} envs cannot show all {num_objects} objects: use at least {num_objects}")
        self.episodes = episodes
        per_object = np.bincount(np.arange(num_envs) % num_objects, minlength=num_objects)
        self.quota = np.ceil(episodes / per_object[np.arange(num_envs) % num_objects]).astype(int)
        self.done = np.zeros(num_envs, dtype=int)
        self.finished: list[list[tuple[int, int, bool, float]]] = [[] for _ in range(num_objects)]
        self.length_return: dict[tuple[int, int], tuple[int, float]] = {}  # (round, env) -> episode length, return

    @property
    def complete(self) -> bool:
        return bool((self.done >= self.quota).all())

    def add(self, ids, objects, success, progress_max, length=None, returns=None) -> None:
        n = len(np.asarray(ids))
        length = [None] * n if length is None else length
        returns = [None] * n if returns is None else returns
        for i, obj, ok, pm, ln, ret in zip(np.asarray(ids), objects, success, progress_max, length, returns):
            if self.done[i] < self.quota[i]:
                self.finished[int(obj)].append((int(self.done[i]), int(i), bool(ok), float(pm)))
                if ln is not None:
                    self.length_return[(int(self.done[i]), int(i))] = (int(ln), float(ret))
                self.done[i] += 1

    def kept(self) -> list[list[tuple[int, int, bool, float]]]:
        """Per object, its counted episodes as (round, env, success, progress_max)."""
        return [sorted(f)[:self.episodes] for f in self.finished]

    def episode_log(self, obj: int) -> list[dict]:
        """Object `obj`'s counted episodes in counting order: round, env, success, length, return, progress_max
        (length and return where `add` was given them)."""
        log = []
        for rnd, env, ok, pm in self.kept()[obj]:
            ln, ret = self.length_return.get((rnd, env), (None, None))
            log.append({"round": rnd, "env": env, "success": ok, "length": ln, "return": ret, "progress_max": pm})
        return log

    def per_object(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per object: counted episodes, successes among them and their mean per-episode max progress."""
        kept = self.kept()
        counts = np.array([len(k) for k in kept])
        successes = np.array([sum(e[2] for e in k) for k in kept])
        progress = np.array([np.mean([e[3] for e in k]) if k else np.nan for k in kept])
        return counts, successes, progress


def _object_labels(objects, specs) -> list[str]:
    """Result keys of evaluated objects: their names, or their file names where two share a name."""
    names = [o.name for o in objects]
    if len(set(names)) == len(names):
        return names
    names = [os.path.basename(str(s)) for s in specs]
    return names if len(set(names)) == len(names) else [f"{n}#{k}" for k, n in enumerate(names)]
