"""Camera images of a `WarpSim` with MuJoCo Warp's ray-traced batch renderer.

`WarpBatchRenderer` has the interface of `sim.render.BatchRenderer` (``render(qpos, mocap_pos, mocap_quat,
ids) -> (n, H, W, 3) uint8``), so the env uses it unchanged on the ``warp`` back end: one render context
per structure group, the same camera and image size as the EGL renderer. It draws the state the
simulator holds (the arrays passed in are the simulator's own host mirror; they are pushed and the
kinematics recomputed first, so images after a reset show the reset state). Ray tracing lights the scene
differently from OpenGL: images agree with the EGL ones in content (where hand and object are), not in
pixel values. Not supported here: per-env object colours (domain randomization) and segmentation maps.

On a CUDA device ``device_images()`` returns the frames as torch tensors without a copy to the host;
``render`` copies them to numpy for the host-side task code of today.
"""

from __future__ import annotations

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
        with wp.ScopedDevice(self.sim.device):
            for g, rc in zip(self.sim.groups, self.contexts):
                if ids is not None and not np.isin(g.ids, ids).any():
                    out.append(None)
                    continue
                mjw.refit_bvh(g.m, g.d, rc)
                mjw.render(g.m, g.d, rc)
                out.append(rc)
        return out

    def device_images(self, sync: bool = True) -> list:
        """Per structure group, (nworld, H, W, 3) uint8 torch tensors on the Warp device (worlds ``group.ids``).
        ``sync=False`` draws the device state as it is (right after `WarpSim.step`, which leaves it current),
        without pushing the host state first."""
        import torch

        frames = []
        for rc in self._render_groups(None, sync):
            adr = int(rc.rgb_adr.numpy()[0])
            packed = self.sim.wp.to_torch(rc.rgb_data)[:, adr: adr + self.size * self.size]
            u8 = packed.contiguous().view(torch.uint8).reshape(packed.shape[0], self.size, self.size, 4)
            frames.append(u8[..., [2, 1, 0]])
        return frames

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
