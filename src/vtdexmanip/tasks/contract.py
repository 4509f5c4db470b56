"""The task contract: what a task supplies (`Task`), how an env is configured (`EnvConfig`), the
observation scales and the reward terms every task shares.

A task (one file under `tasks/`) supplies its config, a scene builder per object, the reset, reward terms
as named functions and its success / termination rule; the batched env (`tasks/base.py`, `VTDexEnv`;
the `env` argument of the hooks below) does the rest for all tasks alike.

Rewards: a task returns its own terms unscaled (`Task.reward_terms`); the env adds the two
terms every task shares ("action": minus the squared action, "success": 1 while success is
latched), multiplies each term by the task config's ``reward_scales[name]`` and sums them in
the order of that dict. A task config holds ``episode_length`` and ``reward_scales``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import mujoco
import numpy as np

from ..tactile import TactileConfig
from ..xp import float_array, namespace

PROPRIO_CLIP = 5.0
VEL_SCALE = 0.2


@dataclass
class EnvConfig:
    num_envs: int = 16
    split: str = "seen"
    objects: tuple[str, ...] | None = None
    """Object names to use instead of the whole split (env i runs objects[i % len])."""
    seed: int = 0
    nthread: int = 0
    """Threads for batched stepping; 0 = all cores."""
    timestep: float = 1.0 / 120.0
    substeps: int = 2
    """Physics steps per policy step: timestep x substeps = 1/60 s, the benchmark's rate."""
    tactile: TactileConfig = field(default_factory=TactileConfig)
    reset_noise: bool = True
    camera: str | None = None
    """None: no images (state-only methods never pay for rendering); else "ego", "arm" or "third"."""
    image_size: int = 224
    render_workers: int = 0
    """0 renders in this process; k > 0 spreads rendering over k worker processes (one GL context each)."""
    action_ema: float = 1.0
    """Joint-target smoothing: target = a * new + (1 - a) * previous target; 1 = off (the benchmark)."""
    backend: str = "cpu"
    """Physics back end: "cpu" (C MuJoCo, `mujoco.batch`) or "warp" (MuJoCo Warp); see `sim/backend.py`."""
    device: str | None = None
    """Device of the warp back end ("cpu", "cuda:0"; None: Warp's default); the cpu back end takes None / "cpu"."""
    renderer: str = "auto"
    """Camera images: "egl" (OpenGL, `sim.render.BatchRenderer`), "warp" (MuJoCo Warp's ray-traced batch
    renderer on the warp back end's device, `sim.warp_render`), or "auto": warp on the warp back end, else egl."""
    warp_nconmax: int = 48
    """warp back end: contacts allocated per world (one buffer per structure group)."""
    warp_njmax: int | None = None
    """warp back end: constraint rows per world (None: nv + 4 * warp_nconmax + 32)."""
    array_backend: str = "numpy"
    """What the task code computes on: "numpy" (host arrays, every back end) or "torch" (the warp back end's
    device state as torch tensors, nothing through host memory per step; tasks that declare it in
    `Task.array_backends`; camera images from the warp renderer, not "egl"): actions, observations (images
    included), rewards, flags and reward terms are then torch tensors on the Warp device. See `VTDexEnv`."""


ARRAY_BACKENDS = ("numpy", "torch")


SHARED_TERMS = ("action", "success")
"""Reward terms the env computes for every task; a task uses one by giving it a scale in ``reward_scales``."""


def action_term(actions: np.ndarray) -> np.ndarray:
    """Minus the squared action, summed over the action dimensions (numpy arrays or torch tensors, vtdexmanip.xp)."""
    xp = namespace(actions)
    return -xp.sum(float_array(actions, xp) ** 2, axis=1)


def success_term(success: np.ndarray) -> np.ndarray:
    """1 while success is latched, else 0 (float64, a new array; numpy arrays or torch tensors)."""
    xp = namespace(success)
    return xp.astype(xp.asarray(success), xp.float64)


class _FromConfig:
    """A task attribute read from its config: ``task.config.<name>`` on an instance, the default config's
    value on the class (so that ``BottleCapTask.episode_length`` still answers). Not settable: change the
    config instead, so that there is one source."""

    def __set_name__(self, owner, name):
        self.name = name

    def __get__(self, obj, cls=None):
        config = obj.config if obj is not None else cls.default_config()
        return getattr(config, self.name)

    def __set__(self, obj, value):
        raise AttributeError(f"{type(obj).__name__}.{self.name} comes from the task config: set "
                             f"config.{self.name} instead")


class Task:
    """Base class of a task. Subclasses fill the class attributes and the hooks; a hook's `env` is the
    batched env the task runs in (`tasks.base.VTDexEnv`).

    The task's config (a dataclass) must have ``episode_length`` (policy steps) and ``reward_scales``
    (term name -> scale, one entry per term of `reward_terms` plus any of `SHARED_TERMS` used).
    """

    name: ClassVar[str]
    gym_id: ClassVar[str]
    title: ClassVar[str]
    episode_length = _FromConfig()
    """Policy steps per episode: ``config.episode_length``."""
    hand_prefixes: ClassVar[tuple[str, ...]] = ("rh/",)
    tactile_hand: ClassVar[str] = "rh/"
    progress_label: ClassVar[str] = "progress"
    sim_outputs: ClassVar[tuple[str, ...]] = ("site_xpos",)
    """MjData output fields the task reads through env.sim[...] (each is copied after every step)."""
    actor_privileged: ClassVar[bool] = False
    """True where the original benchmark fed privileged state to the actor (hand-over); runs may turn it off."""
    reward_only_fields: ClassVar[tuple[str, ...]] = ("reward_scales",)
    """Config fields that enter only the reward (never the physics, observations, success or termination): a
    run trained with these changed (`vtdex train --task-set`) still solves the task as the benchmark defines
    it, so it may stand as a calibration card's feasibility controller."""
    array_backends: ClassVar[tuple[str, ...]] = ("numpy",)
    """`EnvConfig.array_backend` values the task's state reads, rewards, success, termination and observation
    code run on ("torch": they go through `vtdexmanip.xp` and the env's `on_device` constants)."""

    def __init__(self, config: Any = None):
        self.config = config if config is not None else self.default_config()

    # -- to be provided by each task ---------------------------------------------------------
    @classmethod
    def default_config(cls):  # pragma: no cover - abstract
        raise NotImplementedError

    def objects(self, split: str) -> tuple:  # pragma: no cover - abstract
        raise NotImplementedError

    def build_spec(self, obj, env_config: EnvConfig) -> mujoco.MjSpec:  # pragma: no cover - abstract
        raise NotImplementedError

    def setup(self, env) -> None:
        """Resolve model addresses once the env's models are compiled."""

    def reset(self, env, ids: np.ndarray) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def privileged(self, env) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def reward_terms(self, env) -> dict[str, np.ndarray]:  # pragma: no cover - abstract
        """The task's own reward terms, unscaled, by name (the env adds the `SHARED_TERMS` and scales all)."""
        raise NotImplementedError

    def success(self, env) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def terminated(self, env) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def progress(self, env) -> np.ndarray:
        """A per-env task progress value whose per-episode maximum is logged."""
        return np.zeros(env.num_envs)

    def object_names(self, split: str) -> list[str]:
        return [o.name for o in self.objects(split)]

    def user_object(self, path: str):
        """An object of this task's family built around a user mesh / MJCF file (see `sim/user_objects.py`)."""
        raise NotImplementedError(f"task {self.name!r} does not accept user objects yet")
