"""Regenerate docs/sim2real/augment.png: BottleCap ego frames with per-episode object colours (rows) and the
student's image augmentation (columns: the rendered frame, then independent augmentations); and
docs/sim2real/onnx_parity.png (+ .json): the ONNX export of a run against its torch actor on a rollout.

    python scripts/make_sim2real_figures.py [--size 112] [--rows 3] [--cols 5]
        [--parity-run docs/results/reference/bottle_cap_t --parity-steps 50 --parity-envs 8]
"""

from __future__ import annotations

import argparse
import os

import numpy as np
import torch

import vtdexmanip  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from vtdexmanip.atomic import atomic_path
from vtdexmanip.models.augment import ImageAugment
from vtdexmanip.rl.env_factory import make_env
from vtdexmanip.tasks.randomization import DRConfig

DOCS = os.path.join(os.path.dirname(__file__), "..", "docs")


def save_png(fig, out: str) -> None:
    """Write a matplotlib figure atomically as PNG and close it."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def augment_figure(out: str, size: int = 112, rows: int = 3, cols: int = 5, seed: int = 0) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dr = DRConfig(object_colors=True, proprio_noise=0, proprio_correlated=0, action_noise=0, action_correlated=0,
                  object_mass=None, friction=None, joint_damping=None, actuator_gain=None).to_dict()
    env = make_env("bottle_cap", rows, seed, nthread=1, camera="ego", image_size=size, dr=dr)
    obs, _ = env.reset(seed=seed)
    frames = torch.from_numpy(obs["image"])
    aug = ImageAugment(seed=seed)
    columns = [frames] + [aug(frames) for _ in range(cols)]
    fig, axes = plt.subplots(rows, cols + 1, figsize=(1.6 * (cols + 1), 1.6 * rows + 0.4))
    for r in range(rows):
        for c in range(cols + 1):
            ax = axes[r, c]
            ax.imshow(columns[c][r].numpy())
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title("rendered" if c == 0 else f"augmented {c}", fontsize=8)
        axes[r, 0].set_ylabel(env.objects[env.object_index[r]].name, fontsize=7)
    fig.suptitle(f"BottleCap ego camera, {size} px: random object colours per episode (rows); perspective <= 30 px "
                 "@224, contrast +-20, lightness +-30, pixel noise +-5 (columns)", fontsize=7)
    save_png(fig, out)
    env.close()
    return out


def parity_figure(run_dir: str, out: str, steps: int = 50, num_envs: int = 8) -> dict:
    """Export `run_dir` to ONNX (in a temporary folder), replay a rollout's raw sensor values through it
    and plot ONNX against torch actions and the distribution of their differences."""
    import json
    import tempfile

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vtdexmanip.sim2real.export import export_run, parity_rollout

    with tempfile.TemporaryDirectory() as tmp:
        path = export_run(run_dir, "onnx", out=os.path.join(tmp, "policy.onnx"))
        res = parity_rollout(run_dir, path, steps=steps, num_envs=num_envs)
    want, got = res["torch"], res["exported_actions"]
    diff = np.abs(want - got).ravel()
    fig, (a0, a1) = plt.subplots(1, 2, figsize=(8.4, 3.6))
    a0.scatter(want.ravel(), got.ravel(), s=2, alpha=0.3)
    lo, hi = float(min(want.min(), got.min())), float(max(want.max(), got.max()))
    a0.plot([lo, hi], [lo, hi], "k--", lw=0.8)
    a0.set_xlabel("torch actor action")
    a0.set_ylabel("onnxruntime action")
    a0.set_title(f"{want.shape[0]} observations x {want.shape[1]} actions", fontsize=9)
    a1.hist(np.log10(np.maximum(diff, 1e-12)), bins=60)
    a1.axvline(-4, color="r", ls="--", lw=0.8, label="tolerance 1e-4")
    a1.set_xlabel("log10 |onnx - torch|  (exact zeros drawn at -12)")
    a1.set_ylabel("count")
    a1.legend(fontsize=8)
    a1.set_title(f"max {res['max_abs_diff']:.1e}, mean {res['mean_abs_diff']:.1e}", fontsize=9)
    fig.suptitle(f"ONNX export parity: {os.path.relpath(run_dir)} ({steps} steps x {num_envs} envs, "
                 "the run's own rollout)", fontsize=9)
    save_png(fig, out)
    summary = {k: res[k] for k in ("kind", "steps", "num_envs", "max_abs_diff", "mean_abs_diff")}
    summary["run"] = os.path.relpath(run_dir)
    summary["observations"] = int(want.shape[0])
    with atomic_path(out.replace(".png", ".json")) as tmp_js:
        with open(tmp_js, "w") as fh:
            json.dump(summary, fh, indent=1)
    return summary


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=112)
    ap.add_argument("--rows", type=int, default=3)
    ap.add_argument("--cols", type=int, default=5)
    ap.add_argument("--parity-run", default=os.path.join(DOCS, "results", "reference", "bottle_cap_t"))
    ap.add_argument("--parity-steps", type=int, default=50)
    ap.add_argument("--parity-envs", type=int, default=8)
    ap.add_argument("--only", choices=["augment", "parity"], default=None)
    args = ap.parse_args()
    if args.only != "parity":
        path = augment_figure(os.path.join(DOCS, "sim2real", "augment.png"), args.size, args.rows, args.cols)
        print(f"written: {path}")
    if args.only != "augment":
        out = os.path.join(DOCS, "sim2real", "onnx_parity.png")
        s = parity_figure(args.parity_run, out, args.parity_steps, args.parity_envs)
        print(f"written: {out} (max |onnx - torch| {s['max_abs_diff']:.2e} over {s['observations']} observations)")
