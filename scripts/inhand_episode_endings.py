"""How an In-hand Reorientation policy's episodes end: success, length, the yaw reached, and for the failed
ones the condition that ended them (out of time, drifted off the palm point, tilted, dropped; the first of
these that holds, in that order), read in the step that ended each episode (docs/calibration/README.md). Episodes are counted as `vtdex eval` counts them:
every env's first ones, round by round, whatever their lengths.

    python scripts/inhand_episode_endings.py RUN_DIR [--checkpoint CKPT] [--stochastic] [--episodes 40]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

import vtdexmanip  # noqa: F401  (sets MUJOCO_GL)
from _run_policy import open_run

CAUSES = ("drifted", "tilted", "dropped")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run")
    ap.add_argument("--checkpoint", default=None, help="a model_<it>.pt of the run (default: latest)")
    ap.add_argument("--stochastic", action="store_true")
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--num-envs", type=int, default=20)
    ap.add_argument("--seed", type=int, default=5)
    args = ap.parse_args()
    env, vec, policy = open_run(args.run, "inhand_reorient", args.num_envs, args.seed, args.checkpoint)
    task, n = env.task, env.num_envs

    # the termination test runs after the physics and before the reset: record which condition fired there
    flags = {c: np.zeros(n, dtype=bool) for c in CAUSES}
    terminated = task.terminated

    def recording(e):
        for c in CAUSES:
            flags[c] = np.asarray(getattr(task, c)(e), dtype=bool)
        return terminated(e)

    task.terminated = recording
    obs = vec.get_observations()
    peak_yaw = np.full(n, -np.inf)
    quota = int(np.ceil(args.episodes / n))
    done = np.zeros(n, dtype=int)
    ends = []
    while done.min() < quota:
        with torch.inference_mode():
            actions = policy(obs, stochastic=args.stochastic)
        peak_yaw = np.maximum(peak_yaw, task.yaw(env))
        obs, *_ = vec.step(actions)
        ep = env.last_episode
        if ep is None:
            continue
        for i, ok, length, prog in zip(ep["ids"], ep["success"], ep["length"], ep["progress_max"]):
            if done[i] < quota:
                cause = next((c for c in CAUSES if flags[c][i]), "")
                ends.append((int(done[i]), int(i), bool(ok), int(length), float(max(peak_yaw[i], prog)), cause))
                done[i] += 1
            peak_yaw[i] = -np.inf
    ends = sorted(ends)[:args.episodes]
    ok = np.array([e[2] for e in ends])
    length = np.array([e[3] for e in ends])
    yaw = np.array([e[4] for e in ends])
    cause = np.array([e[5] for e in ends])
    names = sorted({o.name for o in env.objects})
    print(f"{len(ok)} episodes ({'sampled' if args.stochastic else 'mean'} actions) on {', '.join(names)}: "
          f"success {100 * ok.mean():.1f} %")
    ok_len = f"{np.median(length[ok]):.0f}" if ok.any() else "nan"
    print(f"length median {np.median(length):.0f} steps (successes {ok_len}, the limit "
          f"{task.config.episode_length}); peak yaw median {np.median(yaw):.2f} rad (success above "
          f"{task.config.success_yaw})")
    fail = ~ok
    if fail.any():
        timeout = fail & (length >= task.config.episode_length)
        parts = [f"{int((fail & ~timeout & (cause == c)).sum())} {c}" for c in CAUSES]
        print(f"failures {int(fail.sum())}: {int(timeout.sum())} ran out of time, {', '.join(parts)}; "
              f"failed episodes' length median {np.median(length[fail]):.0f} steps, peak yaw median "
              f"{np.median(yaw[fail]):.2f} rad")
    env.close()


if __name__ == "__main__":
    main()
