"""The env's array back ends: the few operations whose numpy and torch forms differ.

`VTDexEnv` (`tasks/base.py`) has one step, one reset and one state path for both values of
`EnvConfig.array_backend`; where the two kinds of array need different code it asks its back end:

* `HostArrays` ("numpy"): numpy arrays, the host state of every physics back end; its operations are the
  numpy path's own (no casts, numpy's reductions, the env's numpy Generator for reset noise);
* `DeviceArrays` ("torch"): torch tensors on the warp back end's device, nothing through host memory per
  step but the scalar reads that decide on exceptional paths (see `VTDexEnv`).

Everything else (the stepping sequence, rewards, latching, autoreset, observations) is written once,
through `vtdexmanip.xp`, in `VTDexEnv`.
"""

from __future__ import annotations

import warnings

import numpy as np

from ..sim.hand import NUM_PADS
from ..xp import namespace

MAX_QVEL = 1.0e3  # rad/s or m/s; beyond this a simulation counts as unstable

RESET_STREAM = 0x5E7
"""Seed-sequence key of the torch mode's reset generator (`VTDexEnv.reset_rng`), apart from the tactile noise's."""


class HostArrays:
    """array_backend "numpy": the env's buffers and constants are numpy arrays."""

    def __init__(self, env):
        self.env = env

    # -- constants and draws of setup and reset ---------------------------------------------------
    def on_device(self, x, dtype=None):
        return np.asarray(x)

    def reset_constant(self, x):
        return np.asarray(x)

    def to_state(self, x):
        return x

    def reset_zeros(self, shape):
        return np.zeros(shape)

    def uniform(self, low: float, high: float, shape):
        return self.env.rng.uniform(low, high, size=shape)

    def reset_generator(self, seed: int):
        return self.env.rng

    def tactile_rng(self, seed: int):
        return self.env.rng

    def init_buffers(self) -> None:
        env = self.env
        env.progress_buf = np.zeros(env.num_envs, dtype=np.int64)
        env.success_buf = np.zeros(env.num_envs, dtype=bool)
        env.episode_return = np.zeros(env.num_envs)
        env.episode_progress_max = np.zeros(env.num_envs)
        env.last_actions = np.zeros((env.num_envs, env.num_actions), dtype=np.float32)
        env._warnings = np.zeros(env.num_envs)

    # -- the step ---------------------------------------------------------------------------------------
    def cast(self, x, like):
        """`x` for arithmetic with or writing into `like`: numpy promotes and casts on its own."""
        return x

    def check_actions(self, actions) -> np.ndarray:
        env = self.env
        a = np.asarray(actions, dtype=np.float64)
        expected = (env.num_envs, env.num_actions)
        if a.shape != expected:
            raise ValueError(f"{env.task.name}: actions must have shape {expected} (num_envs, num_actions), "
                             f"got {a.shape}")
        bad = ~np.isfinite(a).all(axis=1)
        if bad.any():
            raise ValueError(f"{env.task.name}: actions contain NaN or inf in env(s) "
                             f"{np.flatnonzero(bad)[:10].tolist()}; the policy produced non-finite outputs "
                             "(check for a diverged network or NaN observations)")
        return np.clip(a, -1.0, 1.0)

    def unstable(self) -> np.ndarray:
        """Which simulations went non-finite, too fast or warned since their reset; those are reset (the
        state made finite before any reward or observation reads it)."""
        env = self.env
        qpos, qvel = env.sim.qpos, env.sim.qvel
        counts = env.sim.warning_counts()
        peak = np.abs(qvel).max() if qvel.size else 0.0
        if (peak <= MAX_QVEL and np.isfinite(qpos.sum()) and not (counts > env._warnings).any()
                and not env.sim.failed.any()):
            return np.zeros(env.num_envs, dtype=bool)  # the common case, without per-env reductions
        bad = ~np.isfinite(qpos).all(axis=1) | ~np.isfinite(qvel).all(axis=1) | (np.abs(qvel) > MAX_QVEL).any(axis=1)
        bad |= (counts > env._warnings) | env.sim.failed
        env._warnings = counts.astype(float)
        if bad.any():
            n = int(bad.sum())
            env.unstable_resets += n
            warnings.warn(f"{env.task.name}: {n} unstable simulation(s) {np.flatnonzero(bad)[:10].tolist()} "
                          f"were reset (total {env.unstable_resets}); if this repeats, lower the timestep",
                          RuntimeWarning, stacklevel=3)
            env.sim.reset(np.flatnonzero(bad))
            env.sim.forward(np.flatnonzero(bad))
        return bad

    def reward_sum(self, terms: dict):
        """The step reward before the unstable envs' zeroing: the sum of the scaled terms (float64)."""
        return np.sum(list(terms.values()), axis=0) if terms else np.zeros(self.env.num_envs)

    def rows(self, ids):
        """Env ids as the index the buffers take."""
        return np.asarray(ids)

    # -- state ------------------------------------------------------------------------------------------
    def load(self, dst, value) -> None:
        dst[:] = value

    def load_generators(self, state: dict) -> None:
        """The generators beyond the env's numpy one: none on the host."""

    def warning_floats(self):
        return self.env.sim.warning_counts().astype(float)

    def obs_from_host(self, obs: dict) -> dict:
        return self.env._copy_obs(obs)


class DeviceArrays:
    """array_backend "torch": the env's buffers and the task code's constants are torch tensors on the warp
    back end's device; the reset draws come from `torch.Generator`s on that device."""

    def __init__(self, env):
        import torch

        self.env = env
        self.torch = torch

    @property
    def device(self):
        return self.env.sim.qpos.device

    # -- constants and draws of setup and reset ---------------------------------------------------
    def on_device(self, x, dtype=None):
        torch = self.torch
        if isinstance(x, torch.Tensor):  # reset ids from the step: already on the device, no host copy
            if dtype is None:
                dtype = x.dtype if x.dtype in (torch.bool, torch.int64) or x.is_floating_point() else torch.int64
            return x.to(device=self.device, dtype=dtype)
        a = np.asarray(x)
        if dtype is None:
            dtype = torch.bool if a.dtype == bool else torch.int64 if a.dtype.kind in "iu" else self.env.sim.qpos.dtype
        return torch.as_tensor(a, device=self.device).to(dtype)

    def reset_constant(self, x):
        return self.on_device(x, self.torch.float64 if np.asarray(x).dtype.kind == "f" else None)

    def to_state(self, x):
        return x.to(self.env.sim.qpos.dtype)

    def reset_zeros(self, shape):
        return self.torch.zeros(shape, dtype=self.torch.float64, device=self.device)

    def uniform(self, low: float, high: float, shape):
        u = self.torch.rand(tuple(shape), generator=self.env.reset_rng, dtype=self.torch.float64, device=self.device)
        return low + (high - low) * u

    def reset_generator(self, seed: int):
        stream = np.random.SeedSequence([int(seed), RESET_STREAM]).generate_state(1, np.uint64)[0]
        return self.torch.Generator(device=self.device).manual_seed(int(stream >> np.uint64(1)))

    def tactile_rng(self, seed: int):
        if self.env.cfg.tactile.noise_std <= 0:
            return self.env.rng
        return self.torch.Generator(device=self.device).manual_seed(int(seed))

    def init_buffers(self) -> None:
        torch, env = self.torch, self.env
        n, dev = env.num_envs, self.device
        env.progress_buf = torch.zeros(n, dtype=torch.int64, device=dev)
        env.success_buf = torch.zeros(n, dtype=torch.bool, device=dev)
        env.episode_return = torch.zeros(n, dtype=torch.float64, device=dev)
        env.episode_progress_max = torch.zeros(n, dtype=torch.float64, device=dev)
        env.last_actions = torch.zeros((n, env.num_actions), dtype=torch.float32, device=dev)
        env._warnings = torch.zeros(n, dtype=torch.float64, device=dev)
        env.tactile_model.state = torch.zeros((n, NUM_PADS), dtype=torch.bool, device=dev)

    # -- the step ---------------------------------------------------------------------------------------
    def cast(self, x, like):
        """`x` in the dtype of `like` (torch's index assignment needs equal dtypes)."""
        return x.to(like.dtype)

    def check_actions(self, actions):
        torch, env = self.torch, self.env
        device = self.device
        if not isinstance(actions, torch.Tensor):
            raise TypeError(f"{env.task.name}: array_backend 'torch' takes actions as a torch tensor on {device} "
                            f"(torch.as_tensor(actions, device={str(device)!r})), got {type(actions).__name__}")
        if actions.device != device:
            raise ValueError(f"{env.task.name}: actions are on {actions.device}, the env's state on {device}")
        expected = (env.num_envs, env.num_actions)
        if tuple(actions.shape) != expected:
            raise ValueError(f"{env.task.name}: actions must have shape {expected} (num_envs, num_actions), "
                             f"got {tuple(actions.shape)}")
        a = actions.to(torch.float64)
        finite = torch.isfinite(a).all(dim=1)
        if not bool(finite.all()):  # a scalar read per step
            bad = np.flatnonzero(~finite.cpu().numpy())
            raise ValueError(f"{env.task.name}: actions contain NaN or inf in env(s) {bad[:10].tolist()}; the "
                             "policy produced non-finite outputs (check for a diverged network or NaN observations)")
        return torch.clamp(a, -1.0, 1.0)

    def unstable(self):
        """`HostArrays.unstable` on device tensors: one scalar read per step; the rare reset of unstable worlds
        is device-side."""
        env = self.env
        qpos, qvel = env.sim.qpos, env.sim.qvel
        xp = namespace(qpos)
        counts = env.sim.warning_counts()
        bad = ~xp.all(xp.isfinite(qpos), axis=1) | ~xp.all(xp.isfinite(qvel), axis=1)
        bad = bad | xp.any(xp.abs(qvel) > MAX_QVEL, axis=1) | (counts > env._warnings) | env.sim.failed
        if not bool(xp.any(bad)):
            return bad
        env._warnings = xp.astype(counts, xp.float64)
        ids = np.flatnonzero(bad.cpu().numpy())
        env.unstable_resets += len(ids)
        warnings.warn(f"{env.task.name}: {len(ids)} unstable simulation(s) {ids[:10].tolist()} were reset (total "
                      f"{env.unstable_resets}); if this repeats, lower the timestep (warp: or raise "
                      "EnvConfig.warp_nconmax / warp_njmax)", RuntimeWarning, stacklevel=3)
        env.sim.reset(ids)
        env.sim.forward(ids)
        return bad

    def reward_sum(self, terms: dict):
        reward = None
        for value in terms.values():
            reward = value if reward is None else reward + value
        if reward is None:
            reward = self.torch.zeros(self.env.num_envs, dtype=self.torch.float32, device=self.device)
        return reward

    def rows(self, ids):
        return self.on_device(ids)

    # -- state ------------------------------------------------------------------------------------------
    def load(self, dst, value) -> None:
        dst.copy_(self.torch.as_tensor(np.asarray(value)))

    def load_generators(self, state: dict) -> None:
        """The device generators of tactile noise and reset draws."""
        env = self.env
        if "tactile_rng" in state and isinstance(env.tactile_model.rng, self.torch.Generator):
            env.tactile_model.rng.set_state(state["tactile_rng"])
        if "reset_rng" in state:
            env.reset_rng.set_state(state["reset_rng"])

    def warning_floats(self):
        return self.env.sim.warning_counts().to(self.torch.float64)

    def obs_from_host(self, obs: dict) -> dict:
        return {k: self.on_device(v, self.torch.as_tensor(np.asarray(v)).dtype) for k, v in obs.items()}
