"""A feasibility planner: a trained run's policy steered by the simulator itself.

Proof that a task is solvable in our physics does not need a policy that works everywhere; it needs,
from each noisy start, a trajectory of the real simulator that reaches the goal. This module finds one
by policy-guided predictive sampling (model-predictive control with the simulator as its exact model):

* Every env of a batch holds the same state (the episode's "root"). Rollout 0 follows the run's mean
  action, the others actions sampled from its Gaussian, for `horizon` steps.
* A rollout that reaches the task's success ends the search: the root's trajectory followed by that
  rollout's steps is the episode. Otherwise the rollout with the largest return over the horizon among
  those that did not fail (fall, slide, tip, run out of time) is kept for its first `commit` steps, its
  state after them becomes every env's new root, and the search goes on.
* When every rollout of a round fails, the search backs up: kept segments are undone and the round drawn
  again from the earlier root, one segment the first time, twice as many each time the search fails again
  before it gets further than it got before (at most `backtracks` times per episode). An episode fails when
  the search has no kept segment left to undo or no backtracks left, or when its step count reaches the
  task's limit.

The committed actions are a plain open-loop action sequence from the episode's start state: `replay`
steps a fresh copy of the start through them and must reach the same success (MuJoCo is deterministic
for a given state and control). The planner reads the whole simulator state and steps copies of it, so
it is a feasibility controller only, never a benchmark method (the card labels its rows "planner").
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

NEVER = -1e18
"""The score of a rollout that failed: below every return."""


class PlanReplayError(RuntimeError):
    """A planned episode that succeeded in the search did not succeed when replayed from its start."""


@dataclass
class PlannerConfig:
    samples: int = 32
    """Rollouts per planning round: the batch size of the planner's env."""
    horizon: int = 24
    """Steps each rollout looks ahead."""
    commit: int = 8
    """Steps of the best rollout kept per round (1 <= commit <= horizon)."""
    backtracks: int = 64
    """Rounds per episode in which every rollout failed and the last kept segment was undone."""
    noise: float = 1.0
    """Scale of the sampled rollouts' deviation from the policy's mean action (1: the policy's own Gaussian)."""

    def __post_init__(self):
        if self.samples < 2:
            raise ValueError(f"planner samples={self.samples}: needs at least 2 rollouts (the mean and one sample)")
        if not 1 <= self.commit <= self.horizon:
            raise ValueError(f"planner commit={self.commit} must lie in [1, horizon={self.horizon}]")


@dataclass
class PlannedEpisode:
    success: bool
    length: int
    """Env steps of the committed trajectory (up to the success step when it succeeded)."""
    rounds: int
    actions: np.ndarray = field(repr=False)
    """(length, num_actions) the committed actions, in order."""
    start: dict[str, Any] = field(repr=False)
    """The env state (row 0 of `PlannerEnv.get_state`) the episode started from."""
    sim_steps: int = 0
    """Env steps the search cost (every rollout of every round)."""
    backtracks: int = 0
    """Rounds whose rollouts all failed, after which the last kept segment was undone."""


def broadcast_state(state: dict[str, Any], row: int, n: int) -> dict[str, Any]:
    """`state` (`VTDexEnv.get_state`) with every per-env array replaced by `n` copies of its row `row`."""
    def take(v):
        if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == n:
            return np.repeat(v[row:row + 1], n, axis=0)
        return v

    out: dict[str, Any] = {}
    for key, value in state.items():
        if isinstance(value, dict) and key != "rng":
            out[key] = {k: take(v) for k, v in value.items()}
        else:
            out[key] = take(value)
    return out


class Planner:
    """Policy-guided predictive sampling on `env` (a numpy-mode `VTDexEnv` of one object, `config.samples`
    envs) with `vec` its rsl_rl adapter and `policy` a `RunPolicy` of the same run."""

    def __init__(self, env, vec, policy, config: PlannerConfig | None = None):
        self.env, self.vec, self.policy = env, vec, policy
        self.config = config or PlannerConfig(samples=env.num_envs)
        if env.num_envs != self.config.samples:
            raise ValueError(f"the planner's env has {env.num_envs} envs; PlannerConfig.samples is "
                             f"{self.config.samples}: build the env with one env per rollout")
        if getattr(env, "_device_mode", False):
            raise ValueError("the planner steps numpy-mode envs (array_backend 'numpy'); this env is in torch mode")
        if len(set(np.asarray(env.object_index).tolist())) != 1:
            raise ValueError("the planner's env must hold one object in every env (build it with objects=[NAME])")

    def _set_root(self, state: dict[str, Any], row: int) -> None:
        root = broadcast_state(state, row, self.env.num_envs)
        root["rng"] = self.env.rng.bit_generator.state  # fresh observation noise in every round
        self.env.set_state(root)
        self.vec.sync_observations()

    def episode(self, seed: int) -> PlannedEpisode:
        """Plan one episode from env 0's noisy reset under `seed`."""
        import torch

        env, vec, cfg = self.env, self.vec, self.config
        n = env.num_envs
        env.reset(seed=seed)
        torch.manual_seed(seed)
        start = broadcast_state(env.get_state(), 0, n)
        committed: list[np.ndarray] = []
        roots: list[tuple[dict[str, Any], int]] = [(start, 0)]  # (a batch state, the row that is the root)
        rounds = sim_steps = backtracks = streak = frontier = 0
        limit = int(env.episode_length)

        def done(success: bool) -> PlannedEpisode:
            return PlannedEpisode(success, len(committed), rounds, np.array(committed, np.float32).reshape(
                len(committed), env.num_actions), start, sim_steps, backtracks)

        while True:
            state, row = roots[-1]
            self._set_root(state, row)
            rounds += 1
            score = np.zeros(n)
            failed = np.zeros(n, dtype=bool)
            success_at = np.full(n, -1)
            taken = np.zeros((cfg.horizon, n, env.num_actions), np.float32)
            snapshot = None
            obs = vec.get_observations()
            for h in range(cfg.horizon):
                with torch.inference_mode():
                    mean = self.policy(obs)
                    sampled = self.policy(obs, stochastic=True)
                    actions = mean + cfg.noise * (sampled - mean)
                    actions[0] = mean[0]
                    actions = actions.clamp(-1.0, 1.0)
                taken[h] = actions.cpu().numpy()
                obs, reward, _, _ = vec.step(actions)
                sim_steps += n
                live = ~failed & (success_at < 0)
                reward = reward.cpu().numpy()
                score[live] += reward[live]
                ended = np.zeros(n, dtype=bool)
                ep = env.last_episode
                if ep is not None:
                    ended[ep["ids"]] = True
                    won = np.zeros(n, dtype=bool)
                    won[ep["ids"]] = ep["success"]
                    now_success = np.where(ended, won, env.success_buf)
                else:
                    now_success = env.success_buf.copy()
                success_at[live & now_success] = h
                failed |= live & ended & ~now_success
                if h == cfg.commit - 1:
                    snapshot = env.get_state()
                if (success_at >= 0).any() or failed.all():
                    break
            if (success_at >= 0).any():
                k = int(np.argmin(np.where(success_at >= 0, success_at, cfg.horizon + 1)))
                committed.extend(taken[:success_at[k] + 1, k])
                return done(True)
            alive = ~failed
            if snapshot is None or not alive.any():  # every rollout failed: undo the last kept segment
                if len(roots) == 1 or backtracks >= cfg.backtracks:
                    best = int(np.argmax(np.where(failed, NEVER, score)))
                    committed.extend(taken[:h + 1, best])
                    return done(False)
                backtracks += 1
                streak += 1
                undo = min(2 ** (streak - 1), len(roots) - 1)
                del roots[len(roots) - undo:]
                del committed[len(committed) - undo * cfg.commit:]
                continue
            k = int(np.argmax(np.where(alive, score, NEVER)))
            committed.extend(taken[:cfg.commit, k])
            if len(committed) > frontier:  # further than before: the next dead end backs up one segment again
                frontier, streak = len(committed), 0
            if len(committed) >= limit:
                return done(False)
            roots.append((snapshot, k))


def replay(env, episode: PlannedEpisode) -> tuple[bool, int]:
    """Step env 0 of `env` (the planner's env or another of the same object and size) from the episode's
    start through its committed actions; (success reached, the step it was first reached at, else -1)."""
    n = env.num_envs
    state = broadcast_state(episode.start, 0, n)
    state["rng"] = env.rng.bit_generator.state
    env.set_state(state)
    for t, a in enumerate(episode.actions):
        _, _, _, _, info = env.step(np.repeat(a[None], n, axis=0))
        ep = env.last_episode
        ended = ep is not None and 0 in set(np.asarray(ep["ids"]).tolist())
        won = bool(ep["success"][list(ep["ids"]).index(0)]) if ended else bool(info["success"][0])
        if won:
            return True, t
        if ended:
            return False, -1
    return False, -1


def plan_object(run_dir: str, obj: str, split: str, episodes: int = 20, seed: int = 777,
                config: PlannerConfig | None = None, checkpoint: str | None = None, verify: bool = True,
                log=print) -> dict[str, Any]:
    """Plan `episodes` episodes on object `obj` of `split` with the run in `run_dir` as the guide; episode e
    starts from env 0's noisy reset under seed `seed + e`. With `verify`, every successful episode is
    replayed open loop from its start and must succeed again. Returns the object's entry for a card."""
    import dataclasses

    from .rl.checkpointing import load_policy, prepare_torch
    from .rl.run_config import run_config_from_dir
    from .rl.env_factory import build_run_env

    cfg = run_config_from_dir(run_dir)
    config = config or PlannerConfig()
    # the planner copies whole simulator states between envs: MuJoCo on the CPU, numpy arrays (a run trained
    # with MuJoCo Warp plans here too; its physics are the same model)
    cfg = dataclasses.replace(cfg, backend="cpu", device="cpu", array_backend="numpy")
    prepare_torch(cfg)
    env, vec, _ = build_run_env(cfg, config.samples, seed, split, objects=[obj], dr=False)
    try:
        policy = load_policy(run_dir, checkpoint=checkpoint, obs=vec.get_observations(),
                             num_actions=env.num_actions, config=cfg)
        planner = Planner(env, vec, policy, config)
        results = []
        t0 = time.perf_counter()
        for e in range(episodes):
            ep = planner.episode(seed + e)
            if verify and ep.success:
                ok, _ = replay(env, ep)
                if not ok:
                    raise PlanReplayError(f"planned episode {e} on {obj} succeeded in the search but not when its "
                                       "actions were replayed from its start: the simulation is not deterministic "
                                       "here (threads? an unstable reset?)")
            results.append(ep)
            log(f"{cfg.task} planner on {obj} episode {e}: {'success' if ep.success else 'failure'} after "
                f"{ep.length} steps, {ep.rounds} rounds, {ep.backtracks} backtracks")
        wall = time.perf_counter() - t0
    finally:
        env.close()
    wins = [r for r in results if r.success]
    return {"success_rate": len(wins) / len(results), "episodes": len(results), "split": split,
            "mean_success_length": float(np.mean([r.length for r in wins])) if wins else None,
            "search_env_steps": int(sum(r.sim_steps for r in results)), "wall_s": round(wall, 1),
            "replayed": bool(verify)}
