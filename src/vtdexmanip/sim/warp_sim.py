"""MuJoCo Warp back end: the env's N simulations as `mujoco_warp` worlds, one per env.

`WarpSim` has `BatchSim`'s interface (`sim/backend.py`), so tasks run on it unchanged.

Per-world objects. The task compiles one `MjModel` per object from one spec template (same layout,
other sizes, masses, positions, colours). Fields that differ between those models and that MuJoCo Warp
can batch per world (`put_model(..., batch_sizes=...)`: `geom_size`, `geom_pos`, `geom_aabb`,
`geom_rbound`, `body_mass`, `body_inertia`, `qpos0`, ...) become per-world rows. Fields that it cannot
batch (`geom_type`, `geom_condim`, `geom_contype` / `geom_conaffinity`: the collision pairs and their
kernels are fixed per model) split the worlds into *structure groups*: one `mujoco_warp` Model + Data per
group of worlds whose objects agree on them. BottleCap is one group; Faucet and Lever have 2-4 (their
hidden geom slots collide on a different bit); the three free-object tasks, whose objects are different
primitives, one group per geom-type signature. Each group is stepped by its own kernel launches.
MuJoCo Warp computes the poses of static geoms (bodies welded to the world: a bottle, a faucet base)
once, in `put_data`, from one MjData; each world's are set from its own object model here.

State on the host. Task code is numpy today, so the task-facing arrays (`qpos`, `qvel`, `ctrl`, `mocap_*`,
`sensordata` and the task's outputs) are float64 host mirrors with `BatchSim`'s shapes. `step` pushes the
state the task may have written (qpos, qvel, act, ctrl, mocap, warm start), runs `nstep` `mujoco_warp.step`
calls and one `forward` (so sensors describe the new state, as `BatchSim`'s `mjSTAGE_ACC`), and pulls the
state and outputs back. On Warp's CPU device these transfers are memcpys of a few KiB per policy step; on a
GPU they are one host round trip per policy step (small arrays, but a synchronisation). The device arrays
themselves are `device_arrays()` (`wp.array`) and `torch_views()` (`wp.to_torch`, zero-copy).

State on the device (``WarpSim(..., arrays="torch")``, used by ``EnvConfig(array_backend="torch")``). The
task-facing attributes are then torch tensors on the Warp device with the same (N, ...) shapes, float32 as
Warp keeps them: with one structure group holding worlds 0..N-1 in order (BottleCap) they are the
zero-copy `torch_views()` themselves, so `step` launches the kernels and nothing else moves; with several
groups they are (N, ...) tensors that `step` / `forward` scatter into the groups' arrays before and gather
from them after (device-side copies, no host round trip). Overflow flags are counted on the device
(`warning_counts()`, `solver_limit_counts` and `failed` are device tensors; the per-step RuntimeWarning that
names the overflowed buffer needs a host read and is left out: the env reports such worlds as unstable).
`reset(ids)` writes each world's defaults from device copies. On a GPU, Warp's launches and the torch work
around them are ordered on the device (stream waits both ways, no host synchronisation; not yet run on a
GPU). The env's reset code writes the rows of the envs it resets in these tensors directly (an index tensor
on the device), so nothing of a reset goes through host memory either.
"""

from __future__ import annotations

import contextlib
import dataclasses

import mujoco
import numpy as np

from .batch import STATE_FIELDS

ARRAYS = ("numpy", "torch")
"""What the task-facing state is: float64 host mirrors ("numpy") or torch tensors on the Warp device ("torch")."""

PUSHED = ("qpos", "qvel", "act", "ctrl", "mocap_pos", "mocap_quat", "qacc_warmstart")
"""State the host may write between steps; pushed to the device before every step / forward."""

# MjModel fields that differ between objects but that MuJoCo Warp never reads (C MuJoCo's mid-phase BVH,
# sleep-only or compile-time quantities, frame-alignment flags Warp does not use, rendering groups).
_UNUSED_BY_WARP = frozenset({
    "bvh_aabb", "bvh_nodeid", "bvh_child", "bvh_depth", "body_bvhadr", "body_bvhnum", "dof_M0", "dof_length",
    "geom_sameframe", "body_sameframe", "site_sameframe", "body_contype", "body_conaffinity", "geom_group",
    "site_group", "body_margin", "geom_user", "body_user", "site_size",
})


def _solver_limits():
    from mujoco_warp import OverflowType

    return OverflowType.ITERATIONS | OverflowType.LS_ITERATIONS


def _require_warp():
    try:
        import mujoco_warp as mjw
        import warp as wp
    except ImportError as err:  # pragma: no cover - depends on the install
        raise ImportError("the warp back end needs mujoco-warp and warp-lang: pip install 'vtdexmanip[gpu]' "
                          f"(locked versions); import failed: {err}") from err
    return wp, mjw


def _batchable_fields(mjw) -> set[str]:
    from mujoco_warp._src import types, warp_util

    out = set()
    for f in dataclasses.fields(types.Model):
        if warp_util.is_array_spec(f.type):
            shape = getattr(f.type, "shape", ())
            if shape and shape[0] == "*":
                out.add(f.name)
    return out


def _differing_fields(models: list[mujoco.MjModel]) -> list[str]:
    """Array fields of MjModel whose values are not the same in all `models`."""
    ref = models[0]
    out = []
    for name in dir(ref):
        if name.startswith("_"):
            continue
        value = getattr(ref, name, None)
        if not isinstance(value, np.ndarray):
            continue
        for m in models[1:]:
            other = getattr(m, name)
            if other.shape != value.shape or not np.array_equal(other, value):
                out.append(name)
                break
    return out


def structure_groups(models: list[mujoco.MjModel], batchable: set[str]) -> tuple[list[np.ndarray], list[str], list[str]]:
    """Split simulations into groups whose models differ only in per-world batchable fields.

    Returns (groups of simulation ids, the batchable fields that differ somewhere, the fields that
    force the split)."""
    distinct: dict[int, mujoco.MjModel] = {}
    for m in models:
        distinct.setdefault(id(m), m)
    uniq = list(distinct.values())
    differ = _differing_fields(uniq) if len(uniq) > 1 else []
    per_world = [f for f in differ if f in batchable]
    structural = [f for f in differ if f not in batchable and f not in _UNUSED_BY_WARP and not f.startswith("name")]
    keys: dict[bytes, list[int]] = {}
    for i, m in enumerate(models):
        key = b"".join(np.ascontiguousarray(getattr(m, f)).tobytes() for f in structural)
        keys.setdefault(key, []).append(i)
    return [np.array(ids) for ids in keys.values()], per_world, structural


SOLVER_LIMITS = None  # OverflowType.ITERATIONS | LS_ITERATIONS, set on first use (warp imported lazily)


class _Group:
    """One mujoco_warp Model + Data running the worlds `ids` of the WarpSim."""

    def __init__(self, wp, mjw, models: list[mujoco.MjModel], ids: np.ndarray, per_world: list[str], device,
                 nconmax: int, njmax: int):
        self.wp, self.mjw, self.ids, self.device = wp, mjw, ids, device
        self.nworld = len(ids)
        mine = [models[i] for i in ids]
        template = mine[0]
        self.template = template
        """The group's first MjModel (its put_model template; e.g. for mujoco_warp.create_render_context)."""
        # per-world rows only where this group's models differ (fewer specialised kernels)
        fields = [f for f in per_world if any(not np.array_equal(getattr(m, f), getattr(template, f)) for m in mine[1:])]
        with wp.ScopedDevice(device):
            self.m = mjw.put_model(template, batch_sizes={f: self.nworld for f in fields})
            # solver iteration limits are not buffer overflows (C MuJoCo stops at its limits silently too):
            # no per-step print; they are counted in WarpSim.solver_limit_counts
            self.m.opt.warn_overflow = int(self.m.opt.warn_overflow) & ~int(SOLVER_LIMITS)
            for f in fields:
                dst = getattr(self.m, f)
                tail = dst.shape[1:] + tuple(getattr(dst.dtype, "_shape_", ()))
                rows = np.stack([np.asarray(getattr(m, f)).reshape(tail) for m in mine])
                first = dst.numpy()[0]
                if not np.allclose(first, rows[0], rtol=1e-6, atol=1e-7):
                    raise NotImplementedError(f"warp back end: Model field {f!r} is not a plain copy of MjModel.{f} "
                                              "in mujoco_warp.put_model; it cannot be set per world from the object models")
                dst.assign(wp.array(rows.astype(first.dtype), dtype=dst.dtype, device=device))
            data = mujoco.MjData(template)
            mujoco.mj_kinematics(template, data)
            self.d = mjw.put_data(template, data, nworld=self.nworld, naconmax=nconmax * self.nworld, njmax=njmax)
            # MuJoCo Warp computes the poses of static geoms (bodies welded to the world) once, in put_data,
            # from one MjData: set every world's from its own object model (bottles, faucet and lever bases
            # differ in size and placement per world)
            xpos, xmat = [], []
            for m in mine:
                di = mujoco.MjData(m)
                mujoco.mj_kinematics(m, di)
                xpos.append(di.geom_xpos.copy())
                xmat.append(di.geom_xmat.reshape(-1, 3, 3).copy())
            self.d.geom_xpos.assign(wp.array(np.stack(xpos).astype(np.float32), dtype=wp.vec3, device=device))
            self.d.geom_xmat.assign(wp.array(np.stack(xmat).astype(np.float32), dtype=wp.mat33, device=device))
        self._graphs: dict[int, object] = {}

    def array(self, name: str):
        return getattr(self.d, name)

    def push(self, name: str, host: np.ndarray) -> None:
        dst = getattr(self.d, name)
        if dst.size == 0:
            return
        src = host[self.ids]
        if self.device.is_cpu:  # zero-copy numpy view of the warp array
            view = dst.numpy()
            view[...] = src.reshape(view.shape)
        else:
            dst.assign(self.wp.array(src.astype(np.float32).reshape(dst.shape + tuple(getattr(dst.dtype, "_shape_", ()))),
                                     dtype=dst.dtype, device=self.device))

    def pull(self, name: str, host: np.ndarray) -> None:
        src = getattr(self.d, name)
        if src.size == 0:
            return
        host[self.ids] = src.numpy().reshape((self.nworld,) + host.shape[1:])

    def step(self, nstep: int) -> None:
        wp, mjw = self.wp, self.mjw
        with wp.ScopedDevice(self.device):
            graph = self._graphs.get(nstep) if self.device.is_cuda else None
            if graph is not None:
                wp.capture_launch(graph)
                return
            self._advance(nstep)  # eager: on the first call this also compiles the kernels
            if self.device.is_cuda:  # record one CUDA graph per substep count (capture runs nothing)
                with wp.ScopedCapture() as cap:
                    self._advance(nstep)
                self._graphs[nstep] = cap.graph

    def _advance(self, nstep: int) -> None:
        for _ in range(nstep):
            self.mjw.step(self.m, self.d)
        self.mjw.forward(self.m, self.d)

    def forward(self) -> None:
        with self.wp.ScopedDevice(self.device):
            self.mjw.forward(self.m, self.d)

    def take_overflow(self) -> np.ndarray:
        """(nworld,) overflow bitmask since the last call (then cleared)."""
        flags = self.d.overflow.numpy().copy()
        if flags.any():
            self.d.overflow.zero_()
        return flags


class WarpSim:
    """N simulations as MuJoCo Warp worlds; the interface of `BatchSim` (see `sim/backend.py`).

    `device`: a Warp device ("cpu", "cuda", "cuda:0"; default: Warp's default device). `nconmax`: contacts
    allocated per world (the buffer is shared by a group's worlds); `njmax`: constraint rows per world
    (default nv + 4 nconmax + 32).
    An overflow of either is counted as a warning of that world (the env then resets it, as for C MuJoCo's
    warnings) and named in a RuntimeWarning.
    """

    def __init__(self, models: list[mujoco.MjModel], nthread: int = 0, outputs: tuple[str, ...] = (),
                 device: str | None = None, nconmax: int = 48, njmax: int | None = None, arrays: str = "numpy"):
        if arrays not in ARRAYS:
            raise ValueError(f"WarpSim arrays must be one of {ARRAYS}, got {arrays!r}")
        if not models:
            raise ValueError("WarpSim needs at least one model")
        wp, mjw = _require_warp()
        wp.init()
        global SOLVER_LIMITS
        SOLVER_LIMITS = _solver_limits()
        self.wp, self.mjw = wp, mjw
        self.device = wp.get_device(device)
        self.models = list(models)
        self.model = self.models[0]
        self.nsim = len(self.models)
        self._nthread = nthread
        njmax = self.model.nv + 4 * nconmax + 32 if njmax is None else njmax
        groups, self.per_world_fields, self.structural_fields = structure_groups(self.models, _batchable_fields(mjw))
        self.groups = [_Group(wp, mjw, self.models, ids, self.per_world_fields, self.device, nconmax, njmax)
                       for ids in groups]
        d0 = self.groups[0].d
        self._host: dict[str, np.ndarray] = {}
        for name in STATE_FIELDS + ("sensordata",) + tuple(outputs):
            arr = getattr(d0, name, None)
            if arr is None:
                raise NotImplementedError(f"warp back end: MjData field {name!r} has no mujoco_warp Data counterpart")
            tail = arr.shape[1:] + tuple(getattr(arr.dtype, "_shape_", ()))
            self._host[name] = np.zeros((self.nsim,) + tail)
        self.qpos = self._host["qpos"]
        self.qvel = self._host["qvel"]
        self.ctrl = self._host["ctrl"]
        self.mocap_pos = self._host["mocap_pos"] if self.model.nmocap else None
        self.mocap_quat = self._host["mocap_quat"] if self.model.nmocap else None
        self.outputs = {name: self._host[name] for name in ("sensordata",) + tuple(outputs)}
        self.failed = np.zeros(self.nsim, dtype=bool)
        self._warnings = np.zeros(self.nsim, dtype=np.int64)
        self.solver_limit_counts = np.zeros(self.nsim, dtype=np.int64)
        """Steps per world in which Warp's solver hit its iteration or line-search limit (not a failure)."""
        # per-world defaults for reset (each world's own object model)
        self._qpos0 = np.stack([m.qpos0 for m in self.models])
        mocap_bodies = [np.flatnonzero(m.body_mocapid >= 0) for m in self.models]
        order = [b[np.argsort(m.body_mocapid[b])] for b, m in zip(mocap_bodies, self.models)]
        self._mocap_pos0 = np.stack([m.body_pos[o] for m, o in zip(self.models, order)])
        self._mocap_quat0 = np.stack([m.body_quat[o] for m, o in zip(self.models, order)])
        self.arrays = arrays
        self._reset_host(np.arange(self.nsim))  # each world's own defaults (put_data tiles the first model's)
        self._push_state()
        if arrays == "torch":
            self._init_device_state()

    # -- BatchSim interface -----------------------------------------------------------------------
    @property
    def nthread(self) -> int:
        return self._nthread

    @property
    def ngroups(self) -> int:
        return len(self.groups)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.outputs[name]

    def step(self, nstep: int) -> None:
        """Advance every world by `nstep` substeps; sensors and kinematics describe the new state."""
        if self.arrays == "torch":
            self._scatter()
            with self._warp_after_torch():
                for g in self.groups:
                    g.step(nstep)
            self._gather()
            self._count_overflow_device()
            return
        self.failed[:] = False
        self._push_state()
        for g in self.groups:
            g.step(nstep)
        self._pull_all()
        self._check_overflow()

    def forward(self, ids=None) -> None:
        """Recompute derived fields and sensors from the state (all worlds: Warp launches per group)."""
        if self.arrays == "torch":
            self._scatter()
            with self._warp_after_torch():
                for g in self.groups:
                    if ids is None or not isinstance(ids, np.ndarray) or np.isin(g.ids, ids).any():
                        g.forward()
            self._gather()
            return
        self._push_state()
        for g in self.groups:
            if ids is None or np.isin(g.ids, ids).any():
                g.forward()
        self._pull_all()

    def reset(self, ids) -> None:
        """Model defaults (each world's own qpos0 and mocap poses), zero velocities, controls, warm start."""
        if self.arrays == "torch":
            self._reset_device(ids)
        else:
            self._reset_host(ids)

    def _reset_host(self, ids) -> None:
        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        h = self._host
        h["qpos"][ids] = self._qpos0[ids]
        for name in ("qvel", "act", "ctrl", "qacc_warmstart"):
            h[name][ids] = 0.0
        if self.model.nmocap:
            h["mocap_pos"][ids] = self._mocap_pos0[ids]
            h["mocap_quat"][ids] = self._mocap_quat0[ids]

    def warning_counts(self) -> np.ndarray:
        """(nsim,) contact / constraint buffer overflows counted so far per world (Warp has no MuJoCo warnings)."""
        return self._warnings.clone() if self.arrays == "torch" else self._warnings.copy()

    def get_state(self) -> dict[str, np.ndarray]:
        """float64 host copies of the state (in "torch" mode a device -> host copy: for checkpoints, not per step)."""
        if self.arrays == "torch":
            return {name: self._dev[name].cpu().numpy().astype(np.float64) for name in STATE_FIELDS
                    if self._dev[name].numel()}
        return {name: self._host[name].copy() for name in STATE_FIELDS if self._host[name].size}

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        if self.arrays == "torch":
            for name, value in state.items():
                dst = self._dev[name]
                dst.copy_(self._torch.as_tensor(np.asarray(value)).reshape(dst.shape))
        else:
            for name, value in state.items():
                self._host[name][:] = value
        self.forward()

    def get_data(self, i: int) -> mujoco.MjData:
        """A C MuJoCo MjData of world i at its current state (a snapshot, e.g. for the EGL renderer)."""
        m = self.models[i]
        data = mujoco.MjData(m)
        state = self.get_state() if self.arrays == "torch" else self._host
        for name in STATE_FIELDS:
            if name in state and state[name].size:
                getattr(data, name)[:] = state[name][i].reshape(getattr(data, name).shape)
        mujoco.mj_forward(m, data)
        return data

    # -- device path -------------------------------------------------------------------------------
    def device_arrays(self, name: str) -> list:
        """The `wp.array` of MjData field `name` of every structure group (group g holds worlds groups[g].ids)."""
        return [g.array(name) for g in self.groups]

    def torch_views(self, name: str) -> list:
        """Zero-copy torch tensors of `device_arrays(name)` (`wp.to_torch`), on the Warp device."""
        return [self.wp.to_torch(a) for a in self.device_arrays(name)]

    # -- internals -----------------------------------------------------------------------------------
    def _init_device_state(self) -> None:
        import torch

        self._torch = torch
        self._tdevice = self.wp.device_to_torch(self.device)
        self.wp.synchronize_device(self.device)  # put_data / the initial push ran on Warp's stream (setup only)
        self._torch_stream_cache = (None, None)
        dense = len(self.groups) == 1 and np.array_equal(self.groups[0].ids, np.arange(self.nsim))
        self._dense = dense
        """One group holding worlds 0..N-1 in order: the task-facing tensors are the group's arrays themselves."""
        self._group_ids = [torch.as_tensor(g.ids, device=self._tdevice) for g in self.groups]
        self._dev: dict[str, object] = {}
        self._views: dict[str, list] = {}
        for name in self._host:
            views = [v.view((g.nworld,) + self._host[name].shape[1:]) for g, v in zip(self.groups, self.torch_views(name))]
            self._views[name] = views
            if dense:
                self._dev[name] = views[0]
            else:
                self._dev[name] = torch.empty(self._host[name].shape, dtype=views[0].dtype, device=self._tdevice)
        self._gather()
        d = self._dev
        self.qpos, self.qvel, self.ctrl = d["qpos"], d["qvel"], d["ctrl"]
        self.mocap_pos = d["mocap_pos"] if self.model.nmocap else None
        self.mocap_quat = d["mocap_quat"] if self.model.nmocap else None
        self.outputs = {name: d[name] for name in self.outputs}
        self.failed = torch.zeros(self.nsim, dtype=torch.bool, device=self._tdevice)
        self._warnings = torch.zeros(self.nsim, dtype=torch.int64, device=self._tdevice)
        self.solver_limit_counts = torch.zeros(self.nsim, dtype=torch.int64, device=self._tdevice)
        self._overflow = [self.wp.to_torch(g.d.overflow) for g in self.groups]
        self._defaults = {"qpos": torch.as_tensor(self._qpos0, device=self._tdevice).to(d["qpos"].dtype)}
        if self.model.nmocap:
            self._defaults["mocap_pos"] = torch.as_tensor(self._mocap_pos0, device=self._tdevice).to(d["mocap_pos"].dtype)
            self._defaults["mocap_quat"] = torch.as_tensor(self._mocap_quat0, device=self._tdevice).to(d["mocap_quat"].dtype)

    @contextlib.contextmanager
    def _warp_after_torch(self):
        """("torch" mode) Warp's launches inside wait for the torch work issued before (the task's writes of
        ctrl, uploads, scatters), and torch work issued after waits for them: stream-ordered on the device,
        no host synchronisation (on Warp's CPU device everything runs in order anyway)."""
        if not self.device.is_cuda:
            yield
            return
        wp, torch = self.wp, self._torch
        current = torch.cuda.current_stream(self._tdevice)
        key, torch_stream = self._torch_stream_cache
        if key != current.cuda_stream:
            torch_stream = wp.stream_from_torch(current)
            self._torch_stream_cache = (current.cuda_stream, torch_stream)
        warp_stream = wp.get_stream(self.device)
        warp_stream.wait_stream(torch_stream)
        yield
        torch_stream.wait_stream(warp_stream)

    def _scatter(self) -> None:
        """("torch" mode, several groups) the state the task may have written into the groups' arrays."""
        if self._dense:
            return
        for name in PUSHED:
            full = self._dev[name]
            if full.numel():
                for ids_t, view in zip(self._group_ids, self._views[name]):
                    view.copy_(full[ids_t])

    def _gather(self) -> None:
        """("torch" mode, several groups) every group's state and outputs into the (N, ...) tensors."""
        if self._dense:
            return
        for name, full in self._dev.items():
            if full.numel():
                for ids_t, view in zip(self._group_ids, self._views[name]):
                    full[ids_t] = view

    def _count_overflow_device(self) -> None:
        limits = int(SOLVER_LIMITS)
        self.failed.zero_()  # Warp has no failing step (C MuJoCo's SimulationError); kept for the interface
        for ids_t, flags in zip(self._group_ids, self._overflow):
            self.solver_limit_counts[ids_t] += ((flags & limits) != 0).to(self.solver_limit_counts.dtype)
            self._warnings[ids_t] += ((flags & ~limits) != 0).to(self._warnings.dtype)
            flags.zero_()

    def _reset_device(self, ids) -> None:
        from ..xp import asarray_like

        d = self._dev
        ids_t = asarray_like(np.asarray(ids, dtype=np.int64).reshape(-1) if not hasattr(ids, "device") else ids,
                             d["qpos"]).reshape(-1)
        d["qpos"][ids_t] = self._defaults["qpos"][ids_t]
        for name in ("qvel", "act", "ctrl", "qacc_warmstart"):
            if d[name].numel():
                d[name][ids_t] = 0.0
        if self.model.nmocap:
            d["mocap_pos"][ids_t] = self._defaults["mocap_pos"][ids_t]
            d["mocap_quat"][ids_t] = self._defaults["mocap_quat"][ids_t]

    def _push_state(self) -> None:
        for g in self.groups:
            for name in PUSHED:
                g.push(name, self._host[name])

    def _pull_all(self) -> None:
        for g in self.groups:
            for name, host in self._host.items():
                g.pull(name, host)

    def _check_overflow(self) -> None:
        limits = int(SOLVER_LIMITS)
        for g in self.groups:
            flags = g.take_overflow()
            if not flags.any():
                continue
            self.solver_limit_counts[g.ids[(flags & limits) != 0]] += 1
            buffers = flags & ~limits
            if buffers.any():
                bad = g.ids[buffers != 0]
                self._warnings[bad] += 1
                import warnings

                from mujoco_warp import OverflowType

                kinds = sorted({OverflowType(int(f)).name or str(int(f)) for f in buffers[buffers != 0]})
                warnings.warn(f"warp back end: buffer overflow {kinds} in world(s) {bad[:10].tolist()}; raise "
                              "EnvConfig.warp_nconmax / warp_njmax (WarpSim(nconmax=..., njmax=...))",
                              RuntimeWarning, stacklevel=3)
