"""Shared by the episode-ending scripts: a trained run's policy in an env of its own objects."""

from __future__ import annotations

from vtdexmanip.rl.checkpointing import load_policy
from vtdexmanip.rl.run_config import run_config_from_dir
from vtdexmanip.rl.env_factory import build_run_env


def open_run(run: str, task: str, num_envs: int, seed: int, checkpoint: str | None = None,
             objects: list[str] | None = None, split: str = "seen"):
    """(env, vec, policy) of the `task` run in `run`, on `objects` of `split` if given, else on the run's own
    objects (a specialist, `vtdex train --object`) or the seen split; another task's run is refused by name."""
    cfg = run_config_from_dir(run)
    if cfg.task != task:
        raise SystemExit(f"{run} is a {cfg.task!r} run; this script reads {task} runs")
    if objects is None and cfg.objects:
        objects = list(cfg.objects)
    env, vec, _ = build_run_env(cfg, num_envs, seed, split, objects=objects, dr=False)
    policy = load_policy(run, checkpoint=checkpoint, obs=vec.get_observations(), num_actions=env.num_actions,
                         config=cfg)
    return env, vec, policy
