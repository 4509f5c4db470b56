"""`rsl_rl` VecEnv adapter over `VTDexEnv`: torch tensors in TensorDict groups."""

from __future__ import annotations

from collections import deque

import numpy as np
import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from ..tasks.base import VTDexEnv


class RslRlVecEnv(VecEnv):
    def __init__(self, env: VTDexEnv, groups: tuple[str, ...] | None = None, device: str = "cpu", pipeline=None):
        """`groups`: the policy's groups after `pipeline` (frozen encoders turning images/tactile into features)."""
        self.env = env
        self.pipeline = pipeline
        self.num_envs = env.num_envs
        self.num_actions = env.num_actions
        self.max_episode_length = env.episode_length
        self.device = device
        self.cfg = {"task": env.task.name, "num_envs": env.num_envs}
        self.groups = tuple(groups) if groups else tuple(env.single_observation_space.keys())
        self.env_groups = self._env_groups()
        obs, _ = env.reset(seed=env.cfg.seed)
        self._obs = self._to_td(obs)
        self.episode_length_buf = torch.from_numpy(env.progress_buf)  # shares memory with the env
        self.finished = {k: deque(maxlen=200) for k in ("return", "length", "success", "progress_max")}

    def _env_groups(self) -> tuple[str, ...]:
        if self.pipeline is None or not self.pipeline.active:
            return self.groups
        needed = set(g for g in self.groups if g in self.env.single_observation_space.keys())
        needed |= {"tactile"} if "tactile" in self.env.single_observation_space.keys() else set()
        if "image" in self.env.single_observation_space.keys():
            needed.add("image")
        return tuple(sorted(needed))

    def _to_td(self, obs: dict[str, np.ndarray]) -> TensorDict:
        td = TensorDict({k: torch.from_numpy(obs[k]).to(self.device) for k in self.env_groups},
                        batch_size=[self.num_envs], device=self.device)
        if self.pipeline is not None and self.pipeline.active:
            td = self.pipeline(td)
        return td.select(*self.groups)

    def get_observations(self) -> TensorDict:
        return self._obs

    def sync_observations(self) -> TensorDict:
        """Re-read the env's current observation (after ``env.set_state``, e.g. on resume) and return it."""
        self._obs = self._to_td(self.env.observations)
        return self._obs

    def step(self, actions: torch.Tensor):
        obs, reward, terminated, truncated, info = self.env.step(actions.detach().cpu().numpy())
        self._obs = self._to_td(obs)
        dones = torch.from_numpy(terminated | truncated).to(self.device, torch.long)
        # a timeout (or an unstable-sim reset) is not a terminal state: rsl_rl bootstraps it
        time_outs = torch.from_numpy(truncated & ~terminated).to(self.device)
        log = {f"/reward_terms/{k}": float(np.mean(v)) for k, v in info["reward_terms"].items()}
        ep = info.get("episode")
        if ep is not None:
            for key in self.finished:
                self.finished[key].extend(np.asarray(ep[key], dtype=float).tolist())
        if self.finished["success"]:
            log["/episode/success_rate"] = float(np.mean(self.finished["success"]))
            log["/episode/progress_max"] = float(np.mean(self.finished["progress_max"]))
        log["/env/unstable_resets"] = float(info["unstable_resets"])
        extras = {"time_outs": time_outs, "log": log}
        return self._obs, torch.from_numpy(reward).to(self.device), dones, extras
