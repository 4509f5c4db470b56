"""The task contract and the batched environment every task runs in.

A task (one file under `tasks/`) supplies its config, a scene builder per object, the
reset, reward terms as named functions and its success / termination rule. `VTDexEnv`
does the rest for all tasks alike: it compiles one model per object, steps all envs with
one `mujoco.batch.Batch` call per policy step, maps actions to joint targets, builds the
observation groups (proprio, tactile bits, tactile forces, privileged state), latches
success, scales, logs and sums the reward terms, resets finished envs in the same step,
and recovers from unstable simulations.

Rewards: a task returns its own terms unscaled (`Task.reward_terms`); the env adds the two
terms every task shares ("action": minus the squared action, "success": 1 while success is
latched), multiplies each term by the task config's ``reward_scales[name]`` and sums them in
the order of that dict. A task config holds ``episode_length`` and ``reward_scales``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ..sim.backend import make_sim
from ..sim.hand import NUM_PADS, hand_names
from ..tactile import TactileConfig, TactileModel
from ..xp import float_array, namespace

PROPRIO_CLIP = 5.0
VEL_SCALE = 0.2
MAX_QVEL = 1.0e3  # rad/s or m/s; beyond this a simulation counts as unstable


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
    """Base class of a task. Subclasses fill the class attributes and the hooks.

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

    def setup(self, env: "VTDexEnv") -> None:
        """Resolve model addresses once the env's models are compiled."""

    def reset(self, env: "VTDexEnv", ids: np.ndarray) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def privileged(self, env: "VTDexEnv") -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def reward_terms(self, env: "VTDexEnv") -> dict[str, np.ndarray]:  # pragma: no cover - abstract
        """The task's own reward terms, unscaled, by name (the env adds the `SHARED_TERMS` and scales all)."""
        raise NotImplementedError

    def success(self, env: "VTDexEnv") -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def terminated(self, env: "VTDexEnv") -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def progress(self, env: "VTDexEnv") -> np.ndarray:
        """A per-env task progress value whose per-episode maximum is logged."""
        return np.zeros(env.num_envs)

    def object_names(self, split: str) -> list[str]:
        return [o.name for o in self.objects(split)]

    def user_object(self, path: str):
        """An object of this task's family built around a user mesh / MJCF file (see `sim/user_objects.py`)."""
        raise NotImplementedError(f"task {self.name!r} does not accept user objects yet")


_LAYOUT_FIELDS = ("nq", "nv", "nu", "nbody", "ngeom", "nsite", "nsensordata", "nmocap", "njnt", "ntendon")


def _check_same_layout(models, objects, task_name: str) -> None:
    """One batch can run different objects only if their models share MjData's layout."""
    ref = models[0]
    for m, obj in zip(models[1:], objects[1:]):
        diff = [f for f in _LAYOUT_FIELDS if getattr(m, f) != getattr(ref, f)]
        if diff:
            raise ValueError(f"{task_name}: objects {objects[0].name!r} and {obj.name!r} compile to different model "
                             f"layouts ({', '.join(f'{f} {getattr(ref, f)} vs {getattr(m, f)}' for f in diff)}); "
                             "one env can mix only objects of one family: run a user object in an env of its own")


def is_user_object_path(name: str) -> bool:
    """A user file rather than a built-in name: PATH or PATH@SCALE ending in .obj, .stl, .xml or .urdf."""
    from ..sim.user_objects import is_user_object_spec

    return is_user_object_spec(name)


class VTDexEnv(VectorEnv):
    """N envs of one task, stepped together; a `gymnasium.vector.VectorEnv`.

    Observations are a dict of float32 arrays: ``proprio`` (N, 48 per hand), ``tactile``
    (N, 20 bits), ``tactile_force`` (N, 20 newtons) and ``privileged`` (N, task-specific).
    Finished envs are reset within the same step (`AutoresetMode.SAME_STEP`); the last
    observation of a finished episode is in ``info["final_obs"]``.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, task: Task, config: EnvConfig | None = None):
        self.task = task
        self.cfg = config if config is not None else EnvConfig()
        cfg = self.cfg
        if cfg.num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {cfg.num_envs}")
        if not (0.0 < cfg.action_ema <= 1.0):
            raise ValueError(f"action_ema must be in (0, 1] (1 = no smoothing), got {cfg.action_ema}")
        if cfg.substeps < 1 or not (0 < cfg.timestep <= 0.02):
            raise ValueError(f"need substeps >= 1 and 0 < timestep <= 0.02 s, got {cfg.substeps}, {cfg.timestep}")
        self.num_envs = cfg.num_envs
        self.episode_length = int(task.episode_length)  # the task config's (Task.episode_length)
        self.policy_dt = cfg.timestep * cfg.substeps

        objects = list(task.objects(cfg.split))
        if cfg.objects:
            by_name = {o.name: o for split in ("seen", "unseen") for o in task.objects(split)}
            unknown = [n for n in cfg.objects if n not in by_name and not is_user_object_path(n)]
            if unknown:
                raise ValueError(f"unknown {task.name} object(s) {unknown}; known: {sorted(by_name)} "
                                 "or a path (PATH or PATH@SCALE) to an .obj / .stl mesh, an .xml MJCF fragment or a .urdf")
            objects = [by_name[n] if n in by_name else task.user_object(n) for n in cfg.objects]
        self.objects = objects
        self.object_index = np.arange(self.num_envs) % len(objects)
        self.object_models = [task.build_spec(o, cfg).compile() for o in objects]
        _check_same_layout(self.object_models, objects, task.name)
        models = [self.object_models[k] for k in self.object_index]
        warp_options = {"nconmax": cfg.warp_nconmax, "njmax": cfg.warp_njmax} if cfg.backend == "warp" else {}
        self.sim = make_sim(cfg.backend, models, nthread=cfg.nthread, outputs=tuple(task.sim_outputs),
                            device=cfg.device, **warp_options)
        self.model = self.object_models[0]

        self._resolve_hand()
        self.rng = np.random.default_rng(cfg.seed)
        self.tactile_model = TactileModel(self.num_envs, NUM_PADS, cfg.tactile, rng=self.rng)
        self.progress_buf = np.zeros(self.num_envs, dtype=np.int64)
        self.success_buf = np.zeros(self.num_envs, dtype=bool)
        self.episode_return = np.zeros(self.num_envs)
        self.episode_progress_max = np.zeros(self.num_envs)
        self.last_actions = np.zeros((self.num_envs, self.num_actions), dtype=np.float32)
        self.unstable_resets = 0
        self._warnings = np.zeros(self.num_envs)
        task.setup(self)
        self.sim.forward()
        self.privileged_dim = int(task.privileged(self).shape[1])

        self.renderer = None
        if cfg.renderer not in ("auto", "egl", "warp"):
            raise ValueError(f"renderer must be auto, egl or warp, got {cfg.renderer!r}")
        use_warp = cfg.renderer == "warp" or (cfg.renderer == "auto" and cfg.backend == "warp")
        if use_warp and cfg.backend != "warp":
            raise ValueError("renderer 'warp' draws the warp back end's device state: give backend='warp' "
                             "(--backend warp) or renderer 'egl'")
        if use_warp and cfg.render_workers:
            raise ValueError("render workers are EGL processes; the warp renderer runs on the Warp device "
                             "(leave --render-workers at 0)")
        if cfg.camera is not None and cfg.tactile.mask != "vis":
            if use_warp:
                from ..sim.warp_render import WarpBatchRenderer

                self.renderer = WarpBatchRenderer(self.sim, cfg.camera, cfg.image_size)
            else:
                from ..sim.render import BatchRenderer

                self.renderer = BatchRenderer(self.object_models, self.object_index, cfg.camera, cfg.image_size,
                                              workers=cfg.render_workers)
        obs_space = {
            "proprio": gym.spaces.Box(-PROPRIO_CLIP, PROPRIO_CLIP, (self.proprio_dim,), np.float32),
            "tactile": gym.spaces.Box(0.0, 1.0, (NUM_PADS,), np.float32),
            "tactile_force": gym.spaces.Box(0.0, np.inf, (NUM_PADS,), np.float32),
            "privileged": gym.spaces.Box(-np.inf, np.inf, (self.privileged_dim,), np.float32),
        }
        if cfg.camera is not None:
            obs_space["image"] = gym.spaces.Box(0, 255, (cfg.image_size, cfg.image_size, 3), np.uint8)
        self.single_observation_space = gym.spaces.Dict(obs_space)
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (self.num_actions,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._obs = None
        self._last_episode = None

    # -- model addresses --------------------------------------------------------------------
    def _resolve_hand(self) -> None:
        m = self.model
        qadr, dadr, lo, hi, act_ids = [], [], [], [], []
        for prefix in self.task.hand_prefixes:
            names = hand_names(prefix)
            for j in names["joints"]:
                joint = m.joint(j)
                qadr.append(joint.qposadr[0])
                dadr.append(joint.dofadr[0])
                lo.append(joint.range[0])
                hi.append(joint.range[1])
            act_ids += [m.actuator(a).id for a in names["actuators"]]
        self.hand_qadr = np.array(qadr)
        self.hand_dadr = np.array(dadr)
        self.hand_lo, self.hand_hi = np.array(lo), np.array(hi)
        self.act_ids = np.array(act_ids)
        self.ctrl_lo = m.actuator_ctrlrange[self.act_ids, 0].copy()
        self.ctrl_hi = m.actuator_ctrlrange[self.act_ids, 1].copy()
        self.num_actions = len(act_ids)
        self.proprio_dim = 2 * len(qadr)
        names = hand_names(self.task.tactile_hand)
        self.touch_adr = np.array([m.sensor_adr[m.sensor(s).id] for s in names["touch_sensors"]])
        self.tip_site_ids = np.array([m.site(s).id for s in names["tip_sites"]])
        self.mocap_ids = {p: m.body_mocapid[m.body(p + "mount").id] for p in self.task.hand_prefixes}
        # each env's hand home pose comes from its own object's model (hand heights differ per object)
        self.mocap_home = {}
        for p in self.task.hand_prefixes:
            body = [om.body(p + "mount") for om in self.object_models]
            self.mocap_home[p] = (np.stack([b.pos for b in body])[self.object_index],
                                  np.stack([b.quat for b in body])[self.object_index])
        self.privileged_dim = None  # set after the first privileged() call below

    # -- gymnasium API -------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)
            self.tactile_model.rng = self.rng
        self._reset_envs(np.arange(self.num_envs))
        self._obs = self._observe()
        return self._copy_obs(self._obs), {}

    def step(self, actions):
        actions = self._check_actions(actions)
        self.last_actions[:] = actions
        targets = self.ctrl_lo + 0.5 * (actions + 1.0) * (self.ctrl_hi - self.ctrl_lo)
        if self.cfg.action_ema < 1.0:  # the previous target is the reset pose right after a reset
            a = self.cfg.action_ema
            targets = a * targets + (1.0 - a) * self.sim.ctrl[:, self.act_ids]
        self.sim.ctrl[:, self.act_ids] = targets
        self.sim.step(self.cfg.substeps)
        unstable = self._unstable()
        self.progress_buf += 1

        self.success_buf |= self.task.success(self) & ~unstable  # latched before the reward reads it
        terms = self.reward_terms()
        reward = np.sum(list(terms.values()), axis=0) if terms else np.zeros(self.num_envs)
        reward = np.where(unstable, 0.0, reward)
        terminated = self.task.terminated(self) & ~unstable
        truncated = (self.progress_buf >= self.episode_length) | unstable
        self.episode_return += reward
        self.episode_progress_max = np.maximum(self.episode_progress_max, self.task.progress(self))

        obs = self._observe()
        done = terminated | truncated
        info: dict[str, Any] = {
            "reward_terms": terms,
            "success": self.success_buf.copy(),
            "unstable": unstable,
            "unstable_resets": self.unstable_resets,
        }
        if done.any():
            ids = np.flatnonzero(done)
            info["final_obs"] = self._copy_obs(obs)
            info["_final_obs"] = done.copy()
            info["episode"] = {
                "ids": ids,
                "return": self.episode_return[ids].copy(),
                "length": self.progress_buf[ids].copy(),
                "success": self.success_buf[ids].copy(),
                "progress_max": self.episode_progress_max[ids].copy(),
                "object": self.object_index[ids].copy(),
                "unstable": unstable[ids].copy(),
            }
            self._reset_envs(ids)
            fresh = self._observe(ids)
            for key in obs:
                obs[key][ids] = fresh[key]
        self._obs = obs
        self._last_episode = info.get("episode")
        return self._copy_obs(obs), reward.astype(np.float32), terminated, truncated, info

    def reward_terms(self) -> dict[str, np.ndarray]:
        """Every reward term of the current state, scaled by ``task.config.reward_scales``, in that dict's order
        (the step reward is their sum; `step` also reports them as ``info["reward_terms"]``)."""
        scales = self.task.config.reward_scales
        terms = self.task.reward_terms(self)
        if terms.keys() - scales.keys() or scales.keys() - terms.keys() - set(SHARED_TERMS):
            raise ValueError(f"{self.task.name}: reward_scales {sorted(scales)} must name each reward term of the "
                             f"task {sorted(terms)} once, plus any of {list(SHARED_TERMS)}")
        if "action" in scales:
            terms["action"] = action_term(self.last_actions)
        if "success" in scales:
            terms["success"] = success_term(self.success_buf)
        return {k: scale * terms[k] for k, scale in scales.items()}

    @property
    def last_episode(self) -> dict[str, np.ndarray] | None:
        """``info["episode"]`` of the last step (ids, return, length, success, progress_max, object, unstable of
        the envs that finished in it), or None when no episode finished in it."""
        return self._last_episode

    @property
    def observations(self) -> dict[str, np.ndarray] | None:
        """A copy of the current observation (what the last `reset` / `step` returned; None before a reset)."""
        return None if self._obs is None else self._copy_obs(self._obs)

    def close_extras(self, **kwargs):
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None
        self.sim = None

    # -- internals ------------------------------------------------------------------------------
    def _check_actions(self, actions) -> np.ndarray:
        a = np.asarray(actions, dtype=np.float64)
        expected = (self.num_envs, self.num_actions)
        if a.shape != expected:
            raise ValueError(f"{self.task.name}: actions must have shape {expected} (num_envs, num_actions), "
                             f"got {a.shape}")
        bad = ~np.isfinite(a).all(axis=1)
        if bad.any():
            raise ValueError(f"{self.task.name}: actions contain NaN or inf in env(s) "
                             f"{np.flatnonzero(bad)[:10].tolist()}; the policy produced non-finite outputs "
                             "(check for a diverged network or NaN observations)")
        return np.clip(a, -1.0, 1.0)

    def _unstable(self) -> np.ndarray:
        qpos, qvel = self.sim.qpos, self.sim.qvel
        counts = self.sim.warning_counts()
        peak = np.abs(qvel).max() if qvel.size else 0.0
        if (peak <= MAX_QVEL and np.isfinite(qpos.sum()) and not (counts > self._warnings).any()
                and not self.sim.failed.any()):
            return np.zeros(self.num_envs, dtype=bool)  # the common case, without per-env reductions
        bad = ~np.isfinite(qpos).all(axis=1) | ~np.isfinite(qvel).all(axis=1) | (np.abs(qvel) > MAX_QVEL).any(axis=1)
        bad |= (counts > self._warnings) | self.sim.failed
        self._warnings = counts.astype(float)
        if bad.any():
            n = int(bad.sum())
            self.unstable_resets += n
            warnings.warn(f"{self.task.name}: {n} unstable simulation(s) {np.flatnonzero(bad)[:10].tolist()} "
                          f"were reset (total {self.unstable_resets}); if this repeats, lower the timestep",
                          RuntimeWarning, stacklevel=3)
            # make the state finite before any reward or observation reads it
            self.sim.reset(np.flatnonzero(bad))
            self.sim.forward(np.flatnonzero(bad))
        return bad

    def _reset_envs(self, ids: np.ndarray) -> None:
        ids = np.asarray(ids)
        self.sim.reset(ids)
        for prefix, mocap in self.mocap_ids.items():
            pos, quat = self.mocap_home[prefix]
            self.sim.mocap_pos[ids, mocap] = pos[ids]
            self.sim.mocap_quat[ids, mocap] = quat[ids]
        self.task.reset(self, ids)
        self.sim.forward(ids)
        self._warnings[ids] = self.sim.warning_counts()[ids]
        self.progress_buf[ids] = 0
        self.success_buf[ids] = False
        self.episode_return[ids] = 0.0
        self.episode_progress_max[ids] = 0.0
        self.last_actions[ids] = 0.0
        self.tactile_model.reset(ids)

    def hand_state_reset(self, ids, q_interval: float, v_interval: float, signed: bool = False) -> None:
        """The benchmark's hand reset: q = interval * (lo + (hi - lo) * U), qdot = v_interval * U[-1, 1]."""
        n = len(ids)
        u = self.rng.uniform(-1.0 if signed else 0.0, 1.0, size=(n, len(self.hand_qadr)))
        q = q_interval * (self.hand_lo + (self.hand_hi - self.hand_lo) * u) if self.cfg.reset_noise else \
            np.zeros((n, len(self.hand_qadr)))
        q = np.clip(q, self.hand_lo, self.hand_hi)
        qd = v_interval * self.rng.uniform(-1.0, 1.0, size=q.shape) if self.cfg.reset_noise else np.zeros_like(q)
        self.sim.qpos[np.ix_(ids, self.hand_qadr)] = q
        self.sim.qvel[np.ix_(ids, self.hand_dadr)] = qd
        # position targets follow the reset pose (actuated joints are those with an actuator)
        joint_of_act = self.model.actuator_trnid[self.act_ids, 0]
        qadr_of_act = self.model.jnt_qposadr[joint_of_act]
        self.sim.ctrl[np.ix_(ids, self.act_ids)] = np.clip(self.sim.qpos[np.ix_(ids, qadr_of_act)],
                                                           self.ctrl_lo, self.ctrl_hi)

    def hand_root_noise(self, ids, scale: float) -> None:
        if scale <= 0 or not self.cfg.reset_noise:
            return
        for prefix, mocap in self.mocap_ids.items():
            self.sim.mocap_pos[ids, mocap] += self.rng.uniform(-scale, scale, size=(len(ids), 3))

    def touch_forces(self) -> np.ndarray:
        return self.sim["sensordata"][:, self.touch_adr]

    def tip_positions(self) -> np.ndarray:
        return self.sim["site_xpos"][:, self.tip_site_ids]

    def _observe(self, ids: np.ndarray | None = None) -> dict[str, np.ndarray]:
        sel = slice(None) if ids is None else ids
        q = self.sim.qpos[sel][:, self.hand_qadr]
        qd = self.sim.qvel[sel][:, self.hand_dadr]
        unscaled = (2.0 * q - self.hand_hi - self.hand_lo) / (self.hand_hi - self.hand_lo)
        proprio = np.clip(np.concatenate([unscaled, VEL_SCALE * qd], axis=1), -PROPRIO_CLIP, PROPRIO_CLIP)
        force = self.touch_forces()
        bits = self.tactile_model.bits(force[sel], ids=ids)
        priv = self.task.privileged(self)[sel]
        out = {
            "proprio": proprio.astype(np.float32),
            "tactile": bits.astype(np.float32),
            "tactile_force": force[sel].astype(np.float32),
            "privileged": priv.astype(np.float32),
        }
        if self.cfg.camera is not None:
            out["image"] = self.images(ids)
        return out

    def images(self, ids=None) -> np.ndarray:
        """uint8 (n, H, W, 3) images of the current state (zeros when vision is masked)."""
        n = self.num_envs if ids is None else len(ids)
        if self.renderer is None:  # masked vision: the benchmark feeds zeros and skips the camera
            return np.zeros((n, self.cfg.image_size, self.cfg.image_size, 3), np.uint8)
        mp = self.sim.mocap_pos if self.sim.mocap_pos is not None else None
        mq = self.sim.mocap_quat if self.sim.mocap_quat is not None else None
        return self.renderer.render(self.sim.qpos, mp, mq, ids).copy()

    def segmentation(self, i: int = 0) -> np.ndarray:
        """(H, W) class map of env i from the env's camera: 0 background, 1 hand, 2 object."""
        if self.renderer is None:
            raise ValueError("segmentation needs an env with a camera (EnvConfig.camera) and unmasked vision")
        return self.renderer.segmentation(self.sim.qpos, self.sim.mocap_pos, self.sim.mocap_quat, i)

    @staticmethod
    def _copy_obs(obs):
        return {k: v.copy() for k, v in obs.items()}

    # -- state for exact resume -------------------------------------------------------------------
    def get_state(self) -> dict[str, Any]:
        return {
            "sim": self.sim.get_state(),
            "progress": self.progress_buf.copy(), "success": self.success_buf.copy(),
            "episode_return": self.episode_return.copy(), "episode_progress_max": self.episode_progress_max.copy(),
            "last_actions": self.last_actions.copy(), "tactile_state": self.tactile_model.state.copy(),
            "rng": self.rng.bit_generator.state, "unstable_resets": self.unstable_resets,
            "obs": self._copy_obs(self._obs) if self._obs is not None else None,
        }

    def set_state(self, state: dict[str, Any]) -> None:
        self.sim.set_state(state["sim"])
        self.progress_buf[:] = state["progress"]
        self.success_buf[:] = state["success"]
        self.episode_return[:] = state["episode_return"]
        self.episode_progress_max[:] = state["episode_progress_max"]
        self.last_actions[:] = state["last_actions"]
        self.tactile_model.state[:] = state["tactile_state"]
        self.rng.bit_generator.state = state["rng"]
        self.unstable_resets = state["unstable_resets"]
        self._warnings = self.sim.warning_counts().astype(float)
        if state.get("obs") is not None:
            self._obs = self._copy_obs(state["obs"])
