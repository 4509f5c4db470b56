"""How a Bimanual Hand-over policy's episodes end: success, length, the object's closest approach to the goal
and where it was then (along the throw: metres short of the goal towards the giver, negative when past it),
and for the failed ones whether the object fell or ran out of time and where it left the hands (docs/calibration/
README.md). Episodes are counted as `vtdex eval` counts them: every env's first ones, round by round.

    python scripts/handover_episode_endings.py RUN_DIR [--object NAME] [--checkpoint CKPT] [--stochastic]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

import vtdexmanip  # noqa: F401  (sets MUJOCO_GL)
from _run_policy import open_run
from vtdexmanip.sim.objects.handover import UNSEEN_OBJECTS


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run")
    ap.add_argument("--object", default=None, help="one object (default: the run's own objects, or the seen split)")
    ap.add_argument("--checkpoint", default=None, help="a model_<it>.pt of the run (default: latest)")
    ap.add_argument("--stochastic", action="store_true")
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--num-envs", type=int, default=20)
    ap.add_argument("--seed", type=int, default=5)
    args = ap.parse_args()
    split = "unseen" if args.object in {o.name for o in UNSEEN_OBJECTS} else "seen"
    env, vec, policy = open_run(args.run, "handover", args.num_envs, args.seed, args.checkpoint,
                                objects=[args.object] if args.object else None, split=split)
    task, n = env.task, env.num_envs
    goal = np.asarray(task.goal_pos)
    start = np.asarray(task.start_pos)
    axis = (goal - start) / np.linalg.norm(goal - start, axis=1, keepdims=True)  # unit vector of the throw
    obs = vec.get_observations()
    best = np.full(n, np.inf)
    short_at_best, side_at_best = np.zeros(n), np.zeros(n)
    step_at_best = np.zeros(n, dtype=int)
    t = np.zeros(n, dtype=int)
    last_short, last_z, last_x = np.zeros(n), np.zeros(n), np.zeros(n)
    quota = int(np.ceil(args.episodes / n))
    done = np.zeros(n, dtype=int)
    ends = []
    while done.min() < quota:
        with torch.inference_mode():
            actions = policy(obs, stochastic=args.stochastic)
        pos = np.asarray(task.object_pos(env))
        d = np.linalg.norm(pos - goal, axis=1)
        short = np.sum((goal - pos) * axis, axis=1)
        closer = d < best
        best[closer], short_at_best[closer], step_at_best[closer] = d[closer], short[closer], t[closer]
        side_at_best[closer] = np.abs(pos[closer, 0] - goal[closer, 0])
        last_short, last_z, last_x = short, pos[:, 2] - goal[:, 2], np.abs(pos[:, 0] - goal[:, 0])
        t += 1
        obs, *_ = vec.step(actions)
        ep = env.last_episode
        if ep is None:
            continue
        for i, ok, length in zip(ep["ids"], ep["success"], ep["length"]):
            if done[i] < quota:
                ends.append((int(done[i]), int(i), bool(ok), int(length), best[i], short_at_best[i], side_at_best[i],
                             step_at_best[i], last_short[i], last_z[i], last_x[i]))
                done[i] += 1
            best[i], t[i] = np.inf, 0
    ends = sorted(ends)[:args.episodes]
    ok, length, best_d, short_b, side_b, step_b, short_l, z_l, x_l = (np.array(c) for c in list(zip(*ends))[2:])
    names = sorted({o.name for o in env.objects})
    print(f"{len(ok)} episodes ({'sampled' if args.stochastic else 'mean'} actions) on {', '.join(names)}: "
          f"success {100 * ok.mean():.1f} %")
    print(f"length median {np.median(length):.0f} steps (the limit {task.config.episode_length}); closest approach "
          f"median {100 * np.median(best_d):.1f} cm (success: {100 * task.config.success_tolerance:.0f} cm)")
    fail = ~ok
    if fail.any():
        fell = fail & (length < task.config.episode_length)
        print(f"failures {int(fail.sum())}: {int(fell.sum())} fell, {int((fail & ~fell).sum())} ran out of time; "
              f"closest approach median {100 * np.median(best_d[fail]):.1f} cm at step {np.median(step_b[fail]):.0f}, "
              f"{100 * np.median(short_b[fail]):.1f} cm short of the goal along the throw and "
              f"{100 * np.median(side_b[fail]):.1f} cm to its side; "
              f"{int((fail & (best_d < 0.05)).sum())} came within 5 cm")
        if fell.any():
            print(f"  the fallen, where they ended: a median {100 * np.median(short_l[fell]):.1f} cm short of the goal "
                  f"along the throw ({int((fell & (short_l > 0.14)).sum())} on the giver's side of the gap), "
                  f"{100 * np.median(z_l[fell]):.1f} cm above it, {100 * np.median(x_l[fell]):.1f} cm to its side")
    env.close()


if __name__ == "__main__":
    main()
