"""Deterministic evaluation of a trained run on its seen and unseen objects."""

from __future__ import annotations

import os

import numpy as np
import torch

from .train import Trainer, atomic_write_json, build_run_env, load_checkpoint, run_config_from_dir


def evaluate(run_dir: str, split: str = "both", episodes: int = 100, num_envs: int | None = None,
             seed: int = 12345, checkpoint: str | None = None, tactile: dict | None = None) -> dict:
    """Roll out the mean action until `episodes` episodes per object have finished.

    Success is the latched success of each finished episode. `checkpoint` (a file, e.g.
    ``RUN/checkpoints/model_<it>.pt``) replaces the run's ``latest.pt``. `tactile` overrides the run's
    tactile options at evaluation (noise, hysteresis, threshold, masking a modality). Returns
    and writes ``RUN_DIR/eval.json`` (or ``eval_<tag>.json`` when options are overridden):
    success rate per object and per split.
    """
    if split not in ("seen", "unseen", "both"):
        raise ValueError(f"split must be seen, unseen or both, got {split!r}")
    if episodes < 1:
        raise ValueError("episodes must be >= 1")
    if num_envs is not None and num_envs < 1:
        raise ValueError(f"num_envs must be >= 1, got {num_envs}")
    cfg = run_config_from_dir(run_dir)
    state = load_checkpoint(checkpoint or run_dir)
    if state["task"] != cfg.task or state["method"] != cfg.method:
        raise ValueError(f"checkpoint {checkpoint} is for task {state['task']!r} / method {state['method']!r}, "
                         f"but the run {run_dir} is {cfg.task!r} / {cfg.method!r}")
    trainer = Trainer(cfg, quiet=True)  # builds the same policy architecture
    trainer.alg.load(state["alg"], None, strict=True)
    policy = trainer.alg.get_policy()
    policy.eval()
    splits = ["seen", "unseen"] if split == "both" else [split]
    result = {"run": run_dir, "task": cfg.task, "method": cfg.method, "iteration": int(state["iteration"]),
              "checkpoint": checkpoint or os.path.join(run_dir, "checkpoints", "latest.pt"),
              "episodes_per_object": episodes, "seed": seed, "tactile": tactile or cfg.tactile, "splits": {}}
    for sp in splits:
        names = trainer.env.task.object_names(sp)
        n_env = num_envs or max(len(names), min(64, len(names) * episodes))
        n_env = int(np.ceil(n_env / len(names)) * len(names))  # the same number of envs per object
        env, vec, _ = build_run_env(cfg, n_env, seed, sp, tactile=tactile)
        obs = vec.get_observations()
        counts = np.zeros(len(names), dtype=int)
        succ = np.zeros(len(names), dtype=int)
        progress = [[] for _ in names]
        with torch.inference_mode():
            while counts.min() < episodes:
                actions = policy(obs)
                obs, _, _, _ = vec.step(actions)
                ep = env._last_episode
                if ep is None:
                    continue
                for obj, ok, pm in zip(ep["object"], ep["success"], ep["progress_max"]):
                    if counts[obj] < episodes:
                        counts[obj] += 1
                        succ[obj] += int(ok)
                        progress[obj].append(float(pm))
        per_object = {n: {"success_rate": succ[i] / counts[i], "episodes": int(counts[i]),
                          "mean_progress_max": float(np.mean(progress[i]))} for i, n in enumerate(names)}
        result["splits"][sp] = {"success_rate": float(succ.sum() / counts.sum()), "episodes": int(counts.sum()),
                                "objects": per_object}
    name = "eval.json" if tactile is None else "eval_" + "_".join(f"{k}={v}" for k, v in sorted(tactile.items())
                                                                   if v is not None).replace(" ", "") + ".json"
    atomic_write_json(os.path.join(run_dir, name), result)
    result["file"] = os.path.join(run_dir, name)
    return result
