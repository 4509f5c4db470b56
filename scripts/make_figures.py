"""Regenerate the committed figures: docs/tactile_layout.png and docs/tasks/bottle_cap.png.

    python scripts/make_figures.py
"""

from __future__ import annotations

import os

import numpy as np

import vtdexmanip  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
import mujoco
from vtdexmanip.sim import hand
from vtdexmanip.sim.render import make_renderer
from vtdexmanip.sim.scene import look_at_quat
from vtdexmanip.view import render_task_image

DOCS = os.path.join(os.path.dirname(__file__), "..", "docs")


def tactile_layout(out: str, size: int = 720) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    spec = mujoco.MjSpec()
    spec.worldbody.add_light(type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, pos=[0, -1, 1], dir=[0, 1, -0.3],
                             diffuse=[0.8, 0.8, 0.8], ambient=[0.35, 0.35, 0.35])
    hand.attach_hand(spec, "rh/", [0, 0, 0], [1, 0, 0, 0], mocap=False)
    # look at the palmar side (local -y) from in front of the palm
    eye, target = np.array([0.03, -0.42, 0.37]), np.array([0.03, 0.0, 0.37])
    spec.worldbody.add_camera(name="palm_view", pos=list(eye), quat=list(look_at_quat(eye, target)), fovy=40)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    renderer = make_renderer(model, size, size)
    renderer.update_scene(data, camera="palm_view")
    img = renderer.render()
    # project the pad centres into the image
    cam = model.camera("palm_view").id
    R = data.cam_xmat[cam].reshape(3, 3)
    f = 0.5 * size / np.tan(np.deg2rad(model.cam_fovy[cam]) / 2)
    fig, ax = plt.subplots(figsize=(7.5, 7.5), dpi=100)
    ax.imshow(img)
    for i, name in enumerate(hand.PAD_NAMES):
        p = data.geom_xpos[model.geom("rh/robot0:pad_" + name).id]
        local = R.T @ (p - data.cam_xpos[cam])
        u = size / 2 + f * local[0] / -local[2]
        v = size / 2 - f * local[1] / -local[2]
        ax.annotate(f"{i}", (u, v), color="yellow", fontsize=11, weight="bold", ha="center", va="center",
                    bbox=dict(boxstyle="circle,pad=0.15", fc="black", alpha=0.6))
    lines = [f"{i:2d} {n}" for i, n in enumerate(hand.PAD_NAMES)]
    ax.text(1.02, 0.5, "\n".join(lines), transform=ax.transAxes, fontsize=9, family="monospace", va="center")
    ax.set_title("20 tactile pads (red), observation index = glove 4x5 grid row-major")
    ax.axis("off")
    fig.savefig(out, bbox_inches="tight")
    plt.close(fig)


def camera_grid(out: str, size: int = 224) -> None:
    """The three viewpoints (ego, arm, third) of every task, one row per task."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vtdexmanip.tasks.base import EnvConfig, VTDexEnv
    from vtdexmanip.tasks.registry import available_tasks, make_task

    tasks = list(available_tasks())
    cams = ("ego", "arm", "third")
    fig, axes = plt.subplots(len(tasks), 3, figsize=(7.5, 2.5 * len(tasks)), dpi=110, squeeze=False)
    for r, name in enumerate(tasks):
        for c, cam in enumerate(cams):
            env = VTDexEnv(make_task(name), EnvConfig(num_envs=1, nthread=1, camera=cam, image_size=size))
            env.reset(seed=0)
            axes[r, c].imshow(env.images()[0])
            axes[r, c].set_xticks([])
            axes[r, c].set_yticks([])
            if r == 0:
                axes[r, c].set_title(cam)
            if c == 0:
                axes[r, c].set_ylabel(name)
            env.close()
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def main() -> None:
    from vtdexmanip.tasks.registry import available_tasks

    os.makedirs(os.path.join(DOCS, "tasks"), exist_ok=True)
    tactile_layout(os.path.join(DOCS, "tactile_layout.png"))
    for name in available_tasks():
        render_task_image(name, os.path.join(DOCS, "tasks", f"{name}.png"), camera="ego", size=480)
    camera_grid(os.path.join(DOCS, "cameras.png"))
    print("written docs/tactile_layout.png, docs/tasks/<task>.png, docs/cameras.png")


if __name__ == "__main__":
    main()
