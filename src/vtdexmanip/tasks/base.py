"""The batched environment every task runs in.

`VTDexEnv` does for all tasks alike what the task contract (`tasks/contract.py`: `Task`, `EnvConfig`, the
shared reward terms) leaves to it: it compiles one model per object, steps all envs with one batched
physics call per policy step, maps actions to joint targets, builds the observation groups (proprio,
tactile bits, tactile forces, privileged state), latches success, scales, logs and sums the reward terms,
resets finished envs in the same step, and recovers from unstable simulations. Its step, reset and state
code is written once for numpy arrays and torch tensors; the few operations that differ between the two
are its array back end's (`tasks/arrays.py`).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ..sim.backend import make_sim
from ..sim.hand import NUM_PADS, hand_names
from ..sim.user_objects import distinct_names
from ..tactile import TactileModel
from ..xp import namespace
from .arrays import MAX_QVEL, DeviceArrays, HostArrays  # noqa: F401  (MAX_QVEL: importable from here too)
# the task contract, importable from here too (task files take EnvConfig, Task and VTDexEnv from this module)
from .contract import (ARRAY_BACKENDS, PROPRIO_CLIP, SHARED_TERMS, VEL_SCALE, EnvConfig, Task,  # noqa: F401
                       action_term, success_term)


_LAYOUT_FIELDS = ("nq", "nv", "nu", "nbody", "ngeom", "nsite", "nsensordata", "nmocap", "njnt", "ntendon")
"""Model sizes every object of one env shares: the task and env read joint, site, sensor and geom addresses from
the first object's model. (Sizes only MjData's memory depends on, such as the mesh BVH nodes of user meshes,
may differ: the cpu back end runs each layout group in a batch of its own, `sim.batch.layout_groups`.)"""


def _check_same_layout(models, objects, task_name: str) -> None:
    """One env can run different objects only if their models share the structure in `_LAYOUT_FIELDS`."""
    ref = models[0]
    for m, obj in zip(models[1:], objects[1:]):
        diff = [f for f in _LAYOUT_FIELDS if getattr(m, f) != getattr(ref, f)]
        if diff:
            raise ValueError(f"{task_name}: objects {objects[0].name!r} and {obj.name!r} compile to different model "
                             f"structures ({', '.join(f'{f} {getattr(ref, f)} vs {getattr(m, f)}' for f in diff)}); "
                             "one env mixes only objects with as many bodies, joints, geoms, sites and sensors "
                             "(built-in objects with built-in ones, user meshes with user meshes, bottles with "
                             "bottles of as many links and meshes): train these objects in separate runs")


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

    ``EnvConfig(array_backend="torch")`` (warp back end, tasks listing "torch" in `Task.array_backends`; a
    camera through the warp renderer, whose uint8 images are drawn and kept on the device): the task and
    env code run on the warp back end's device state (`WarpSim(arrays="torch")`), so actions go in and
    observations, rewards, terminated / truncated, ``info`` flags and reward terms come out as torch tensors
    on the Warp device; nothing goes through host memory per step except up to three scalar reads that
    decide on exceptional paths (non-finite actions, an unstable world, an episode that ended) and, when an
    episode ended, the `nonzero` that gives the finished envs' ids (data-dependent length).
    The joint targets are computed in float64 as on the numpy path, so both modes write the same float32
    controls and step the same physics; observations and rewards are computed in float32 (Warp's dtype)
    instead of float64. Resets run on the device too: the same reset code (`hand_state_reset`,
    `hand_root_noise`, each task's `reset`, written through `vtdexmanip.xp`) writes the rows of the finished
    envs (a device index tensor) in the device tensors, computing in float64 like the numpy path; its random
    draws (`uniform`) come from `reset_rng`, a `torch.Generator` on the device seeded from the env's seed, so
    they are other draws than the numpy path's (with ``reset_noise=False`` both modes reset to the same
    state). Tactile noise comes from a second `torch.Generator` on the device.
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
        self._check_array_backend(task, cfg)
        self.array_backend = cfg.array_backend
        self._device_mode = cfg.array_backend == "torch"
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
        self.objects = distinct_names(objects)  # two files with one stem get their folders in their names
        objects = self.objects
        self.object_index = np.arange(self.num_envs) % len(objects)
        self.object_models = [task.build_spec(o, cfg).compile() for o in objects]
        _check_same_layout(self.object_models, objects, task.name)
        models = [self.object_models[k] for k in self.object_index]
        warp_options = {"nconmax": cfg.warp_nconmax, "njmax": cfg.warp_njmax} if cfg.backend == "warp" else {}
        if self._device_mode:
            warp_options["arrays"] = "torch"
        self.sim = make_sim(cfg.backend, models, nthread=cfg.nthread, outputs=tuple(task.sim_outputs),
                            device=cfg.device, **warp_options)
        self._arrays = DeviceArrays(self) if self._device_mode else HostArrays(self)
        self.model = self.object_models[0]

        self._resolve_hand()
        self.rng = np.random.default_rng(cfg.seed)
        self.reset_rng = self._arrays.reset_generator(cfg.seed)
        self.tactile_model = TactileModel(self.num_envs, NUM_PADS, cfg.tactile, rng=self._arrays.tactile_rng(cfg.seed))
        self._arrays.init_buffers()
        self.unstable_resets = 0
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

    # -- array backend ------------------------------------------------------------------------
    @staticmethod
    def _check_array_backend(task: Task, cfg: EnvConfig) -> None:
        if cfg.array_backend not in ARRAY_BACKENDS:
            raise ValueError(f"array_backend must be one of {ARRAY_BACKENDS}, got {cfg.array_backend!r}")
        if cfg.array_backend == "numpy":
            return
        from .registry import available_tasks

        able = [name for name, cls in available_tasks().items() if cfg.array_backend in cls.array_backends]
        if cfg.backend != "warp":
            raise ValueError(f"array_backend {cfg.array_backend!r} runs the task code on the warp back end's device "
                             f"state; back end {cfg.backend!r} keeps its state in host numpy arrays: give "
                             f"backend='warp' (tasks: {', '.join(able)}) or array_backend='numpy'")
        if cfg.array_backend not in task.array_backends:
            raise ValueError(f"task {task.name!r} runs with array_backend {' or '.join(map(repr, task.array_backends))} "
                             f"only; {cfg.array_backend!r} works for task(s) {', '.join(able)} (backend 'warp')")
        if cfg.camera is not None and cfg.renderer == "egl":
            raise ValueError(f"array_backend {cfg.array_backend!r} takes camera images from MuJoCo Warp's renderer on "
                             "the Warp device; renderer 'egl' draws C MuJoCo's host state (a device -> host state "
                             "copy and a host -> device image upload per step): renderer='warp' (or 'auto'), or "
                             "array_backend='numpy'")

    def on_device(self, x, dtype=None):
        """A constant of setup or reset (index array, per-env value) where the task code computes: with
        array_backend "numpy" `np.asarray(x)` (`x` itself for an array); with "torch" a tensor on the sim's
        device: integers int64, booleans bool, floating values in the state's dtype (float32), or `dtype`
        (a torch dtype). A host -> device copy: not for per-step data (a tensor on the device stays there)."""
        return self._arrays.on_device(x, dtype)

    def reset_constant(self, x):
        """A host constant of the reset code (per-env start poses, joint limits) where that code computes:
        numpy `np.asarray(x)` (the array itself); "torch" a tensor on the device, floating values in float64
        (the reset code computes in float64 in both modes and the state's dtype rounds once, on writing)."""
        return self._arrays.reset_constant(x)

    def to_state(self, x):
        """A value the reset code computed (float64), in the state's dtype for writing into it: numpy `x`
        itself (the host state is float64); "torch" the tensor cast to the state's float32 (torch's index
        assignment needs equal dtypes; the float64 result rounds once, as the numpy path's values did when
        they were uploaded)."""
        return self._arrays.to_state(x)

    def reset_zeros(self, shape):
        """float64 zeros of `shape` where the reset code computes (numpy: ``np.zeros(shape)``)."""
        return self._arrays.reset_zeros(shape)

    def uniform(self, low: float, high: float, shape) -> np.ndarray:
        """Reset noise U[low, high) of `shape` (float64): numpy ``self.rng.uniform(low, high, size=shape)``, the
        env's numpy Generator; "torch" from `reset_rng` on the device (other draws, same distribution)."""
        return self._arrays.uniform(low, high, shape)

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
        # where the per-step code indexes and scales: the arrays above ("numpy") or device copies ("torch")
        self._hand_qadr_d, self._hand_dadr_d = self.on_device(self.hand_qadr), self.on_device(self.hand_dadr)
        self._hand_lo_d, self._hand_hi_d = self.on_device(self.hand_lo), self.on_device(self.hand_hi)
        self._act_ids_d, self._touch_adr_d = self.on_device(self.act_ids), self.on_device(self.touch_adr)
        self._tip_site_ids_d, self._object_index_d = self.on_device(self.tip_site_ids), self.on_device(self.object_index)
        # where the reset code indexes and computes (float64 in both modes): the host arrays or device copies
        self._hand_qadr_r, self._hand_dadr_r = self._hand_qadr_d, self._hand_dadr_d
        self._hand_lo_r, self._hand_hi_r = self.reset_constant(self.hand_lo), self.reset_constant(self.hand_hi)
        joint_of_act = m.actuator_trnid[self.act_ids, 0]
        self._act_ids_r, self._act_qadr_r = self._act_ids_d, self.on_device(m.jnt_qposadr[joint_of_act])
        self._ctrl_lo_r, self._ctrl_hi_r = self.reset_constant(self.ctrl_lo), self.reset_constant(self.ctrl_hi)
        self._mocap_home_r = {p: (self.reset_constant(pos), self.reset_constant(quat))
                              for p, (pos, quat) in self.mocap_home.items()}
        if self._device_mode:  # float64 mount positions of the last reset (`place_mount`)
            self._mount_pos64 = {p: self.reset_constant(pos).clone() for p, (pos, _quat) in self.mocap_home.items()}
        # where the step computes the targets: float64 in both modes, so both write the same float32 controls
        self._ctrl_lo_d, self._ctrl_hi_d = self.reset_constant(self.ctrl_lo), self.reset_constant(self.ctrl_hi)

    # -- gymnasium API -------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)
            self.reset_rng = self._arrays.reset_generator(seed)
            self.tactile_model.rng = self._arrays.tactile_rng(seed)
        self._reset_envs(np.arange(self.num_envs))
        self._obs = self._observe()
        return self._copy_obs(self._obs), {}

    def step(self, actions):
        arrays = self._arrays
        actions = arrays.check_actions(actions)
        self.last_actions[:] = actions
        targets = self._ctrl_lo_d + 0.5 * (actions + 1.0) * (self._ctrl_hi_d - self._ctrl_lo_d)
        ctrl = self.sim.ctrl
        if self.cfg.action_ema < 1.0:  # the previous target is the reset pose right after a reset
            a = self.cfg.action_ema
            targets = a * targets + (1.0 - a) * arrays.cast(ctrl[:, self._act_ids_d], targets)
        ctrl[:, self._act_ids_d] = arrays.cast(targets, ctrl)
        self.sim.step(self.cfg.substeps)
        unstable = arrays.unstable()
        self.progress_buf += 1

        xp = namespace(unstable)
        self.success_buf |= self.task.success(self) & ~unstable  # latched before the reward reads it
        terms = self.reward_terms()
        reward = xp.where(unstable, 0.0, arrays.reward_sum(terms))
        terminated = self.task.terminated(self) & ~unstable
        truncated = (self.progress_buf >= self.episode_length) | unstable
        self.episode_return += reward
        self.episode_progress_max = xp.maximum(self.episode_progress_max, self.task.progress(self))

        obs = self._observe()
        done = terminated | truncated
        info: dict[str, Any] = {
            "reward_terms": terms,
            "success": xp.asarray(self.success_buf, copy=True),
            "unstable": unstable,
            "unstable_resets": self.unstable_resets,
        }
        if bool(xp.any(done)):  # torch: a scalar read; info["episode"] exists only in steps in which an episode ended
            ids = xp.reshape(xp.nonzero(done)[0], (-1,))
            info["final_obs"] = self._copy_obs(obs)
            info["_final_obs"] = xp.asarray(done, copy=True)
            info["episode"] = {
                "ids": ids,
                "return": self.episode_return[ids],
                "length": self.progress_buf[ids],
                "success": self.success_buf[ids],
                "progress_max": self.episode_progress_max[ids],
                "object": self._object_index_d[ids],
                "unstable": unstable[ids],
            }
            self._reset_envs(ids)  # torch: on the device (the class docstring)
            fresh = self._observe(ids)
            for key in obs:
                obs[key][ids] = fresh[key]
        self._obs = obs
        self._last_episode = info.get("episode")
        return self._copy_obs(obs), xp.astype(reward, xp.float32), terminated, truncated, info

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
    def _check_actions(self, actions):
        """`actions` checked (shape, finite) and clipped to [-1, 1], in float64."""
        return self._arrays.check_actions(actions)

    def _reset_envs(self, ids) -> None:
        """Reset the envs `ids` (numpy ids, or in "torch" mode an index tensor on the device): the sim state,
        then the forward and the buffers; no host copy in "torch" mode."""
        rows = self._arrays.rows(ids)
        self._reset_sim_rows(rows)
        self.sim.forward(rows)
        self._warnings[rows] = self._arrays.cast(self.sim.warning_counts()[rows], self._warnings)
        self.progress_buf[rows] = 0
        self.success_buf[rows] = False
        self.episode_return[rows] = 0.0
        self.episode_progress_max[rows] = 0.0
        self.last_actions[rows] = 0.0
        self.tactile_model.reset(rows)

    def _reset_sim_rows(self, ids) -> None:
        """The sim state of a reset: model defaults, hand mounts at home, then the task's reset (numpy arrays
        or, with array_backend "torch", a device index tensor and the device state; vtdexmanip.xp)."""
        self.sim.reset(ids)
        for prefix in self.mocap_ids:
            pos, quat = self._mocap_home_r[prefix]
            self.place_mount(ids, prefix, pos[ids], quat[ids])
        self.task.reset(self, ids)

    def place_mount(self, ids, prefix: str, pos, quat) -> None:
        """Put the mocap mount of hand `prefix` of the envs `ids` at `pos` (n, 3) / `quat` (n, 4) (reset code).
        "torch" mode also keeps `pos` in float64, so that `hand_root_noise` adds its noise to the float64
        position as the numpy path does (not to its float32 rounding)."""
        m = int(self.mocap_ids[prefix])
        self.sim.mocap_pos[ids, m] = self.to_state(pos)
        self.sim.mocap_quat[ids, m] = self.to_state(quat)
        if self._device_mode:
            self._mount_pos64[prefix][ids] = pos

    def hand_state_reset(self, ids, q_interval: float, v_interval: float, signed: bool = False) -> None:
        """The benchmark's hand reset: q = interval * (lo + (hi - lo) * U), qdot = v_interval * U[-1, 1].
        (numpy ids, or with array_backend "torch" a device index tensor; draws from `uniform`.)"""
        n, k = len(ids), len(self.hand_qadr)
        lo, hi = self._hand_lo_r, self._hand_hi_r
        xp = namespace(lo)
        u = self.uniform(-1.0 if signed else 0.0, 1.0, (n, k))
        q = q_interval * (lo + (hi - lo) * u) if self.cfg.reset_noise else self.reset_zeros((n, k))
        q = xp.clip(q, lo, hi)
        qd = v_interval * self.uniform(-1.0, 1.0, q.shape) if self.cfg.reset_noise else self.reset_zeros(q.shape)
        rows = ids[:, None]  # with the column index arrays below: np.ix_(ids, columns), in both namespaces
        self.sim.qpos[rows, self._hand_qadr_r] = self.to_state(q)
        self.sim.qvel[rows, self._hand_dadr_r] = self.to_state(qd)
        # position targets follow the reset pose (actuated joints are those with an actuator)
        q_act = xp.astype(self.sim.qpos[rows, self._act_qadr_r], xp.float64)
        self.sim.ctrl[rows, self._act_ids_r] = self.to_state(xp.clip(q_act, self._ctrl_lo_r, self._ctrl_hi_r))

    def hand_root_noise(self, ids, scale: float) -> None:
        if scale <= 0 or not self.cfg.reset_noise:
            return
        for prefix, mocap in self.mocap_ids.items():
            m, noise = int(mocap), self.uniform(-scale, scale, (len(ids), 3))
            if self._device_mode:  # the float64 mount position plus the noise, rounded once on writing
                pos = self._mount_pos64[prefix][ids] + noise
                self.sim.mocap_pos[ids, m] = self.to_state(pos)
                self._mount_pos64[prefix][ids] = pos
            else:
                self.sim.mocap_pos[ids, m] += noise

    def touch_forces(self) -> np.ndarray:
        return self.sim["sensordata"][:, self._touch_adr_d]

    def tip_positions(self) -> np.ndarray:
        return self.sim["site_xpos"][:, self._tip_site_ids_d]

    def _observe(self, ids: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """The observation groups (numpy arrays or, with array_backend "torch", device tensors; vtdexmanip.xp)."""
        image_ids = ids  # host ids let the warp renderer draw only the structure groups holding them
        if ids is not None and self._device_mode:
            ids = self.on_device(ids)
        sel = slice(None) if ids is None else ids
        q = self.sim.qpos[sel][:, self._hand_qadr_d]
        qd = self.sim.qvel[sel][:, self._hand_dadr_d]
        xp = namespace(q)
        lo, hi = self._hand_lo_d, self._hand_hi_d
        unscaled = (2.0 * q - hi - lo) / (hi - lo)
        proprio = xp.clip(xp.concat([unscaled, VEL_SCALE * qd], axis=1), -PROPRIO_CLIP, PROPRIO_CLIP)
        force = self.touch_forces()
        bits = self.tactile_model.bits(force[sel], ids=ids)
        priv = self.task.privileged(self)[sel]
        out = {
            "proprio": xp.astype(proprio, xp.float32),
            "tactile": xp.astype(bits, xp.float32),
            "tactile_force": xp.astype(force[sel], xp.float32),
            "privileged": xp.astype(priv, xp.float32),
        }
        if self.cfg.camera is not None:
            out["image"] = self.images(image_ids)
        return out

    def images(self, ids=None) -> np.ndarray:
        """uint8 (n, H, W, 3) images of the current state (zeros when vision is masked). With array_backend
        "torch" a uint8 torch tensor on the Warp device, drawn there by the warp renderer from the device state
        (`WarpBatchRenderer.device_batch`): the same layout and pixels as the numpy path, no host copy."""
        if self._device_mode:
            return self._device_images(ids)
        n = self.num_envs if ids is None else len(ids)
        if self.renderer is None:  # masked vision: the benchmark feeds zeros and skips the camera
            return np.zeros((n, self.cfg.image_size, self.cfg.image_size, 3), np.uint8)
        mp = self.sim.mocap_pos if self.sim.mocap_pos is not None else None
        mq = self.sim.mocap_quat if self.sim.mocap_quat is not None else None
        return self.renderer.render(self.sim.qpos, mp, mq, ids).copy()

    def _device_images(self, ids=None):
        import torch

        if self.renderer is None:  # masked vision: zeros on the device
            n = self.num_envs if ids is None else len(ids)
            return torch.zeros((n, self.cfg.image_size, self.cfg.image_size, 3), dtype=torch.uint8,
                               device=self.sim.qpos.device)
        # the device state is current here: `WarpSim.step` ends with a forward, resets and set_state run one
        return self.renderer.device_batch(ids, sync=False)

    def segmentation(self, i: int = 0) -> np.ndarray:
        """(H, W) class map of env i from the env's camera: 0 background, 1 hand, 2 object."""
        if self.renderer is None:
            raise ValueError("segmentation needs an env with a camera (EnvConfig.camera) and unmasked vision")
        return self.renderer.segmentation(self.sim.qpos, self.sim.mocap_pos, self.sim.mocap_quat, i)

    @staticmethod
    def _copy_obs(obs):
        return {k: v.copy() if isinstance(v, np.ndarray) else v.clone() for k, v in obs.items()}

    # -- state for exact resume -------------------------------------------------------------------
    def get_state(self) -> dict[str, Any]:
        """Everything `set_state` needs to resume exactly, as host (numpy) data in both array modes."""
        h = _host_copy
        state = {
            "sim": self.sim.get_state(),
            "progress": h(self.progress_buf), "success": h(self.success_buf),
            "episode_return": h(self.episode_return), "episode_progress_max": h(self.episode_progress_max),
            "last_actions": h(self.last_actions), "tactile_state": h(self.tactile_model.state),
            "rng": self.rng.bit_generator.state, "unstable_resets": self.unstable_resets,
            "obs": {k: h(v) for k, v in self._obs.items()} if self._obs is not None else None,
        }
        if self._device_mode and not isinstance(self.tactile_model.rng, np.random.Generator):
            state["tactile_rng"] = self.tactile_model.rng.get_state()
        if self._device_mode:  # the device reset's draws (a uint8 CPU tensor: host data)
            state["reset_rng"] = self.reset_rng.get_state()
        return state

    def set_state(self, state: dict[str, Any]) -> None:
        self.sim.set_state(state["sim"])
        load = self._arrays.load
        load(self.progress_buf, state["progress"])
        load(self.success_buf, state["success"])
        load(self.episode_return, state["episode_return"])
        load(self.episode_progress_max, state["episode_progress_max"])
        load(self.last_actions, state["last_actions"])
        load(self.tactile_model.state, state["tactile_state"])
        self.rng.bit_generator.state = state["rng"]
        self._arrays.load_generators(state)
        self.unstable_resets = state["unstable_resets"]
        self._warnings = self._arrays.warning_floats()
        if state.get("obs") is not None:
            self._obs = self._arrays.obs_from_host(state["obs"])


def _host_copy(x):
    """A numpy copy of an array or tensor (`x.copy()` for numpy: the numpy path's get_state, unchanged)."""
    return x.copy() if isinstance(x, np.ndarray) else x.detach().cpu().numpy().copy()
