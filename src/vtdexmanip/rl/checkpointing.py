"""PPO checkpoints on disk and a trained run's policy without its trainer.

`load_checkpoint` reads a checkpoint (tensors and plain values only, ``weights_only``; a file with
pickled code is refused); `policy_only_checkpoint` writes the actor alone (evaluates, cannot resume);
`load_policy(run_dir)` builds a run's actor from its ``config.json`` and checkpoint, with no env of its
own when given the observations of the env it will act in, and no critic, optimizer or rollout storage.
"""

from __future__ import annotations

import contextlib
import io
import os
from dataclasses import dataclass

import numpy as np
import torch

from ..atomic import atomic_torch_save
from ..safe_load import from_plain, safe_torch_load
from .run_config import RunConfig, run_config_from_dir


def _checkpoint_hint(path: str) -> str:
    """How to fall back to an earlier checkpoint of the run that ``path`` belongs to."""
    folder = os.path.dirname(os.path.abspath(path))
    if os.path.basename(folder) != "checkpoints":
        return "; it may be truncated — evaluate an earlier one with `vtdex eval RUN --checkpoint " \
               "RUN/checkpoints/model_<it>.pt`"
    run = os.path.dirname(os.path.dirname(path)) or "."
    kept = sorted((f for f in os.listdir(folder) if f.startswith("model_") and f.endswith(".pt")),
                  key=lambda f: int(f[6:-3]) if f[6:-3].isdigit() else -1)
    there = f" (there: {', '.join(kept[-3:])})" if kept else ""
    return (f"; it may be truncated — evaluate an earlier one with `vtdex eval {run} --checkpoint "
            f"{os.path.join(run, 'checkpoints', 'model_<it>.pt')}`{there}")


def load_checkpoint(path: str) -> dict:
    """Read a PPO checkpoint (a file, or a run folder: its ``checkpoints/latest.pt``) without running code.

    Raises ``FileNotFoundError`` when there is none, ``ValueError`` when it is unreadable (truncated),
    holds pickled code or objects (refused as unsafe, nothing of it runs) or is no PPO checkpoint.
    """
    if os.path.isdir(path):
        path = os.path.join(path, "checkpoints", "latest.pt") if os.path.isdir(os.path.join(path, "checkpoints")) \
            else os.path.join(path, "latest.pt")
    if not os.path.exists(path):
        raise FileNotFoundError(f"no checkpoint at {path}; train first with `vtdex train ... --out DIR`")
    state = safe_torch_load(path, "cpu", what="checkpoint", hint=_checkpoint_hint(path))
    if not isinstance(state, dict) or state.get("format") != "vtdexmanip-ppo-1":
        raise ValueError(f"{path} is not a vtdexmanip PPO checkpoint (missing format tag 'vtdexmanip-ppo-1')")
    state["env_state"] = from_plain(state.get("env_state"))  # numpy arrays were stored as tensors
    return state


def policy_only_checkpoint(src: str, dst: str) -> str:
    """Write the actor of checkpoint `src` alone to `dst` (what `vtdex eval` needs; no optimizer or sim state).

    A policy-only checkpoint evaluates and renders like the full one but cannot be resumed.
    """
    state = load_checkpoint(src)
    slim = {k: state[k] for k in ("format", "task", "method", "iteration", "hidden_dims") if k in state}
    slim["alg"] = {"actor_state_dict": state["alg"]["actor_state_dict"]}
    slim["policy_only"] = True
    os.makedirs(os.path.dirname(os.path.abspath(dst)), exist_ok=True)
    atomic_torch_save(slim, dst)
    return dst


def load_policy_into(alg, state: dict) -> None:
    """Load the actor (and, when present, the critic and optimizer) of a checkpoint into the rsl_rl `alg`."""
    if state.get("policy_only"):
        alg.load(state["alg"], {"actor": True}, strict=True)
    else:
        alg.load(state["alg"], None, strict=True)


@dataclass
class RunPolicy:
    """A trained run's actor: ``policy(obs)`` is the mean action for a TensorDict of the run's groups."""

    actor: torch.nn.Module
    config: RunConfig
    iteration: int
    checkpoint: str

    def __call__(self, obs, stochastic: bool = False):
        """The mean action; with `stochastic`, an action sampled from the policy's Gaussian (torch's RNG)."""
        return self.actor(obs, stochastic_output=True) if stochastic else self.actor(obs)


def prepare_torch(config: RunConfig) -> None:
    """Torch threads and global seeds as a run's trainer sets them (so that evaluation matches it)."""
    from .env_factory import torch_threads_for

    threads = torch_threads_for(config)
    if threads:
        torch.set_num_threads(threads)
    torch.manual_seed(config.seed)
    np.random.seed(config.seed)


def load_policy(run_dir, state=None, *, checkpoint: str | None = None, obs=None, num_actions: int | None = None,
                config: RunConfig | None = None):
    """The policy of the run in `run_dir` (its ``config.json`` and ``checkpoints/latest.pt``, or `checkpoint`).

    `obs` / `num_actions`: the observations (TensorDict) and action size of the env the policy will act in
    (`build_run_env`'s adapter: ``vec.get_observations()``, ``env.num_actions``); without them a one-env env
    of the run is built to learn the shapes. `state`: the checkpoint when already loaded (`load_checkpoint`).
    Returns a `RunPolicy` in eval mode.

    ``load_policy(alg, state)`` (an rsl_rl algorithm first) keeps its earlier meaning: `load_policy_into`.
    """
    if not isinstance(run_dir, (str, os.PathLike)):
        return load_policy_into(run_dir, state)
    from rsl_rl.utils import resolve_class, resolve_obs_groups

    from .env_factory import build_run_env, critic_groups, policy_groups, rsl_train_cfg
    from ..tasks.registry import get_task_class

    run_dir = os.fspath(run_dir)
    cfg = config if config is not None else run_config_from_dir(run_dir)
    path = checkpoint or os.path.join(run_dir, "checkpoints", "latest.pt")
    state = state if state is not None else load_checkpoint(checkpoint or run_dir)
    if state["task"] != cfg.task or state["method"] != cfg.method:
        raise ValueError(f"checkpoint {checkpoint} is for task {state['task']!r} / method {state['method']!r}, "
                         f"but the run {run_dir} is {cfg.task!r} / {cfg.method!r}")
    if obs is None or num_actions is None:
        env, vec, _ = build_run_env(cfg, 1, cfg.seed, "seen", objects=cfg.objects)
        obs, num_actions = vec.get_observations(), env.num_actions
        env.close()
    preset = cfg.resolved_preset()
    groups = policy_groups(cfg.method, get_task_class(cfg.task), cfg.privileged, cfg.actor_privileged)
    train_cfg = rsl_train_cfg(preset, cfg.method, groups, critic_groups(groups, cfg.asymmetric))
    actor_class, actor_cfg = resolve_class(train_cfg["actor"])
    with contextlib.redirect_stdout(io.StringIO()):  # rsl_rl prints the groups; keep stdout for results
        obs_groups = resolve_obs_groups(obs, train_cfg["obs_groups"], ["actor", "critic"])
        actor = actor_class(obs, obs_groups, "actor", num_actions, **actor_cfg)
    try:
        actor.load_state_dict(state["alg"]["actor_state_dict"], strict=True)
    except RuntimeError as err:
        raise ValueError(f"checkpoint {path} does not fit this policy architecture "
                         f"(hidden dims {preset.hidden_dims}): {str(err).splitlines()[0]}") from err
    actor.to(obs.device)  # the env's device (torch mode on a GPU); "cpu" otherwise
    actor.eval()
    return RunPolicy(actor=actor, config=cfg, iteration=int(state["iteration"]), checkpoint=path)
