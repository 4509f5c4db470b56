"""Regenerate docs/sim2real/augment.png: BottleCap ego frames with per-episode object colours (rows) and the
student's image augmentation (columns: the rendered frame, then independent augmentations).

    python scripts/make_sim2real_figures.py [--size 112] [--rows 3] [--cols 5]
"""

from __future__ import annotations

import argparse
import os

import numpy as np
import torch

import vtdexmanip  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from vtdexmanip.atomic import atomic_path
from vtdexmanip.rl.train import make_env
from vtdexmanip.sim2real.augment import ImageAugment
from vtdexmanip.sim2real.randomization import DRConfig

DOCS = os.path.join(os.path.dirname(__file__), "..", "docs")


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
    fig.tight_layout()
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    env.close()
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=112)
    ap.add_argument("--rows", type=int, default=3)
    ap.add_argument("--cols", type=int, default=5)
    args = ap.parse_args()
    path = augment_figure(os.path.join(DOCS, "sim2real", "augment.png"), args.size, args.rows, args.cols)
    print(f"written: {path}")
