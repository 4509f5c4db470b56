"""How a Table Reorientation policy's episodes end: success, length, the object's last xy offset and tilt,
its closest approach to the goal orientation and its peak spin (docs/calibration/README.md). Episodes are
counted as `vtdex eval` counts them: every env's first ones, round by round, whatever their lengths.

    python scripts/table_episode_endings.py RUN_DIR [--stochastic] [--episodes 64]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

import vtdexmanip  # noqa: F401  (sets MUJOCO_GL)
from _run_policy import open_run
from vtdexmanip.sim.quat import tilt_cos


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run")
    ap.add_argument("--stochastic", action="store_true")
    ap.add_argument("--episodes", type=int, default=64)
    ap.add_argument("--num-envs", type=int, default=32)
    ap.add_argument("--seed", type=int, default=5)
    args = ap.parse_args()
    env, vec, policy = open_run(args.run, "table_reorient", args.num_envs, args.seed)
    task, n = env.task, env.num_envs
    obs = vec.get_observations()
    min_rot, peak_spin = np.full(n, np.inf), np.zeros(n)
    d_xy, tilt = np.zeros(n), np.zeros(n)
    # every env's first episodes, round by round, whatever their lengths (as `vtdex eval` counts them)
    quota = int(np.ceil(args.episodes / n))
    done = np.zeros(n, dtype=int)
    ends = []
    while done.min() < quota:
        with torch.inference_mode():
            actions = policy(obs, stochastic=args.stochastic)
        # the state before the step: the last one an ending episode shows (its env is reset in the step)
        min_rot = np.minimum(min_rot, task.rotation_error(env))
        peak_spin = np.maximum(peak_spin, np.abs(task.object_angvel(env)[:, 2]))
        d_xy = np.linalg.norm((task.object_pos(env) - task.goal_pos)[:, :2], axis=1)
        tilt = np.degrees(np.arccos(np.clip(tilt_cos(task.object_quat(env)), -1.0, 1.0)))
        obs, *_ = vec.step(actions)
        ep = env.last_episode
        if ep is None:
            continue
        for i, ok, length in zip(ep["ids"], ep["success"], ep["length"]):
            if done[i] < quota:
                ends.append((int(done[i]), int(i), bool(ok), int(length), d_xy[i], tilt[i], min_rot[i], peak_spin[i]))
                done[i] += 1
            min_rot[i], peak_spin[i] = np.inf, 0.0
    ends = sorted(ends)[:args.episodes]
    ok, length, dxy, tl, rot, spin = (np.array(c) for c in list(zip(*ends))[2:])
    names = sorted({o.name for o in env.objects})
    print(f"{len(ok)} episodes ({'sampled' if args.stochastic else 'mean'} actions) on {', '.join(names)}: "
          f"success {100 * ok.mean():.1f} %")
    print(f"length median {np.median(length):.0f} steps; last xy offset median {100 * np.median(dxy):.1f} cm, "
          f"{100 * np.mean(dxy > 0.035):.0f} % beyond 3.5 cm (the fall distance is 5 cm); last tilt median "
          f"{np.median(tl):.1f} deg, {100 * np.mean(tl > 30):.0f} % beyond 30 deg")
    print(f"closest approach to the goal orientation: median {np.median(rot):.2f} rad; peak |omega_z| median "
          f"{np.median(spin):.1f} rad/s")
    fail = ~ok
    if fail.any():  # a failed episode ran out of time, or ended early: slid away or tipped over
        timeout = fail & (length >= task.config.episode_length)
        tipped = fail & ~timeout & (tl > 30)
        slid = fail & ~timeout & ~tipped
        def closest(mask):  # how far the failed episodes had turned the object before they ended
            return f"{np.median(rot[mask]):.2f}" if mask.any() else "nan"

        print(f"failures {fail.sum()}: {timeout.sum()} ran out of time (closest approach median "
              f"{closest(timeout)} rad), {slid.sum()} slid away (closest approach median {closest(slid)} rad, "
              f"after a median {np.median(length[slid]) if slid.any() else float('nan'):.0f} steps), "
              f"{tipped.sum()} tipped over; failed episodes' length median {np.median(length[fail]):.0f} steps")
    env.close()


if __name__ == "__main__":
    main()
