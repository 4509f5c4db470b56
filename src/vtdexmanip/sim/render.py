"""Offscreen rendering with MuJoCo's `Renderer` (EGL on a headless machine)."""

from __future__ import annotations

import os

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402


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


def run_view_setup(run_dir: str | None, task_name: str | None, obj: str | None):
    """(run config or None, task name, object) for `vtdex view`: with a run, its task and, unless `obj` is
    given, its first training object (`--object` runs; the files' recorded sha256 is checked)."""
    if run_dir is None:
        return None, task_name or "bottle_cap", obj
    from ..rl.train import run_config_from_dir
    from .user_objects import check_file_hashes

    cfg = run_config_from_dir(run_dir)
    if task_name is not None and cfg.task != task_name:
        raise ValueError(f"run {run_dir} was trained on {cfg.task!r}, not {task_name!r}")
    if obj is None and cfg.objects:
        check_file_hashes(cfg.object_files, f"cannot show {run_dir} with its training objects")
        obj = cfg.objects[0]
    return cfg, cfg.task, obj


def render_task_image(task_name: str | None, out: str, camera: str = "ego", obj: str | None = None, size: int = 480,
                      run_dir: str | None = None) -> str:
    """The task's scene at reset (with `run_dir`: the run's task and first training object) as a PNG."""
    from PIL import Image

    from ..tasks.base import EnvConfig, VTDexEnv
    from ..tasks.registry import make_task

    _, task_name, obj = run_view_setup(run_dir, task_name, obj)
    env = VTDexEnv(make_task(task_name), EnvConfig(num_envs=1, objects=(obj,) if obj else None, nthread=1))
    env.reset(seed=0)
    model = env.object_models[0]
    data = env.sim.get_data(0)
    mujoco.mj_forward(model, data)
    Image.fromarray(render(model, data, camera, size)).save(out)
    return out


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
            self._renderer.render(m, d, self.camera_id, out=self.images[i])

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


def render_rollout(task_name: str | None, out: str, steps: int, camera: str = "ego", obj: str | None = None,
                   size: int = 320, run_dir: str | None = None, seed: int = 0, fps: int = 30) -> str:
    """A short rollout as a video (.mp4 through imageio-ffmpeg, or .gif): random actions, or the mean
    action of a trained run's policy when `run_dir` is given (on `obj`, by default the run's first training
    object, else the first seen one). Frames are drawn every other policy step."""
    import imageio.v2 as imageio
    import torch

    from ..tasks.base import EnvConfig, VTDexEnv
    from ..tasks.registry import make_task

    if steps < 1:
        raise ValueError("--steps must be >= 1")
    if not out.lower().endswith((".mp4", ".gif")):
        raise ValueError(f"video output must end in .mp4 or .gif, got {out!r}")
    rng = np.random.default_rng(seed)
    policy = vec = None
    cfg, task_name, obj = run_view_setup(run_dir, task_name, obj)
    if run_dir is not None:
        from ..rl.train import Trainer, load_checkpoint, load_policy

        cfg.num_envs = 1
        cfg.objects = (obj,) if obj else None
        trainer = Trainer(cfg, quiet=True)
        load_policy(trainer.alg, load_checkpoint(run_dir))
        policy, vec, env = trainer.alg.get_policy(), trainer.vec, trainer.env
    else:
        env = VTDexEnv(make_task(task_name), EnvConfig(num_envs=1, objects=(obj,) if obj else None, nthread=1,
                                                        seed=seed))
        env.reset(seed=seed)
    renderer = BatchRenderer(env.object_models, env.object_index, camera, size)
    frames = []
    obs = vec.get_observations() if vec is not None else None
    for t in range(steps):
        if policy is not None:
            with torch.inference_mode():
                obs, *_ = vec.step(policy(obs))
        else:
            env.step(rng.normal(0.0, 0.5, size=(1, env.num_actions)).clip(-1, 1))
        if t % 2 == 0:
            frames.append(renderer.render(env.sim.qpos, env.sim.mocap_pos, env.sim.mocap_quat)[0].copy())
    renderer.close()
    if out.lower().endswith(".mp4"):
        imageio.mimwrite(out, frames, fps=fps, macro_block_size=16)
    else:
        imageio.mimwrite(out, frames, duration=1.0 / fps)
    return out
