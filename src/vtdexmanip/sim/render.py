"""Offscreen rendering with MuJoCo's `Renderer` (EGL on a headless machine: the package's `__init__` sets
`MUJOCO_GL` before anything imports mujoco)."""

from __future__ import annotations

import mujoco
import numpy as np


def make_renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    preload_before_gl()
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    renderer = mujoco.Renderer(model, height, width)
    # shadows and reflections cost 3-4x on a software rasteriser
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
    renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
    return renderer


def resolve_camera(model: mujoco.MjModel, camera: str) -> str:
    """Scene camera names: ``ego`` and ``third`` are world cameras, ``arm`` the first hand's forearm camera."""
    if camera == "arm":
        for i in range(model.ncam):
            if model.camera(i).name.endswith("robot0:arm"):
                return model.camera(i).name
    return camera


def render(model, data, camera: str, size: int = 224, geomgroups: tuple[int, ...] = (0, 1, 2)) -> np.ndarray:
    renderer = make_renderer(model, size, size)
    option = mujoco.MjvOption()
    option.geomgroup[:] = 0
    for g in geomgroups:
        option.geomgroup[g] = 1
    try:
        cam = model.camera(resolve_camera(model, camera)).id
    except KeyError as err:
        names = [model.camera(i).name for i in range(model.ncam)]
        raise ValueError(f"unknown camera {camera!r}; this scene has {names}") from err
    renderer.update_scene(data, camera=cam, scene_option=option)
    image = renderer.render().copy()
    renderer.close()
    return image


# -- batched rendering -------------------------------------------------------------------------------

def preload_before_gl() -> None:
    """Load the libraries that crash when loaded after Mesa's software EGL driver.

    Mesa's llvmpipe and Triton each bring their own LLVM: loading Triton (which `torch.optim`
    does lazily through torch._dynamo, and tensordict too) after the first EGL context
    segfaults the process; in the other order both coexist.
    """
    import importlib.util

    for name in ("triton", "tensordict"):
        try:
            if importlib.util.find_spec(name) is not None:
                importlib.import_module(name)
        except Exception:  # noqa: BLE001 - best effort; a broken Triton only matters to torch.compile
            pass


BACKGROUND, HAND, OBJECT = 0, 1, 2
SEGMENT_LABELS = {"background": BACKGROUND, "hand": HAND, "object": OBJECT}


def geom_classes(model: mujoco.MjModel) -> np.ndarray:
    """Per-geom class for segmentation: hand (a `robot0:` geom), object (any other geom on a body), background."""
    out = np.full(model.ngeom, BACKGROUND, dtype=np.uint8)
    for g in range(model.ngeom):
        name = model.geom(g).name
        body = model.geom_bodyid[g]
        if "robot0:" in name or "robot0:" in model.body(body).name:
            out[g] = HAND
        elif body != 0:
            out[g] = OBJECT
    return out


class SceneRenderer:
    """One offscreen OpenGL context drawing any model of a family (same meshes) from a fixed camera.

    Shadows and reflections are off: on a software rasteriser they cost 3-4x.
    """

    def __init__(self, model: mujoco.MjModel, width: int, height: int, geomgroups=(0, 1, 2), max_geom: int = 2000):
        from mujoco.rendering.classic import gl_context

        preload_before_gl()
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, height)
        self.width, self.height = width, height
        self.gl = gl_context.GLContext(width, height)
        self.gl.make_current()
        self.con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.con)
        self.scene = mujoco.MjvScene(model, max_geom)
        self.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        self.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        self.opt = mujoco.MjvOption()
        self.opt.geomgroup[:] = 0
        for g in geomgroups:
            self.opt.geomgroup[g] = 1
        self.cam = mujoco.MjvCamera()
        self.cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self.rect = mujoco.MjrRect(0, 0, width, height)
        self._rgb = np.empty((height, width, 3), dtype=np.uint8)

    def render(self, model, data, camera_id: int, out: np.ndarray | None = None, segmentation: np.ndarray | None = None,
               classes: np.ndarray | None = None):
        """Draw `data` (kinematics current) into `out` (H, W, 3) uint8; optionally the class map (H, W).

        `classes` is `geom_classes(model)` (computed by the caller once per model).
        """
        self.gl.make_current()
        self.cam.fixedcamid = camera_id
        mujoco.mjv_updateScene(model, data, self.opt, None, self.cam, mujoco.mjtCatBit.mjCAT_ALL, self.scene)
        mujoco.mjr_render(self.rect, self.scene, self.con)
        mujoco.mjr_readPixels(self._rgb, None, self.rect, self.con)
        out = np.empty((self.height, self.width, 3), np.uint8) if out is None else out
        out[:] = self._rgb[::-1]
        if segmentation is not None:
            self.scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 1
            self.scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 1
            try:
                mujoco.mjr_render(self.rect, self.scene, self.con)
                mujoco.mjr_readPixels(self._rgb, None, self.rect, self.con)
            finally:
                self.scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 0
                self.scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 0
            rgb = self._rgb[::-1].astype(np.int64)
            ids = rgb[..., 0] + 256 * rgb[..., 1] + 65536 * rgb[..., 2] - 1  # scene geom index, -1 = none
            ngeom = self.scene.ngeom
            objtype = np.array([self.scene.geoms[i].objtype for i in range(ngeom)], dtype=np.int64)
            objid = np.array([self.scene.geoms[i].objid for i in range(ngeom)], dtype=np.int64)
            classes = geom_classes(model) if classes is None else classes
            per_scene = np.where(objtype == int(mujoco.mjtObj.mjOBJ_GEOM), classes[np.clip(objid, 0, None)],
                                 BACKGROUND).astype(np.uint8)
            valid = (ids >= 0) & (ids < ngeom)
            segmentation[:] = np.where(valid, per_scene[np.clip(ids, 0, max(ngeom - 1, 0))], BACKGROUND)
        return out

    def close(self) -> None:
        if self.con is not None:
            self.gl.make_current()
            self.con.free()
            self.con = None
            self.gl.free()


def _prepare_kinematics(model, data) -> None:
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    mujoco.mj_camlight(model, data)


class BatchRenderer:
    """Images of N simulations from one camera, in this process or spread over worker processes.

    `models` are the distinct compiled models (one per object) and `model_index[i]` the model of
    simulation i. `render(qpos, mocap_pos, mocap_quat, ids)` draws the given state (after a physics
    step, so images show the state after the step) and returns (n, H, W, 3) uint8.
    """

    def __init__(self, models, model_index, camera: str, size: int = 224, workers: int = 0):
        self.models = list(models)
        self.model_index = np.asarray(model_index)
        self.num_envs = len(self.model_index)
        self.size = size
        self.camera = camera
        try:
            self.camera_id = self.models[0].camera(resolve_camera(self.models[0], camera)).id
        except KeyError as err:
            names = [self.models[0].camera(i).name for i in range(self.models[0].ncam)]
            raise ValueError(f"unknown camera {camera!r}; this scene has {names} ('arm' = the forearm camera)") from err
        self.workers = int(workers)
        self.env_geom_rgba = None
        """None, or (geom ids, (num_envs, len(ids), 4) colours) drawn instead of the models' (in-process only)."""
        self.images = np.zeros((self.num_envs, size, size, 3), dtype=np.uint8)
        if self.workers <= 0:
            self._renderer = SceneRenderer(self.models[0], size, size)
            self._datas = [mujoco.MjData(m) for m in self.models]
        else:
            self._start_workers()

    # in-process path
    def _render_local(self, qpos, mocap_pos, mocap_quat, ids) -> None:
        for i in ids:
            k = self.model_index[i]
            m, d = self.models[k], self._datas[k]
            d.qpos[:] = qpos[i]
            if m.nmocap:
                d.mocap_pos[:] = mocap_pos[i]
                d.mocap_quat[:] = mocap_quat[i]
            _prepare_kinematics(m, d)
            if self.env_geom_rgba is None:
                self._renderer.render(m, d, self.camera_id, out=self.images[i])
                continue
            geoms, rgba = self.env_geom_rgba  # per-env colours of these geoms (domain randomization)
            saved = m.geom_rgba[geoms].copy()
            m.geom_rgba[geoms] = rgba[i]
            try:
                self._renderer.render(m, d, self.camera_id, out=self.images[i])
            finally:
                m.geom_rgba[geoms] = saved

    def render(self, qpos, mocap_pos=None, mocap_quat=None, ids=None) -> np.ndarray:
        ids = np.arange(self.num_envs) if ids is None else np.asarray(ids)
        if self.workers <= 0:
            self._render_local(qpos, mocap_pos, mocap_quat, ids)
        else:
            self._render_remote(qpos, mocap_pos, mocap_quat, ids)
        return self.images[ids]

    def segmentation(self, qpos, mocap_pos=None, mocap_quat=None, i: int = 0) -> np.ndarray:
        """Class map (H, W) of simulation i: 0 background, 1 hand, 2 object (rendered in this process)."""
        if not hasattr(self, "_seg_renderer"):
            self._seg_renderer = self._renderer if self.workers <= 0 else SceneRenderer(self.models[0], self.size,
                                                                                      self.size)
            self._seg_datas = [mujoco.MjData(m) for m in self.models]
            self._seg_classes = [geom_classes(m) for m in self.models]
        k = self.model_index[i]
        m, d = self.models[k], self._seg_datas[k]
        d.qpos[:] = qpos[i]
        if m.nmocap:
            d.mocap_pos[:] = mocap_pos[i]
            d.mocap_quat[:] = mocap_quat[i]
        _prepare_kinematics(m, d)
        seg = np.zeros((self.size, self.size), np.uint8)
        self._seg_renderer.render(m, d, self.camera_id, segmentation=seg, classes=self._seg_classes[k])
        return seg

    # worker-process path: state in and images out through shared memory
    def _start_workers(self) -> None:
        import multiprocessing as mp
        from multiprocessing import shared_memory

        m0 = self.models[0]
        self._shapes = {"qpos": (self.num_envs, m0.nq), "mocap_pos": (self.num_envs, max(m0.nmocap, 1), 3),
                        "mocap_quat": (self.num_envs, max(m0.nmocap, 1), 4),
                        "images": (self.num_envs, self.size, self.size, 3)}
        dtypes = {"qpos": np.float64, "mocap_pos": np.float64, "mocap_quat": np.float64, "images": np.uint8}
        self._shm = {}
        self._arr = {}
        for key, shape in self._shapes.items():
            nbytes = int(np.prod(shape)) * np.dtype(dtypes[key]).itemsize
            shm = shared_memory.SharedMemory(create=True, size=max(nbytes, 1))
            self._shm[key] = shm
            self._arr[key] = np.ndarray(shape, dtype=dtypes[key], buffer=shm.buf)
        self.images = self._arr["images"]
        ctx = mp.get_context("spawn")
        self._pipes, self._procs = [], []
        for _ in range(self.workers):
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_render_worker, daemon=True,
                               args=(child, self.models, self.model_index, self.camera_id, self.size,
                                     {k: (s.name, self._shapes[k], dtypes[k]) for k, s in self._shm.items()}))
            proc.start()
            self._pipes.append(parent)
            self._procs.append(proc)
        for pipe in self._pipes:
            msg = pipe.recv()
            if msg != "ready":
                raise RuntimeError(f"render worker failed to start: {msg}")

    def _render_remote(self, qpos, mocap_pos, mocap_quat, ids) -> None:
        self._arr["qpos"][ids] = qpos[ids]
        if mocap_pos is not None and self.models[0].nmocap:
            self._arr["mocap_pos"][ids] = mocap_pos[ids]
            self._arr["mocap_quat"][ids] = mocap_quat[ids]
        chunks = np.array_split(ids, self.workers)
        for pipe, chunk in zip(self._pipes, chunks):
            pipe.send(chunk)
        for pipe in self._pipes:
            msg = pipe.recv()
            if msg != "done":
                raise RuntimeError(f"render worker failed: {msg}")

    def close(self) -> None:
        if self.workers > 0 and getattr(self, "_procs", None):
            for pipe in self._pipes:
                try:
                    pipe.send(None)
                except (BrokenPipeError, OSError):
                    pass
            for proc in self._procs:
                proc.join(timeout=5)
            self.images = self.images.copy()
            for shm in self._shm.values():
                shm.close()
                shm.unlink()
            self._procs = []
        elif self.workers <= 0 and getattr(self, "_renderer", None) is not None:
            self._renderer.close()
            self._renderer = None

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


def _render_worker(pipe, models, model_index, camera_id, size, shm_spec) -> None:
    from multiprocessing import shared_memory

    try:
        import vtdexmanip  # noqa: F401  (MUJOCO_GL)

        shms = {k: shared_memory.SharedMemory(name=name) for k, (name, _, _) in shm_spec.items()}
        arr = {k: np.ndarray(shape, dtype=dtype, buffer=shms[k].buf) for k, (_, shape, dtype) in shm_spec.items()}
        renderer = SceneRenderer(models[0], size, size)
        datas = [mujoco.MjData(m) for m in models]
        pipe.send("ready")
    except Exception as err:  # pragma: no cover - reported to the parent
        pipe.send(f"{type(err).__name__}: {err}")
        return
    while True:
        ids = pipe.recv()
        if ids is None:
            break
        try:
            for i in ids:
                k = model_index[i]
                m, d = models[k], datas[k]
                d.qpos[:] = arr["qpos"][i]
                if m.nmocap:
                    d.mocap_pos[:] = arr["mocap_pos"][i]
                    d.mocap_quat[:] = arr["mocap_quat"][i]
                _prepare_kinematics(m, d)
                renderer.render(m, d, camera_id, out=arr["images"][i])
            pipe.send("done")
        except Exception as err:  # pragma: no cover
            pipe.send(f"{type(err).__name__}: {err}")
    renderer.close()
    for s in shms.values():
        s.close()
