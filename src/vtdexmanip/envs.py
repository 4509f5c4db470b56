"""Gymnasium registration: single-env ids (``VTDex-BottleCap-v0``) and their vector versions."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from .tasks.base import EnvConfig, VTDexEnv
from .tasks.registry import available_tasks, make_task


class VTDexSingleEnv(gym.Env):
    """One env of a task as a plain `gymnasium.Env` (a batch of one underneath)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 60}

    def __init__(self, task: str = "bottle_cap", split: str = "seen", objects=None, render_mode=None,
                 camera: str = "ego", **env_kwargs):
        self.vec = VTDexEnv(make_task(task), EnvConfig(num_envs=1, split=split, nthread=1,
                                                       objects=tuple(objects) if objects else None, **env_kwargs))
        self.observation_space = self.vec.single_observation_space
        self.action_space = self.vec.single_action_space
        self.render_mode = render_mode
        self.camera = camera

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        obs, info = self.vec.reset(seed=seed if seed is not None else int(self.np_random.integers(2**31)))
        return {k: v[0] for k, v in obs.items()}, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.vec.step(np.asarray(action, dtype=np.float64)[None])
        if "final_obs" in info:  # report the finished episode's last observation, not the fresh reset
            obs = info["final_obs"]
        out = {k: v[0] for k, v in obs.items()}
        info1 = {"reward_terms": {k: float(v[0]) for k, v in info["reward_terms"].items()},
                 "success": bool(info["success"][0])}
        return out, float(reward[0]), bool(terminated[0]), bool(truncated[0]), info1

    def render(self):
        from .sim.render import render

        return render(self.vec.object_models[0], self.vec.sim.get_data(0), self.camera)


def make_vec(task: str = "bottle_cap", num_envs: int = 16, **kwargs) -> VTDexEnv:
    return VTDexEnv(make_task(task), EnvConfig(num_envs=num_envs, **kwargs))


def register_all() -> None:
    for name, cls in available_tasks().items():
        if cls.gym_id not in gym.registry:
            gym.register(id=cls.gym_id, entry_point=VTDexSingleEnv, kwargs={"task": name},
                         vector_entry_point=_vector_entry(name), max_episode_steps=None)


def _vector_entry(name: str):
    def make(num_envs: int = 1, **kwargs):
        kwargs.pop("task", None)  # gymnasium forwards the single-env kwargs too
        return make_vec(name, num_envs=num_envs, **kwargs)

    return make
