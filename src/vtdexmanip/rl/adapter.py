"""`rsl_rl` VecEnv adapter over `VTDexEnv`: torch tensors in TensorDict groups.

With an env in ``array_backend="torch"`` mode (warp back end) the env's tensors go to rsl_rl as they are and
the policy's actions go back as they are, on the env's device (`RslRlVecEnv.device`): no host copy per step.
Finished-episode statistics stay on the device until `finished` is read (once per iteration by the trainer).
"""

from __future__ import annotations

from collections import deque

import numpy as np
import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from ..tasks.base import VTDexEnv

FINISHED_KEYS = ("return", "length", "success", "progress_max")


class RslRlVecEnv(VecEnv):
    def __init__(self, env: VTDexEnv, groups: tuple[str, ...] | None = None, device: str = "cpu", pipeline=None):
        """`groups`: the policy's groups after `pipeline` (frozen encoders turning images/tactile into features)."""
        self.env = env
        self.pipeline = pipeline
        self.num_envs = env.num_envs
        self.num_actions = env.num_actions
        self.max_episode_length = env.episode_length
        self.device_mode = getattr(env, "array_backend", "numpy") == "torch"
        # torch mode: the policy's device is the env's (where its tensors live); `device` is not used then
        self.device = str(env.sim.qpos.device) if self.device_mode else device
        if self.device_mode and pipeline is not None and pipeline.active:
            pipeline.to(self.device)  # frozen encoders next to the env's tensors
        self.cfg = {"task": env.task.name, "num_envs": env.num_envs}
        self.groups = tuple(groups) if groups else tuple(env.single_observation_space.keys())
        self.env_groups = self._env_groups()
        obs, _ = env.reset(seed=env.cfg.seed)
        self._obs = self._to_td(obs)
        # shares memory with the env (a tensor already in torch mode)
        self.episode_length_buf = env.progress_buf if self.device_mode else torch.from_numpy(env.progress_buf)
        self._finished = {k: deque(maxlen=200) for k in FINISHED_KEYS}
        self._pending: list[dict[str, torch.Tensor]] = []  # torch mode: finished episodes not yet read

    @property
    def finished(self) -> dict[str, deque]:
        """The last 200 finished episodes' return, length, success and progress_max (host floats). In torch
        mode the episodes since the last read are copied to the host here: one copy per read."""
        if self._pending:
            pending, self._pending = self._pending, []
            host = {k: torch.cat([p[k].reshape(-1).to(torch.float64) for p in pending]).cpu().tolist()
                    for k in FINISHED_KEYS}
            for key in FINISHED_KEYS:
                self._finished[key].extend(host[key])
        return self._finished

    def _env_groups(self) -> tuple[str, ...]:
        if self.pipeline is None or not self.pipeline.active:
            return self.groups
        needed = set(g for g in self.groups if g in self.env.single_observation_space.keys())
        needed |= {"tactile"} if "tactile" in self.env.single_observation_space.keys() else set()
        if "image" in self.env.single_observation_space.keys():
            needed.add("image")
        return tuple(sorted(needed))

    def _to_td(self, obs: dict) -> TensorDict:
        if self.device_mode:  # the env's own tensors (fresh copies each step), on self.device
            groups = {k: obs[k] for k in self.env_groups}
        else:
            groups = {k: torch.from_numpy(obs[k]).to(self.device) for k in self.env_groups}
        td = TensorDict(groups, batch_size=[self.num_envs], device=self.device)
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
        if self.device_mode:
            return self._step_device(actions)
        obs, reward, terminated, truncated, info = self.env.step(actions.detach().cpu().numpy())
        self._obs = self._to_td(obs)
        dones = torch.from_numpy(terminated | truncated).to(self.device, torch.long)
        # a timeout (or an unstable-sim reset) is not a terminal state: rsl_rl bootstraps it
        time_outs = torch.from_numpy(truncated & ~terminated).to(self.device)
        log = {f"/reward_terms/{k}": float(np.mean(v)) for k, v in info["reward_terms"].items()}
        ep = info.get("episode")
        if ep is not None:
            for key in FINISHED_KEYS:
                self._finished[key].extend(np.asarray(ep[key], dtype=float).tolist())
        if self._finished["success"]:
            log["/episode/success_rate"] = float(np.mean(self._finished["success"]))
            log["/episode/progress_max"] = float(np.mean(self._finished["progress_max"]))
        log["/env/unstable_resets"] = float(info["unstable_resets"])
        extras = {"time_outs": time_outs, "log": log}
        return self._obs, torch.from_numpy(reward).to(self.device), dones, extras

    def _step_device(self, actions: torch.Tensor):
        """`step` in torch mode: tensors in and out, on the env's device. ``extras["log"]`` holds the mean
        reward terms as 0-d device tensors (the caller reads them when it logs) and no episode means (read
        `finished`); the env itself reads a scalar per step to decide on resets."""
        obs, reward, terminated, truncated, info = self.env.step(actions.detach())
        self._obs = self._to_td(obs)
        dones = (terminated | truncated).to(torch.long)
        time_outs = truncated & ~terminated  # not terminal: rsl_rl bootstraps it
        log = {f"/reward_terms/{k}": v.mean() for k, v in info["reward_terms"].items()}
        ep = info.get("episode")
        if ep is not None:
            self._pending.append({k: ep[k] for k in FINISHED_KEYS})
        log["/env/unstable_resets"] = float(info["unstable_resets"])  # a host int of the env
        extras = {"time_outs": time_outs, "log": log}
        return self._obs, reward, dones, extras
