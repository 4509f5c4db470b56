"""`vtdex view`: a task's scene as a PNG, or a short rollout (random actions or a trained run's policy) as
a video. App layer: it builds tasks and, for a run, its env and policy (`rl.checkpointing.load_policy`); the
drawing itself is `sim.render`."""

from __future__ import annotations

import mujoco
import numpy as np

from .sim.render import BatchRenderer, render


def run_view_setup(run_dir: str | None, task_name: str | None, obj: str | None):
    """(run config or None, task name, object) for `vtdex view`: with a run, its task and, unless `obj` is
    given, its first training object (`--object` runs; the files' recorded sha256 is checked)."""
    if run_dir is None:
        return None, task_name or "bottle_cap", obj
    from .rl.run_config import run_config_from_dir
    from .sim.user_objects import check_file_hashes

    cfg = run_config_from_dir(run_dir)
    if task_name is not None and cfg.task != task_name:
        raise ValueError(f"run {run_dir} was trained on {cfg.task!r}, not {task_name!r}")
    if obj is None and cfg.objects:
        check_file_hashes(cfg.object_files, f"cannot show {run_dir} with its training objects")
        obj = cfg.objects[0]
    return cfg, cfg.task, obj


def render_task_image(task_name: str | None, out: str, camera: str = "ego", obj: str | None = None, size: int = 480,
                      run_dir: str | None = None) -> str:
    """The task's scene at reset (with `run_dir`: the run's task and first training object) as a PNG."""
    from PIL import Image

    from .tasks.base import EnvConfig, VTDexEnv
    from .tasks.registry import make_task

    _, task_name, obj = run_view_setup(run_dir, task_name, obj)
    env = VTDexEnv(make_task(task_name), EnvConfig(num_envs=1, objects=(obj,) if obj else None, nthread=1))
    env.reset(seed=0)
    model = env.object_models[0]
    data = env.sim.get_data(0)
    mujoco.mj_forward(model, data)
    Image.fromarray(render(model, data, camera, size)).save(out)
    return out



def render_rollout(task_name: str | None, out: str, steps: int, camera: str = "ego", obj: str | None = None,
                   size: int = 320, run_dir: str | None = None, seed: int = 0, fps: int = 30,
                   backend: str | None = None, device: str | None = None) -> str:
    """A short rollout as a video (.mp4 through imageio-ffmpeg, or .gif): random actions, or the mean
    action of a trained run's policy when `run_dir` is given (on `obj`, by default the run's first training
    object, else the first seen one). Frames are drawn every other policy step. `backend` / `device`
    choose the physics (default: the run's, else cpu); frames are drawn with EGL from the state either
    back end leaves on the host."""
    import imageio.v2 as imageio
    import torch

    from .tasks.base import EnvConfig, VTDexEnv
    from .tasks.registry import make_task

    if steps < 1:
        raise ValueError("--steps must be >= 1")
    if not out.lower().endswith((".mp4", ".gif")):
        raise ValueError(f"video output must end in .mp4 or .gif, got {out!r}")
    rng = np.random.default_rng(seed)
    policy = vec = None
    cfg, task_name, obj = run_view_setup(run_dir, task_name, obj)
    if run_dir is not None:
        from .rl.checkpointing import load_policy, prepare_torch
        from .rl.env_factory import build_run_env

        cfg.num_envs = 1
        cfg.objects = (obj,) if obj else None
        cfg.backend, cfg.device = backend or cfg.backend, device or cfg.device
        cfg.array_backend = "numpy"  # frames are rendered from host state (a torch-mode run's policy alike)
        prepare_torch(cfg)
        env, vec, _ = build_run_env(cfg, 1, cfg.seed, "seen", objects=cfg.objects)
        policy = load_policy(run_dir, obs=vec.get_observations(), num_actions=env.num_actions, config=cfg)
    else:
        env = VTDexEnv(make_task(task_name), EnvConfig(num_envs=1, objects=(obj,) if obj else None, nthread=1,
                                                        seed=seed, backend=backend or "cpu", device=device))
        env.reset(seed=seed)
    renderer = BatchRenderer(env.object_models, env.object_index, camera, size)
    frames = []
    obs = vec.get_observations() if vec is not None else None
    for t in range(steps):
        if policy is not None:
            with torch.inference_mode():
                obs, *_ = vec.step(policy(obs))
        else:
            env.step(rng.normal(0.0, 0.5, size=(1, env.num_actions)).clip(-1, 1))
        if t % 2 == 0:
            frames.append(renderer.render(env.sim.qpos, env.sim.mocap_pos, env.sim.mocap_quat)[0].copy())
    renderer.close()
    if out.lower().endswith(".mp4"):
        imageio.mimwrite(out, frames, fps=fps, macro_block_size=16)
    else:
        imageio.mimwrite(out, frames, duration=1.0 / fps)
    return out
