"""Synthetic visual-tactile demonstrations in the *released* raw layout, made with our simulator.

:func:`synthesize` rolls out a scripted hand policy in the benchmark tasks and writes what the
glove-and-headset recordings of the paper would contain::

    <dst>/videos/<vid>/<vid>_idx=<i>.png   egocentric frames (the task's ``ego`` camera)
    <dst>/tactile/<vid>.pkl                one 4x5 voltage array per frame
    <dst>/info/<vid>.json                  [{"id", "class" (task name), "class_id" (task index),
                                             "object", ...}]

so that the whole pretraining pipeline (``check`` -> ``prepare`` -> ``pretrain``) can run without
the human dataset. Tactile voltages are the 20 simulated pad forces (newtons, observation order,
which equals the glove's row-major 4x5 order) pushed through the glove calibration
:func:`~vtdexmanip.tactile.force_to_voltage` plus Gaussian sensor noise (``noise_v`` volts,
clipped at 0 V).

Policy: each episode mixes a scripted grasp with random actions. The scripted part moves the
flexion joints (J2/J1/J0 of every finger and the thumb) along a slow raised cosine from open to a
per-episode closure depth, so the fingers close on the object, open again and repeat; abduction
and wrist joints follow small sinusoids. The episode is cut into short segments and each segment
is, with probability ``random_fraction``, replaced by a held random target (smoothed into the
scripted one), which diversifies postures. Frames are rendered every ``render_every`` policy
steps (the env runs at 60 Hz). An episode that ends in the env (success, termination, timeout)
stops early, because the env's auto-reset would jump the scene.

Episodes go round-robin over the requested tasks and, within a task, over its *seen* objects.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from .layout import TACTILE_SHAPE, write_raw_trajectory

__all__ = ["synthesize", "scripted_actions", "flexion_mask", "task_class_ids"]

_FLEX_SUFFIXES = ("J2", "J1", "J0")
_VID_BASE = 500000


def task_class_ids() -> dict[str, int]:
    """Task name -> class id: the task's position in the registry (stable whether or not the
    other tasks are installed)."""
    from ..tasks.registry import TASK_MODULES

    return {name: k for k, name in enumerate(TASK_MODULES)}


def flexion_mask(actuator_names: Sequence[str]) -> np.ndarray:
    """Boolean per actuator: True for finger/thumb flexion joints (J2, J1, J0), whose upper limit
    closes the hand; wrist and abduction joints (J3, J4, WR*) are False."""
    out = []
    for name in actuator_names:
        short = name.split(":")[-1]
        out.append(short.endswith(_FLEX_SUFFIXES) and "WRJ" not in short)
    return np.array(out, dtype=bool)


def scripted_actions(
    n_steps: int,
    flex: np.ndarray,
    rng: np.random.Generator,
    random_fraction: float = 0.3,
    segment: int = 15,
) -> np.ndarray:
    """(n_steps, n_actions) actions in [-1, 1] for one episode (see the module docstring)."""
    n_act = len(flex)
    t = np.arange(n_steps)[:, None].astype(np.float64)
    period = rng.uniform(70.0, 150.0)  # policy steps per close/open cycle (1.2-2.5 s)
    phase = rng.uniform(0.0, 0.35)  # start open-ish so the first closure is visible
    depth = rng.uniform(1.3, 1.95, size=n_act)  # per joint: how far from -1 (open) it closes
    lag = rng.uniform(0.0, 0.15, size=n_act)  # fingers do not move in lock-step
    s = 0.5 - 0.5 * np.cos(2.0 * math.pi * (t / period + phase - lag[None, :]))
    a = np.where(flex[None, :], -1.0 + depth[None, :] * s, 0.0)
    # wrist / abduction: slow small sinusoids around the middle of the range
    amp = rng.uniform(0.05, 0.3, size=n_act)
    freq = rng.uniform(0.3, 1.0, size=n_act) / period
    off = rng.uniform(0.0, 2 * math.pi, size=n_act)
    a = np.where(flex[None, :], a, amp[None, :] * np.sin(2 * math.pi * freq[None, :] * t + off[None, :]))
    # random segments: a held random target, blended in and out over a few steps
    n_seg = -(-n_steps // segment)
    for k in range(n_seg):
        if rng.random() >= random_fraction:
            continue
        lo, hi = k * segment, min(n_steps, (k + 1) * segment)
        target = rng.uniform(-1.0, 1.0, size=n_act)
        w = np.minimum(1.0, (np.arange(hi - lo) + 1) / 4.0)[:, None]
        a[lo:hi] = (1 - w) * a[lo:hi] + w * target[None, :]
    a += rng.normal(0.0, 0.03, size=a.shape)
    return np.clip(a, -1.0, 1.0).astype(np.float64)


from ..sim.render import preload_before_gl as _preload_triton  # noqa: E402


class _FrameGrabber:
    """`sim.render.render` with one renderer kept for the whole episode (creating a renderer per
    frame costs about 9x the frame itself on a software rasteriser)."""

    def __init__(self, model, camera: str, size: int, geomgroups: tuple[int, ...] = (0, 1, 2)):
        import mujoco

        from ..sim.render import make_renderer, resolve_camera

        try:
            self.cam = model.camera(resolve_camera(model, camera)).id
        except KeyError as err:
            names = [model.camera(i).name for i in range(model.ncam)]
            raise ValueError(f"unknown camera {camera!r}; this scene has {names}") from err
        self.renderer = make_renderer(model, size, size)
        self.option = mujoco.MjvOption()
        self.option.geomgroup[:] = 0
        for g in geomgroups:
            self.option.geomgroup[g] = 1

    def __call__(self, data) -> np.ndarray:
        self.renderer.update_scene(data, camera=self.cam, scene_option=self.option)
        return self.renderer.render().copy()

    def close(self) -> None:
        self.renderer.close()


def synthesize(
    dst: str | os.PathLike,
    episodes: int,
    tasks: Sequence[str] | None = None,
    frames_per_episode: int = 60,
    size: int = 240,
    seed: int = 0,
    noise_v: float = 0.01,
    *,
    render_every: int = 3,
    random_fraction: float = 0.3,
    camera: str = "ego",
    ext: str = "png",
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Write ``episodes`` simulated trajectories into ``dst`` in the released raw layout.

    ``tasks`` defaults to every available task (at least ``bottle_cap``); episode ``k`` runs task
    ``tasks[k % len(tasks)]`` on that task's seen objects in turn. Each trajectory has up to
    ``frames_per_episode`` frames of ``size x size`` pixels, one every ``render_every`` policy
    steps. Episode ``k`` is seeded with ``(seed, k)``, so a trajectory does not depend on how many
    others are written. Vids are numeric strings ``500000 + k``; rewriting a vid replaces it.

    Returns ``{"root", "episodes", "frames", "contact_fraction" (frames with any channel >= 0.2 V),
    "per_task": {task: {"episodes", "frames", "contact_fraction"}}, "vids"}``.
    """
    import vtdexmanip  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)

    from ..tactile import force_to_voltage
    from ..tasks.base import EnvConfig, VTDexEnv
    from ..tasks.registry import available_tasks

    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if frames_per_episode < 1:
        raise ValueError(f"frames_per_episode must be >= 1, got {frames_per_episode}")
    if render_every < 1:
        raise ValueError(f"render_every must be >= 1, got {render_every}")
    if size < 16:
        raise ValueError(f"size must be >= 16 pixels, got {size}")
    if noise_v < 0 or not np.isfinite(noise_v):
        raise ValueError(f"noise_v must be a finite sigma >= 0 V, got {noise_v}")
    present = available_tasks()
    names = list(present) if not tasks else [str(t) for t in tasks]
    unknown = [t for t in names if t not in present]
    if unknown:
        raise ValueError(f"unknown or unavailable task(s) {unknown}; available: {sorted(present)}")
    _preload_triton()
    class_ids = task_class_ids()
    say = progress or (lambda msg: None)
    root = Path(dst)
    root.mkdir(parents=True, exist_ok=True)

    task_objs = {name: present[name]() for name in names}
    seen = {name: task_objs[name].object_names("seen") for name in names}
    per_task = {name: {"episodes": 0, "frames": 0, "on": 0} for name in names}
    vids: list[str] = []
    total_frames = total_on = 0

    for k in range(episodes):
        name = names[k % len(names)]
        task = task_objs[name]
        round_k = k // len(names)
        obj = seen[name][round_k % len(seen[name])]
        ep_seed = int(np.random.SeedSequence([int(seed), k]).generate_state(1)[0])
        rng = np.random.default_rng(ep_seed)
        env = VTDexEnv(task, EnvConfig(num_envs=1, objects=(obj,), seed=ep_seed, nthread=1))
        try:
            env.reset(seed=ep_seed)
            act_names = [env.model.actuator(int(i)).name for i in env.act_ids]
            n_steps = frames_per_episode * render_every
            actions = scripted_actions(n_steps, flexion_mask(act_names), rng, random_fraction)
            model = env.object_models[env.object_index[0]]
            grab = _FrameGrabber(model, camera, size)
            frames, volts = [], []
            try:
                for t in range(n_steps):
                    obs, _, terminated, truncated, _ = env.step(actions[t][None, :])
                    if terminated[0] or truncated[0]:
                        break  # the env auto-reset this step: the scene would jump
                    if (t + 1) % render_every:
                        continue
                    frames.append(grab(env.sim.get_data(0)))
                    force = obs["tactile_force"][0].astype(np.float64)
                    v = force_to_voltage(force) + rng.normal(0.0, noise_v, size=force.shape)
                    volts.append(np.clip(v, 0.0, None).reshape(TACTILE_SHAPE))
            finally:
                grab.close()
        finally:
            env.close()
        if not frames:
            raise RuntimeError(f"episode {k} ({name}, {obj}) ended before its first frame")
        vid = str(_VID_BASE + k)
        volts_arr = np.stack(volts)
        write_raw_trajectory(
            root, vid, frames, volts_arr, name, class_ids.get(name, len(class_ids)), ext=ext,
            extra={"object": obj, "task": name, "synthetic": True, "seed": ep_seed, "camera": camera,
                   "render_every": render_every},
        )
        on = int((volts_arr.reshape(len(volts_arr), -1) >= 0.2).any(axis=1).sum())
        per_task[name]["episodes"] += 1
        per_task[name]["frames"] += len(frames)
        per_task[name]["on"] += on
        total_frames += len(frames)
        total_on += on
        vids.append(vid)
        say(f"episode {k + 1}/{episodes}: {name} / {obj}: {len(frames)} frames, {on} with contact")

    return {
        "root": str(root),
        "episodes": episodes,
        "frames": total_frames,
        "contact_fraction": total_on / max(1, total_frames),
        "per_task": {
            n: {"episodes": d["episodes"], "frames": d["frames"], "contact_fraction": d["on"] / max(1, d["frames"])}
            for n, d in per_task.items()
        },
        "vids": vids,
    }
