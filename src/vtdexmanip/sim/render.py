"""Offscreen rendering with MuJoCo's `Renderer` (EGL on a headless machine)."""

from __future__ import annotations

import os

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402


def make_renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    renderer = mujoco.Renderer(model, height, width)
    # shadows and reflections cost 3-4x on a software rasteriser
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
    return renderer


def resolve_camera(model: mujoco.MjModel, camera: str) -> str:
    """Scene camera names: ``ego`` and ``third`` are world cameras, ``arm`` the first hand's forearm camera."""
    if camera == "arm":
        for i in range(model.ncam):
            if model.camera(i).name.endswith("robot0:arm"):
                return model.camera(i).name
    return camera


def render(model, data, camera: str, size: int = 224, geomgroups: tuple[int, ...] = (0, 1, 2)) -> np.ndarray:
    renderer = make_renderer(model, size, size)
    option = mujoco.MjvOption()
    option.geomgroup[:] = 0
    for g in geomgroups:
        option.geomgroup[g] = 1
    try:
        cam = model.camera(resolve_camera(model, camera)).id
    except KeyError as err:
        names = [model.camera(i).name for i in range(model.ncam)]
        raise ValueError(f"unknown camera {camera!r}; this scene has {names}") from err
    renderer.update_scene(data, camera=cam, scene_option=option)
    image = renderer.render().copy()
    renderer.close()
    return image


def render_task_image(task_name: str, out: str, camera: str = "ego", obj: str | None = None, size: int = 480) -> str:
    from PIL import Image

    from ..tasks.base import EnvConfig, VTDexEnv
    from ..tasks.registry import make_task

    env = VTDexEnv(make_task(task_name), EnvConfig(num_envs=1, objects=(obj,) if obj else None, nthread=1))
    env.reset(seed=0)
    model = env.object_models[0]
    data = env.sim.get_data(0)
    mujoco.mj_forward(model, data)
    Image.fromarray(render(model, data, camera, size)).save(out)
    return out
