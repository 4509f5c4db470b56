"""Calibration cards: is a task hard for chance, solvable, and what does each reward term weigh?

`vtdex calibrate --task T` rolls out, on the seen and the unseen objects,

* ``zero``: the zero action (every joint target at the middle of its range),
* ``random``: actions drawn uniformly from [-1, 1] every step,
* ``smoothed_random``: the same random actions through a moving average of the joint targets
  (``EnvConfig.action_ema``), which explores with slower, larger finger motions,
* optionally ``feasibility``: an open-loop periodic finger motion found by a cross-entropy search
  on each object (a proof that the task can be solved in our physics), replayed from fresh resets,
* optionally ``feasibility_policy``: a closed-loop controller, the actor of a trained run (typically
  ``vtdex train --actor-privileged``: PPO given the task's privileged state) with its mean action or
  with sampled actions, evaluated per object from fresh noisy resets against FEASIBILITY_TARGET,

and reports success per object and split, the mean per-episode maximum task progress, the mean
per-step value of every reward term under the random policy, and the physics cost in env steps/s.
The card is written as JSON and Markdown (`docs/calibration/<task>.md`).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass

import numpy as np

POLICIES = ("zero", "random", "smoothed_random")
FEASIBILITY_TARGET = 0.9
"""Success a feasibility controller must reach on every seen and unseen object."""
SMOOTH_EMA = 0.25


@dataclass
class RolloutResult:
    success: np.ndarray  # (n_objects,) success rate
    progress_max: np.ndarray  # (n_objects,) mean per-episode maximum progress
    episodes: np.ndarray  # (n_objects,)
    reward_terms: dict  # term -> mean per step
    env_steps_per_s: float


def _env(task: str, split: str, num_envs: int, seed: int, action_ema: float = 1.0, objects=None, nthread: int = 0,
         task_set: dict | None = None):
    from .rl.env_factory import make_env

    return make_env(task, num_envs, seed, split, nthread=nthread, objects=objects, action_ema=action_ema,
                    task_set=task_set)


def envs_for(n_objects: int, episodes: int, cap: int = 64) -> int:
    """A multiple of the object count: the same number of envs for every object."""
    n = max(n_objects, min(cap, n_objects * episodes))
    return int(np.ceil(n / n_objects) * n_objects)


def rollout(env, policy, episodes: int) -> RolloutResult:
    """Step `env` with `policy(t, obs) -> actions` until every object has `episodes` finished episodes, counted
    as an evaluation counts them (`rl.evaluate.EpisodeTally`: each env's first episodes, whatever their lengths)."""
    from .rl.evaluate import EpisodeTally

    n_obj = len(env.objects)
    tally = EpisodeTally(env.num_envs, n_obj, episodes)
    sums: dict[str, float] = {}
    steps = 0
    obs, _ = env.reset(seed=env.cfg.seed)
    t0 = time.perf_counter()
    t = 0
    while not tally.complete:
        obs, _, _, _, info = env.step(policy(t, obs))
        t += 1
        steps += env.num_envs
        for k, v in info["reward_terms"].items():
            sums[k] = sums.get(k, 0.0) + float(np.mean(v))
        ep = info.get("episode")
        if ep is not None:
            tally.add(ep["ids"], ep["object"], ep["success"], ep["progress_max"])
    elapsed = time.perf_counter() - t0
    counts, succ, prog = tally.per_object()
    return RolloutResult(succ / counts, prog, counts, {k: v / t for k, v in sums.items()}, steps / elapsed)


def make_policy(kind: str, num_envs: int, num_actions: int, seed: int):
    rng = np.random.default_rng(seed)
    if kind == "zero":
        zeros = np.zeros((num_envs, num_actions), np.float32)
        return lambda t, obs: zeros
    if kind in ("random", "smoothed_random"):
        return lambda t, obs: rng.uniform(-1.0, 1.0, size=(num_envs, num_actions)).astype(np.float32)
    raise ValueError(f"unknown calibration policy {kind!r}; choose one of {', '.join(POLICIES)}")


# -- feasibility: an open-loop motion found by a cross-entropy search --------------------------------------
MOTION_FAMILIES = ("periodic", "keyframe")


@dataclass
class Motion:
    """a_t = clip(offset + amplitude * sin(2 pi t / period + phase), -1, 1), per action dimension."""

    offset: np.ndarray
    amplitude: np.ndarray
    phase: np.ndarray
    period: float

    def actions(self, t: int) -> np.ndarray:
        return periodic_actions(self.offset, self.amplitude, self.phase, t, self.period)

    def to_dict(self) -> dict:
        return {"offset": self.offset.tolist(), "amplitude": self.amplitude.tolist(), "phase": self.phase.tolist(),
                "period_steps": self.period}


@dataclass
class KeyframeMotion:
    """A one-shot open-loop motion: actions interpolated linearly between `keys` (K, A), the k-th reached
    at step k * (horizon - 1) / (K - 1) and the last one held after `horizon` steps. A throw, a flick or
    a push-and-stop is not periodic; this family finds them where the periodic one cannot."""

    keys: np.ndarray
    horizon: int

    def actions(self, t) -> np.ndarray:
        """(A,) actions at step `t`, or (N, A) for an array of N steps (any shape, e.g. (N, 1))."""
        steps = np.ravel(np.asarray(t))
        out = keyframe_actions(np.broadcast_to(self.keys, (len(steps),) + self.keys.shape), steps, self.horizon)
        return out[0] if np.ndim(t) == 0 else out

    def to_dict(self) -> dict:
        return {"family": "keyframe", "keys": self.keys.tolist(), "horizon_steps": int(self.horizon)}


def keyframe_actions(keys: np.ndarray, t, horizon: int) -> np.ndarray:
    """keys (P, K, A), t a step (or one step per candidate, shape (P,)): (P, A) float32 actions."""
    k = keys.shape[1]
    u = np.clip(np.asarray(t, dtype=np.float64), 0, horizon - 1) * (k - 1) / max(horizon - 1, 1)
    lo = np.minimum(np.floor(u).astype(int), k - 1)
    hi = np.minimum(lo + 1, k - 1)
    w = np.broadcast_to(u - lo, (keys.shape[0],))[:, None]
    idx = np.arange(keys.shape[0])
    lo, hi = np.broadcast_to(lo, (keys.shape[0],)), np.broadcast_to(hi, (keys.shape[0],))
    return np.clip((1.0 - w) * keys[idx, lo] + w * keys[idx, hi], -1, 1).astype(np.float32)


def motion_from_dict(d: dict):
    """A card's stored motion (`Motion` or `KeyframeMotion`)."""
    if d.get("family") == "keyframe":
        return KeyframeMotion(np.array(d["keys"], dtype=float), int(d["horizon_steps"]))
    return Motion(np.array(d["offset"]), np.array(d["amplitude"]), np.array(d["phase"]), d["period_steps"])


def motion_to_dict(m) -> dict:
    return m.to_dict()


def periodic_actions(offset, amplitude, phase, t, period: float) -> np.ndarray:
    """clip(offset + amplitude * sin(2 pi t / period + phase), -1, 1) as float32 actions."""
    return np.clip(offset + amplitude * np.sin(2 * np.pi * t / period + phase), -1, 1).astype(np.float32)


def _batch_actions(params: np.ndarray, t: int, period: float) -> np.ndarray:
    """params (P, 3, A): offset, amplitude, phase per candidate."""
    return periodic_actions(params[:, 0], params[:, 1], params[:, 2], t, period)


def search_motion(task: str, obj: str, population: int = 32, generations: int = 8, elite: int = 6,
                  period_steps: float = 20.0, seed: int = 0, horizon: int | None = None,
                  nthread: int = 0, resets: int = 4, log=None, family: str = "periodic",
                  keyframes: int = 6) -> tuple[Motion | KeyframeMotion, float]:
    """Cross-entropy search over open-loop motions on one object: periodic ones (`Motion`, per joint
    offset, amplitude and phase) or, with ``family="keyframe"``, one-shot ones (`KeyframeMotion`,
    `keyframes` action vectors spread over the horizon).

    Fitness = the mean over `resets` noisy resets of the episode's maximum progress, so that the
    motion found does not depend on one lucky start (one reset per candidate finds motions that
    succeed from about one start in eight). Returns the best motion and its fitness.
    """
    if family not in MOTION_FAMILIES:
        raise ValueError(f"motion family must be one of {MOTION_FAMILIES}, got {family!r}")
    if family == "keyframe" and keyframes < 2:
        raise ValueError(f"a keyframe motion needs at least 2 keyframes, got {keyframes}")
    env = _env(task, "seen", population * resets, seed, objects=(obj,), nthread=nthread)
    a_dim = env.num_actions
    horizon = horizon or env.episode_length
    rng = np.random.default_rng(seed)
    if family == "periodic":
        mean = np.zeros((3, a_dim))
        mean[1] = 0.5
        std = np.stack([np.full(a_dim, 0.5), np.full(a_dim, 0.3), np.full(a_dim, np.pi)])
        floor = np.array([0.05, 0.03, 0.1])[:, None]
    else:
        mean = np.zeros((keyframes, a_dim))
        std = np.full((keyframes, a_dim), 0.6)
        floor = np.full((keyframes, 1), 0.05)
    best, best_fit = None, -np.inf
    for g in range(generations):
        params = mean + std * rng.standard_normal((population,) + mean.shape)
        if family == "periodic":
            params[:, 1] = np.abs(params[:, 1])
        else:
            params = np.clip(params, -1.0, 1.0)
        env.reset(seed=seed + g)
        n = population * resets
        fit = np.full(n, -np.inf)
        done_any = np.zeros(n, bool)
        tiled = np.repeat(params, resets, axis=0)
        for t in range(horizon):
            acts = _batch_actions(tiled, t, period_steps) if family == "periodic" else \
                keyframe_actions(tiled, t, horizon)
            _, _, term, trunc, info = env.step(acts)
            fit = np.where(done_any, fit, np.maximum(fit, env.episode_progress_max))
            ep = info.get("episode")
            if ep is not None:  # keep the finished episode's maximum, then ignore the fresh one
                fit[ep["ids"]] = np.where(done_any[ep["ids"]], fit[ep["ids"]],
                                          np.maximum(fit[ep["ids"]], ep["progress_max"]))
                done_any[ep["ids"]] = True
        fit = fit.reshape(population, resets).mean(axis=1)
        order = np.argsort(-fit)
        el = params[order[:elite]]
        mean, std = el.mean(axis=0), el.std(axis=0) + floor
        if fit[order[0]] > best_fit:
            best_fit, best = float(fit[order[0]]), params[order[0]].copy()
        if log:
            log(f"  {obj}: generation {g + 1}/{generations}: best {fit[order[0]]:.2f}, elite mean "
                f"{fit[order[:elite]].mean():.2f}")
    env.close()
    if family == "keyframe":
        return KeyframeMotion(best, horizon), best_fit
    return Motion(best[0], best[1], best[2], period_steps), best_fit


def replay_motion(task: str, split: str, obj: str, motion: "Motion | KeyframeMotion", episodes: int, seed: int,
                  nthread: int = 0, task_set: dict | None = None) -> RolloutResult:
    """Replay `motion` in `episodes` envs from fresh noisy resets; the first episode of every env counts.
    `task_set`: task config overrides, e.g. ``{"placement": "object"}`` for motions found under that mount."""
    env = _env(task, split, episodes, seed, objects=(obj,), nthread=nthread, task_set=task_set)
    env.reset(seed=seed)
    done = np.zeros(episodes, bool)
    succ = np.zeros(episodes)
    prog = np.zeros(episodes)
    steps = 0
    t0 = time.perf_counter()
    while not done.all():
        t = env.progress_buf.copy()  # every env's motion clock starts at its own reset
        *_, info = env.step(motion.actions(t[:, None]))
        steps += episodes
        ep = info.get("episode")
        if ep is not None:
            first = ~done[ep["ids"]]
            ids = ep["ids"][first]
            succ[ids] = ep["success"][first]
            prog[ids] = ep["progress_max"][first]
            done[ids] = True
    rate = steps / (time.perf_counter() - t0)
    env.close()
    return RolloutResult(np.array([succ.mean()]), np.array([prog.mean()]), np.array([episodes]), {}, rate)


# -- the card -----------------------------------------------------------------------------------------------
def calibrate(task: str, episodes: int = 100, seed: int = 0, feasibility: bool = False,
              feasibility_episodes: int = 10, generations: int = 8, population: int = 24,
              nthread: int = 0, log=print, resets: int = 4, horizon: int | None = None,
              objects: tuple[str, ...] | None = None, card: dict | None = None, motion_family: str = "periodic",
              keyframes: int = 6) -> dict:
    """Build a calibration card. With `card` (an existing card of the same task) the chance policies are
    not rolled out again: only the feasibility search runs, on `objects` (default all), and its
    per-object results are merged into that card."""
    from .tasks.registry import make_task

    t = make_task(task)
    if objects:
        known = set(t.object_names("seen")) | set(t.object_names("unseen"))
        bad = [o for o in objects if o not in known]
        if bad:
            raise ValueError(f"calibrate --objects: {', '.join(bad)} not among {task}'s objects "
                             f"({', '.join(sorted(known))})")
    if card is not None:
        if card.get("task") != task:
            raise ValueError(f"the existing card is for task {card.get('task')!r}, not {task!r}")
        feasibility = True
    else:
        card = {"task": task, "episodes_per_split": episodes, "seed": seed, "smooth_ema": SMOOTH_EMA,
                "policies": {}, "reward_terms_random": {}, "env_steps_per_s": {}}
    for split in ("seen", "unseen"):
        if card.get("policies", {}).get("random", {}).get(split) is not None:
            continue
        names = t.object_names(split)
        per_object = int(np.ceil(episodes / len(names)))  # at least `episodes` episodes per split
        for kind in POLICIES:
            n_env = envs_for(len(names), per_object)
            env = _env(task, split, n_env, seed, action_ema=SMOOTH_EMA if kind == "smoothed_random" else 1.0,
                       nthread=nthread)
            res = rollout(env, make_policy(kind, n_env, env.num_actions, seed), per_object)
            env.close()
            entry = card["policies"].setdefault(kind, {})
            entry[split] = {"success_rate": float(np.mean(res.success)), "episodes": int(res.episodes.sum()),
                            "mean_progress_max": float(np.mean(res.progress_max)),
                            "objects": {n: {"success_rate": float(s), "mean_progress_max": float(p)}
                                        for n, s, p in zip(names, res.success, res.progress_max)}}
            if kind == "random":
                card["reward_terms_random"][split] = res.reward_terms
            card["env_steps_per_s"].setdefault(kind, {})[split] = res.env_steps_per_s
            log(f"{task} {split:6s} {kind:16s} success {100 * np.mean(res.success):5.1f}%  "
                f"max progress {np.mean(res.progress_max):.3f}  ({res.env_steps_per_s:,.0f} env steps/s)")
    if feasibility:
        card.setdefault("feasibility", {})
        search = {"population": population, "generations": generations, "resets": resets,
                  "horizon": horizon, "replays": feasibility_episodes, "family": motion_family}
        if motion_family == "keyframe":
            search["keyframes"] = keyframes
        if motion_family == "periodic":
            card["feasibility_search"] = search
        else:
            card.setdefault("feasibility_searches", {})[motion_family] = search
        for split in ("seen", "unseen"):
            per = card["feasibility"].get(split, {}).get("objects", {})
            for name in t.object_names(split):
                if objects and name not in objects:
                    continue
                motion, fit = search_motion(task, name, population=population, generations=generations, seed=seed,
                                            nthread=nthread, log=log, resets=resets, horizon=horizon,
                                            family=motion_family, keyframes=keyframes)
                res = replay_motion(task, split, name, motion, feasibility_episodes, seed + 1, nthread=nthread)
                found = {"search_best_progress": fit, "success_rate": float(res.success[0]),
                         "mean_progress_max": float(res.progress_max[0]), "episodes": int(res.episodes[0]),
                         "family": motion_family, "motion": motion_to_dict(motion)}
                old = per.get(name)
                kept = old is not None and old.get("family", "periodic") != motion_family and \
                    (old["success_rate"], old["mean_progress_max"]) > (found["success_rate"], found["mean_progress_max"])
                if not kept:  # a motion of another family is replaced only by a better one
                    per[name] = found
                log(f"{task} {split} feasibility {name}: {100 * res.success[0]:.0f}% of {int(res.episodes[0])} "
                    f"(search best progress {fit:.2f}, {motion_family})"
                    + (f"; kept the card's {old.get('family', 'periodic')} motion ({100 * old['success_rate']:.0f}%)"
                       if kept else ""))
            if per:
                card["feasibility"][split] = {
                    "success_rate": float(np.mean([p["success_rate"] for p in per.values()])), "objects": per,
                    "objects_searched": len(per), "objects_total": len(t.object_names(split))}
    return card


def _run_path(run_dir: str) -> str:
    """`run_dir` relative to the working directory when it lies inside it (a controller published in the
    repository, `vtdex publish`, stays valid in any clone), else absolute."""
    path = os.path.abspath(run_dir)
    rel = os.path.relpath(path)
    return path if rel == os.pardir or rel.startswith(os.pardir + os.sep) else rel


def _controller_config(card: dict, run_dir: str):
    """The run config of a feasibility controller or planner guide in `run_dir`, refused unless it is a run of
    the card's task trained at most with reward-only changes (it must solve the task as the card measures it)."""
    from .rl.run_config import run_config_from_dir
    from .tasks.registry import get_task_class

    cfg = run_config_from_dir(run_dir)
    if cfg.task != card["task"]:
        raise ValueError(f"--feasibility-run {run_dir} is a {cfg.task!r} run; the card is for {card['task']!r}")
    reward_only = get_task_class(cfg.task).reward_only_fields
    changed = sorted(k for k in cfg.task_set if k.split(".", 1)[0] not in reward_only)
    if changed:
        raise ValueError(f"--feasibility-run {run_dir} was trained on a changed task (task_set {cfg.task_set}: "
                         f"{', '.join(changed)} change more than its reward); a feasibility controller must solve "
                         f"the task as the card measures it (fields that may differ: {', '.join(reward_only)})")
    return cfg


def add_feasibility_policy(card: dict, run_dir: str, episodes: int = 20, seed: int = 12345,
                           num_envs: int | None = None, log=print, stochastic: bool = False,
                           command: str | None = None) -> dict:
    """Evaluate the run in `run_dir` per object on both splits (mean action, or with `stochastic` actions
    sampled from its Gaussian; fresh noisy resets) and store it in ``card["feasibility_policy"]`` with
    how many objects reach FEASIBILITY_TARGET. The mean and the sampled controller each go into the card
    (``feasibility_policy`` is the better of the two by objects at target, then by success). A run trained
    on a few of the task's objects (`vtdex train --object`) is a specialist: it is evaluated on those alone
    and kept in ``card["feasibility_specialists"]``. ``card["feasibility_best"]`` takes, per object, the best
    of all of them. `command` is stored with the entry."""
    from .rl.evaluate import evaluate

    cfg = _controller_config(card, run_dir)
    if cfg.objects:  # a specialist: trained (often fine-tuned, `vtdex train --init-from`) on a few objects
        return _add_specialist(card, run_dir, cfg, episodes, seed, num_envs, log, stochastic, command)
    res = evaluate(run_dir, "both", episodes=episodes, num_envs=num_envs, seed=seed, stochastic=stochastic)
    entry = _controller_entry(run_dir, cfg, res["iteration"], episodes, seed, stochastic, command)
    for split, e in res["splits"].items():
        rates = [o["success_rate"] for o in e["objects"].values()]
        entry[split] = {"success_rate": e["success_rate"], "objects": e["objects"],
                        "objects_at_target": int(sum(r >= FEASIBILITY_TARGET for r in rates)),
                        "objects_total": len(rates), "min_object_success": float(min(rates))}
        log(f"{card['task']} {split} feasibility policy: {100 * e['success_rate']:.1f}%, "
            f"{entry[split]['objects_at_target']} of {len(rates)} objects >= {100 * FEASIBILITY_TARGET:.0f}% "
            f"(lowest {100 * min(rates):.0f}%)")
    kind = entry["actions"]
    kept = {k: e for k, e in card.get("feasibility_policies", {}).items()
            if (e["run"], e["iteration"]) == (entry["run"], entry["iteration"])}  # another run / checkpoint: replaced
    card["feasibility_policies"] = {**kept, kind: entry}

    def score(e):
        return (sum(e[s]["objects_at_target"] for s in ("seen", "unseen")),
                sum(e[s]["success_rate"] for s in ("seen", "unseen")))

    card["feasibility_policy"] = max(card["feasibility_policies"].values(), key=score)
    update_best_per_object(card)
    return card


def _controller_entry(run_dir, cfg, iteration, episodes, seed, stochastic, command) -> dict:
    """What a card stores about a closed-loop controller, besides its rates."""
    from .rl.env_factory import policy_groups
    from .tasks.registry import get_task_class

    preset = cfg.resolved_preset()
    sees_privileged = "privileged" in policy_groups(cfg.method, get_task_class(cfg.task), cfg.privileged,
                                                     cfg.actor_privileged)  # hand-over's actor always does
    entry = {"run": _run_path(run_dir), "method": cfg.method, "actor_privileged": sees_privileged,
             "iteration": iteration, "env_steps": int(iteration * preset.num_envs * preset.num_steps_per_env),
             "episodes_per_object": episodes, "seed": seed, "target": FEASIBILITY_TARGET,
             "actions": "sampled" if stochastic else "mean"}
    if cfg.task_set:  # reward-only overrides: success and termination are the task's own
        entry["trained_reward_set"] = dict(cfg.task_set)
    if command:
        entry["command"] = command
    return entry


def _add_specialist(card, run_dir, cfg, episodes, seed, num_envs, log, stochastic, command) -> dict:
    """Evaluate a run trained on a few of the task's own objects on exactly those and keep it in
    ``card["feasibility_specialists"]`` (one entry per run folder and action kind)."""
    from .rl.evaluate import evaluate
    from .tasks.registry import get_task_class

    task = get_task_class(cfg.task)()
    split_of = {name: split for split in ("seen", "unseen") for name in task.object_names(split)}
    foreign = [o for o in cfg.objects if o not in split_of]
    if foreign:
        raise ValueError(f"--feasibility-run {run_dir} was trained on {', '.join(foreign)}, not among the task's "
                         f"seen or unseen objects; a card measures only those")
    res = evaluate(run_dir, objects=tuple(cfg.objects), episodes=episodes, num_envs=num_envs, seed=seed,
                   stochastic=stochastic)
    (objs,) = [e["objects"] for e in res["splits"].values()]
    entry = _controller_entry(run_dir, cfg, res["iteration"], episodes, seed, stochastic, command)
    entry["init_from"] = _run_path(cfg.init_from) if cfg.init_from else None
    entry["objects"] = {name: {**o, "split": split_of[name]} for name, o in objs.items()}
    for name, o in objs.items():
        log(f"{card['task']} specialist {entry['run']} ({entry['actions']} actions) on {name}: "
            f"{100 * o['success_rate']:.0f}% of {o['episodes']}")
    card.setdefault("feasibility_specialists", {})[f"{entry['run']}|{entry['actions']}"] = entry
    update_best_per_object(card)
    return card


def add_feasibility_planner(card: dict, run_dir: str, objects=None, episodes: int = 20, seed: int = 777,
                            config=None, log=print, command: str | None = None) -> dict:
    """Plan `episodes` episodes per object with the run in `run_dir` as the planner's guide (`planner.py`:
    policy-guided predictive sampling on the simulator itself, every success replayed open loop) and keep it
    in ``card["feasibility_planners"]``. `objects`: names of the task's objects (default: the run's own
    objects for a specialist, else every seen and unseen object)."""
    from .planner import PlannerConfig, plan_object
    from .tasks.registry import get_task_class

    cfg = _controller_config(card, run_dir)
    task = get_task_class(cfg.task)()
    split_of = {name: split for split in ("seen", "unseen") for name in task.object_names(split)}
    names = list(objects or cfg.objects or split_of)
    foreign = [o for o in names if o not in split_of]
    if foreign:
        raise ValueError(f"planner objects {', '.join(foreign)} are not among {cfg.task}'s seen or unseen objects "
                         f"({', '.join(split_of)})")
    config = config or PlannerConfig()
    key = f"{_run_path(run_dir)}|planner"
    entry = card.setdefault("feasibility_planners", {}).get(key) or {}
    entry.update({"run": _run_path(run_dir), "method": cfg.method, "episodes_per_object": episodes, "seed": seed,
                  "target": FEASIBILITY_TARGET, "samples": config.samples, "horizon": config.horizon,
                  "commit": config.commit, "backtracks": config.backtracks, "noise": config.noise})
    if cfg.task_set:
        entry["trained_reward_set"] = dict(cfg.task_set)
    if command:
        entry["command"] = command
    objs = entry.setdefault("objects", {})
    for name in names:
        objs[name] = plan_object(run_dir, name, split_of[name], episodes=episodes, seed=seed, config=config,
                                 log=lambda *a, **k: None)
        log(f"{card['task']} planner guided by {entry['run']} on {name}: {100 * objs[name]['success_rate']:.0f}% of "
            f"{episodes} ({objs[name]['wall_s']:.0f} s)")
    card["feasibility_planners"][key] = entry
    update_best_per_object(card)
    return card


def update_best_per_object(card: dict) -> dict:
    """``card["feasibility_best"]``: per split and object, the best success of any closed-loop policy in the
    card (the generalist's mean and sampled rows, and every specialist trained on that object), which policy it
    is, and how many objects reach FEASIBILITY_TARGET that way. When the card has planner rows
    (`add_feasibility_planner`), ``card["feasibility_best_planned"]`` does the same over the policies and the
    planners together (the planner searches on the simulator: it is kept apart from what a policy does)."""
    def summary(best):
        return {split: {"objects": objs, "objects_total": len(objs),
                        "objects_at_target": int(sum(o["success_rate"] >= FEASIBILITY_TARGET for o in objs.values()))}
                for split, objs in best.items()}

    def offer(best, split, name, rate, episodes, label):
        old = best[split].get(name)
        if old is None or rate > old["success_rate"]:
            best[split][name] = {"success_rate": float(rate), "episodes": int(episodes), "controller": label}

    best: dict = {"seen": {}, "unseen": {}}
    for kind, e in card.get("feasibility_policies", {}).items():
        for split in ("seen", "unseen"):
            for name, o in e[split]["objects"].items():
                offer(best, split, name, o["success_rate"], o["episodes"], f"generalist ({kind})")
    for e in card.get("feasibility_specialists", {}).values():
        for name, o in e["objects"].items():
            offer(best, o["split"], name, o["success_rate"], o["episodes"], f"specialist {e['run']} ({e['actions']})")
    if any(best.values()):
        card["feasibility_best"] = summary(best)
    else:
        card.pop("feasibility_best", None)
    planners = card.get("feasibility_planners", {})
    if not planners:
        card.pop("feasibility_best_planned", None)
        return card
    planned = {split: dict(objs) for split, objs in best.items()}
    for e in planners.values():
        for name, o in e["objects"].items():
            offer(planned, o["split"], name, o["success_rate"], o["episodes"], f"planner guided by {e['run']}")
    card["feasibility_best_planned"] = summary(planned)
    return card


def _best_table(best: dict, title: str) -> list[str]:
    """Markdown lines of a best-controller-per-object summary (`update_best_per_object`) under `title`."""
    at = sum(best[s]["objects_at_target"] for s in ("seen", "unseen"))
    total = sum(best[s]["objects_total"] for s in ("seen", "unseen"))
    lines = ["", f"{title}: **{at} of {total} objects** >= {100 * FEASIBILITY_TARGET:.0f}%.", "",
             "| split | object | success | controller | target met |", "|---|---|---|---|---|"]
    for split in ("seen", "unseen"):
        for name, o in best[split]["objects"].items():
            ok = "yes" if o["success_rate"] >= FEASIBILITY_TARGET else "no"
            lines.append(f"| {split} | {name} | {100 * o['success_rate']:.0f}% ({o['episodes']} ep.) | "
                         f"{o['controller']} | {ok} |")
    return lines


def card_markdown(card: dict, command: str) -> str:
    lines = [f"# Calibration card: `{card['task']}`", "", f"Produced by `{command}` "
             f"(at least {card['episodes_per_split']} episodes per split and policy, the same number on every "
             f"object; seed {card['seed']}).", "",
             "| policy | seen success | unseen success | seen mean max progress | unseen mean max progress | env steps/s |",
             "|---|---|---|---|---|---|"]
    for kind, entry in card["policies"].items():
        s, u = entry["seen"], entry["unseen"]
        sps = card["env_steps_per_s"][kind]["seen"]
        label = kind if kind != "smoothed_random" else f"smoothed_random (target EMA {card['smooth_ema']})"
        lines.append(f"| {label} | {100 * s['success_rate']:.1f}% | {100 * u['success_rate']:.1f}% | "
                     f"{s['mean_progress_max']:.3f} | {u['mean_progress_max']:.3f} | {sps:,.0f} |")
    if "feasibility" in card:
        f = card["feasibility"]

        def _cell(split):
            e = f.get(split)
            if not e:
                return "not searched"
            n, total = e.get("objects_searched", len(e["objects"])), e.get("objects_total", len(e["objects"]))
            return f"{100 * e['success_rate']:.1f}%" + ("" if n == total else f" ({n} of {total} objects)")

        lines.append(f"| feasibility (open-loop search per object) | {_cell('seen')} | {_cell('unseen')} | | | |")
    fp = card.get("feasibility_policy")
    if fp:
        def _pcell(e, split):
            s = e[split]
            return (f"{100 * s['success_rate']:.1f}% ({s['objects_at_target']} of {s['objects_total']} objects "
                    f">= {100 * e['target']:.0f}%)")

        for e in card.get("feasibility_policies", {"mean": fp}).values():
            kind = (f"privileged-state PPO `{e['method']}`" if e["actor_privileged"] else f"PPO `{e['method']}`")
            if e.get("trained_reward_set"):
                kind += " trained with " + ", ".join(f"{k}={v}" for k, v in e["trained_reward_set"].items())
            lines.append(f"| feasibility ({kind}, {e['env_steps'] / 1e6:.2f}M env steps, {e.get('actions', 'mean')} "
                         f"actions) | {_pcell(e, 'seen')} | {_pcell(e, 'unseen')} | | | |")
    for e in card.get("feasibility_specialists", {}).values():
        names = ", ".join(f"{n} {100 * o['success_rate']:.0f}%" for n, o in e["objects"].items())
        start = f", fine-tuned from `{e['init_from']}`" if e.get("init_from") else ""
        reward = (" trained with " + ", ".join(f"{k}={v}" for k, v in e["trained_reward_set"].items())
                  if e.get("trained_reward_set") else "")
        lines.append(f"| feasibility specialist (PPO `{e['method']}`{reward} on its objects only{start}; "
                     f"{e['env_steps'] / 1e6:.2f}M env steps, {e['actions']} actions, {e['episodes_per_object']} ep. per "
                     f"object, reset seed {e['seed']}) | {names} | | | | |")
    for e in card.get("feasibility_planners", {}).values():
        names = ", ".join(f"{n} {100 * o['success_rate']:.0f}%" for n, o in e["objects"].items())
        lines.append(f"| feasibility planner (predictive sampling on the simulator, guided by `{e['run']}`: "
                     f"{e['samples']} rollouts of {e['horizon']} steps, {e['commit']} kept per round, up to "
                     f"{e['backtracks']} backtracks"
                     + (f", sampling noise x{e['noise']:g}" if e.get("noise", 1.0) != 1.0 else "")
                     + f"; {e['episodes_per_object']} ep. per object, reset seeds {e['seed']}-"
                     f"{e['seed'] + e['episodes_per_object'] - 1}, each success replayed open loop) | {names} | | | | |")
    lines += ["", "Mean per-step value of each reward term under the random policy (weights applied):", "",
              "| term | seen | unseen |", "|---|---|---|"]
    rs = card["reward_terms_random"]
    for k in rs["seen"]:
        lines.append(f"| {k} | {rs['seen'][k]:.4f} | {rs['unseen'].get(k, float('nan')):.4f} |")
    lines += ["", "Success per object (random / smoothed random):", "", "| split | object | random | smoothed |",
              "|---|---|---|---|"]
    for split in ("seen", "unseen"):
        r = card["policies"]["random"][split]["objects"]
        sm = card["policies"]["smoothed_random"][split]["objects"]
        for name in r:
            lines.append(f"| {split} | {name} | {100 * r[name]['success_rate']:.0f}% | "
                         f"{100 * sm[name]['success_rate']:.0f}% |")
    if "feasibility" in card:
        lines += ["", "Feasibility per object (open-loop motion replayed from fresh noisy resets):", ""]
        fs = card.get("feasibility_search")
        if fs:
            lines += [f"Search: `{card.get('feasibility_command', command)}`; population {fs['population']}, "
                      f"{fs['generations']} generations, {fs['resets']} noisy resets per candidate, horizon "
                      f"{fs['horizon'] or 'the episode length'} steps, {fs['replays']} replays per object.", ""]
        for family, fs in card.get("feasibility_searches", {}).items():
            lines += [f"Search ({family} motions, {fs.get('keyframes', '')} keyframes): `{fs.get('command', '')}`; "
                      f"population {fs['population']}, {fs['generations']} generations, {fs['resets']} noisy resets "
                      f"per candidate, {fs['replays']} replays per object; an object keeps the better of its "
                      "motions.", ""]
        lines += ["| split | object | success | mean max progress | motion |", "|---|---|---|---|---|"]
        for split in ("seen", "unseen"):
            for name, p in card["feasibility"].get(split, {}).get("objects", {}).items():
                lines.append(f"| {split} | {name} | {100 * p['success_rate']:.0f}% ({p['episodes']} ep.) | "
                             f"{p['mean_progress_max']:.2f} | {p.get('family', 'periodic')} |")
    if fp:
        what = "actions sampled from the Gaussian" if fp.get("actions") == "sampled" else "the mean action"
        lines += ["", f"Feasibility policy per object ({what}, the better of the rows above): `{fp['run']}` "
                  f"(iteration {fp['iteration']}, "
                  f"{fp['env_steps']:,} env steps; actor given the privileged state: {fp['actor_privileged']}), "
                  f"{fp['episodes_per_object']} episodes per object from fresh noisy resets (seed {fp['seed']}); "
                  f"target {100 * fp['target']:.0f}% on every object.", "",
                  "| split | object | success | mean max progress | target met |", "|---|---|---|---|---|"]
        for split in ("seen", "unseen"):
            for name, p in fp[split]["objects"].items():
                ok = "yes" if p["success_rate"] >= fp["target"] else "no"
                lines.append(f"| {split} | {name} | {100 * p['success_rate']:.0f}% ({p['episodes']} ep.) | "
                             f"{p['mean_progress_max']:.2f} | {ok} |")
    fb = card.get("feasibility_best")
    if fb and card.get("feasibility_specialists"):
        lines += _best_table(fb, "Best closed-loop controller per object (the generalist above or a specialist "
                                 "trained on that object, `vtdex train --object NAME [--init-from RUN]`)")
    fbp = card.get("feasibility_best_planned")
    if fbp:
        lines += _best_table(fbp, "Best controller per object counting the feasibility planner (a search on the "
                                  "simulator guided by a policy, `vtdex calibrate --feasibility-planner`; each planned "
                                  "episode replayed open loop)")
    return "\n".join(lines) + "\n"


def write_card(card: dict, out_dir: str, command: str) -> tuple[str, str]:
    from .atomic import atomic_write_bytes

    os.makedirs(out_dir, exist_ok=True)
    js = os.path.join(out_dir, f"{card['task']}.json")
    md = os.path.join(out_dir, f"{card['task']}.md")
    atomic_write_bytes(js, (json.dumps(card, indent=1) + "\n").encode())
    atomic_write_bytes(md, card_markdown(card, command).encode())
    return js, md
