"""Camera images of a `WarpSim` with MuJoCo Warp's ray-traced batch renderer.

`WarpBatchRenderer` has the interface of `sim.render.BatchRenderer` (``render(qpos, mocap_pos, mocap_quat,
ids) -> (n, H, W, 3) uint8``), so the env uses it unchanged on the ``warp`` back end: one render context
per structure group, the same camera and image size as the EGL renderer. It draws the state the
simulator holds (the arrays passed in are the simulator's own host mirror; they are pushed and the
kinematics recomputed first, so images after a reset show the reset state). Ray tracing lights the scene
differently from OpenGL: images agree with the EGL ones in content (where hand and object are), not in
pixel values. Not supported here: per-env object colours (domain randomization) and segmentation maps.

``device_images()`` returns the frames as torch tensors on the Warp device without a copy to the host, and
``device_batch(ids)`` the (n, H, W, 3) batch of worlds ``ids`` in env order (what the env's ``"image"``
observation is in ``array_backend="torch"`` mode); ``render`` copies them to numpy for the host-side task
code. With a ``WarpSim(arrays="torch")`` the render launches are ordered after the torch work on the
device state and before the torch work that reads the frames (`WarpSim._warp_after_torch`, no host
synchronisation); each context's pixel offset is read once at construction, not per frame.
"""

from __future__ import annotations

import contextlib

import numpy as np

from .render import resolve_camera


class WarpBatchRenderer:
    def __init__(self, sim, camera: str, size: int = 224):
        self.sim = sim
        self.size = int(size)
        self.num_envs = sum(g.nworld for g in sim.groups)
        template = sim.groups[0].template
        self.camera = resolve_camera(template, camera)
        names = [template.camera(i).name for i in range(template.ncam)]
        if self.camera not in names:
            raise ValueError(f"unknown camera {camera!r}; this scene has {names} ('arm' = the forearm camera)")
        wp, mjw = sim.wp, sim.mjw
        with wp.ScopedDevice(sim.device):
            self.contexts = [mjw.create_render_context(g.template, nworld=g.nworld, cam_res=(self.size, self.size),
                                                       render_rgb=True, render_depth=False, render_seg=False,
                                                       cam_active=[self.camera], enabled_geom_groups=[0, 1, 2])
                             for g in sim.groups]
        self.images = np.zeros((self.num_envs, self.size, self.size, 3), dtype=np.uint8)
        self._rgb_adr = [int(rc.rgb_adr.numpy()[0]) for rc in self.contexts]  # fixed per context (setup only)
        self._group_rows = None  # torch index tensors of the groups' worlds (device_batch, built on first use)
        self._env_geom_rgba = None

    @property
    def env_geom_rgba(self):
        return self._env_geom_rgba

    @env_geom_rgba.setter
    def env_geom_rgba(self, value) -> None:
        if value is not None:
            raise NotImplementedError("per-env object colours (domain randomization 'object_colors') are not "
                                      "supported by the warp batch renderer; use --backend cpu (EGL) for them")
        self._env_geom_rgba = None

    def _render_groups(self, ids, sync: bool = True) -> list:
        """Render the groups holding `ids`; the render context of each (None: not rendered)."""
        wp, mjw = self.sim.wp, self.sim.mjw
        if sync:
            self.sim.forward()  # the host state (e.g. just reset) on the device, kinematics recomputed
        out = []
        ordered = self.sim._warp_after_torch() if getattr(self.sim, "arrays", "numpy") == "torch" else \
            contextlib.nullcontext()
        with wp.ScopedDevice(self.sim.device), ordered:
            for g, rc in zip(self.sim.groups, self.contexts):
                if ids is not None and not np.isin(g.ids, ids).any():
                    out.append(None)
                    continue
                mjw.refit_bvh(g.m, g.d, rc)
                mjw.render(g.m, g.d, rc)
                out.append(rc)
        return out

    def device_images(self, sync: bool = True, ids=None) -> list:
        """Per structure group, (nworld, H, W, 3) uint8 torch tensors on the Warp device (worlds ``group.ids``).
        ``sync=False`` draws the device state as it is (right after `WarpSim.step`, which leaves it current),
        without pushing the host state first. ``ids`` (host integers): only the groups holding them are drawn,
        the others' entries are None."""
        import torch

        frames = []
        sel = None if ids is None else np.asarray(ids)
        for rc, adr in zip(self._render_groups(sel, sync), self._rgb_adr):
            if rc is None:
                frames.append(None)
                continue
            packed = self.sim.wp.to_torch(rc.rgb_data)[:, adr: adr + self.size * self.size]
            u8 = packed.contiguous().view(torch.uint8).reshape(packed.shape[0], self.size, self.size, 4)
            frames.append(u8[..., [2, 1, 0]])  # little-endian 0xAARRGGBB: bytes B, G, R, A
        return frames

    def device_batch(self, ids=None, sync: bool = False):
        """(n, H, W, 3) uint8 torch tensor on the Warp device: the images of worlds ``ids`` (all: None) in that
        order, as `render` returns them on the host. ``ids`` as host integers draws only the groups holding
        them; as a torch tensor (on the device) every group is drawn and the rows are picked on the device, so
        nothing is read back. A new tensor per call; ``sync`` as in `device_images`."""
        import torch

        host_ids = None if ids is None or isinstance(ids, torch.Tensor) else np.asarray(ids, dtype=np.int64).reshape(-1)
        if host_ids is not None and host_ids.size == 0:
            return torch.zeros((0, self.size, self.size, 3), dtype=torch.uint8,
                               device=self.sim.wp.device_to_torch(self.sim.device))
        frames = self.device_images(sync, host_ids)
        groups = self.sim.groups
        if len(groups) == 1 and np.array_equal(groups[0].ids, np.arange(self.num_envs)):
            full = frames[0]
        else:
            device = next(f.device for f in frames if f is not None)
            if self._group_rows is None:
                self._group_rows = [torch.as_tensor(g.ids, device=device) for g in groups]
            full = torch.empty((self.num_envs, self.size, self.size, 3), dtype=torch.uint8, device=device)
            for rows, f in zip(self._group_rows, frames):
                if f is not None:  # groups not drawn hold no row of `ids`
                    full[rows] = f
        if ids is None:
            return full
        rows = ids if isinstance(ids, torch.Tensor) else torch.as_tensor(host_ids, device=full.device)
        return full[rows.reshape(-1)]

    def render(self, qpos=None, mocap_pos=None, mocap_quat=None, ids=None) -> np.ndarray:
        sel = None if ids is None else np.asarray(ids)
        for g, rc in zip(self.sim.groups, self._render_groups(sel)):
            if rc is None:
                continue
            adr = int(rc.rgb_adr.numpy()[0])
            packed = rc.rgb_data.numpy()[:, adr: adr + self.size * self.size]
            u8 = np.ascontiguousarray(packed).view(np.uint8).reshape(g.nworld, self.size, self.size, 4)
            self.images[g.ids] = u8[..., [2, 1, 0]]  # little-endian 0xAARRGGBB: bytes B, G, R, A
        return self.images if sel is None else self.images[sel]

    def segmentation(self, *args, **kwargs):
        raise NotImplementedError("segmentation maps come from the EGL renderer; build the env with --backend cpu")

    def close(self) -> None:
        self.contexts = []
