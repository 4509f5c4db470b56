"""BottleCap Turning: unscrew a bottle's cap by more than 6 rad with a palm-down Shadow Hand.

Reward (benchmark weights [0.5, 1, 0.5, 0]) per step, each term logged on its own:
    angle        0.5 * min(theta, 7)
    velocity     1.0 * clamp(dtheta, -10, 10), positive values only while a pad touches the cap
    tip_height   0.5 * exp(-10 * sum_tips |z_target - z_tip|)
    success      5 while success is latched
Success: theta > 6 rad (latched). Termination: theta > 6.15 rad; timeout at 500 steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from ..sim import scene
from ..sim.hand import PAD_NAMES, attach_hand, hand_names
from ..sim.objects.bottles import Bottle, bottles
from ..sim.user_bottles import UserBottle, load_user_bottle
from .base import EnvConfig, VTDexEnv
from ..xp import namespace
from .common import (angle_term, check_placement, part_offsets, shift_new_bodies, tip_height_term,
                     top_level_bodies)
from .rotation import RotationTask, turning_state


@dataclass
class BottleCapConfig:
    episode_length: int = 500
    reward_scales: dict[str, float] = field(default_factory=lambda: {
        "angle": 0.5, "velocity": 1.0, "tip_height": 0.5, "action": 0.0, "success": 5.0})
    """Scale of each reward term (the env multiplies and sums them in this order)."""
    angle_cap: float = 7.0
    velocity_clip: float = 10.0
    success_angle: float = 6.0
    terminate_angle: float = 6.15
    touch_gate: bool = True
    cap_damping: float = 0.01
    """Viscous cap damping (N m s/rad); the original's 0.1 sits on a drive-less DOF (deviations)."""
    cap_friction: float = 1.0
    placement: str = "task"
    """"task": one hand mount for every bottle, each bottle at its own offset (`part_offsets`); "object": the
    mount follows each bottle's cap (`palm_clearance` above it), as runs before protocol 2 (tasks/common.py)."""
    palm_clearance: float = 0.035
    """Placement "object": palm surface height above the cap's top at the zero pose (m)."""
    knuckle_offset: float = 0.015
    """How far the index/middle knuckles sit behind the cap axis (m); with placement "task", behind the
    axis of a bottle at offset 0."""
    cap_top_height: float = 0.16
    """Placement "task": height of the cap's top above the table for a bottle at offset 0 (m)."""
    mount_clearance: float = 0.045
    """Placement "task": palm surface height above `cap_top_height` at the zero pose (m)."""
    offset_half_span: tuple[float, float] = (0.0075, 0.01)
    """Placement "task": the seen bottles' offsets (x along the fingers, z) span +-these (m)."""
    offset_unseen_beyond: tuple[float, float] = (0.005, 0.0075)
    """Placement "task": the unseen bottles' offsets lie up to this far beyond the seen span (m)."""
    hand_q_interval: float = 0.05
    hand_v_interval: float = 0.1
    hand_root_noise: float = 0.01


class BottleCapTask(RotationTask):
    name = "bottle_cap"
    gym_id = "VTDex-BottleCap-v0"
    title = "BottleCap Turning"
    progress_label = "max cap angle (rad)"
    array_backends = ("numpy", "torch")

    @classmethod
    def default_config(cls) -> BottleCapConfig:
        return BottleCapConfig()

    def objects(self, split: str) -> tuple[Bottle, ...]:
        return bottles(split)

    def user_object(self, path: str) -> UserBottle:
        """A user bottle: a URDF (bottle and cap links on a revolute joint) or an MJCF fragment (a body with
        the cap as a child body on a hinge), PATH or PATH@SCALE; see `sim/user_bottles.py`."""
        return load_user_bottle(path)

    # -- scene ------------------------------------------------------------------------------------
    def build_spec(self, obj: Bottle | UserBottle, env_config: EnvConfig) -> mujoco.MjSpec:
        cfg = self.config
        spec = scene.new_scene(env_config.timestep)
        scene.add_table(spec)
        top = scene.TABLE_HEIGHT
        before = top_level_bodies(spec)
        if isinstance(obj, UserBottle):  # the file's bottle, its cap on cap_hinge (sim/user_bottles.py)
            obj.add_to(spec, top, cfg.cap_damping, cfg.cap_friction)
        else:
            bottle = spec.worldbody.add_body(name="bottle", pos=[0, 0, top])
            cyl = mujoco.mjtGeom.mjGEOM_CYLINDER
            bottle.add_geom(name="bottle_body", type=cyl, size=[obj.body_radius, obj.body_height / 2, 0],
                            pos=[0, 0, obj.body_height / 2], rgba=list(obj.body_rgba))
            shoulder_r = 0.5 * (obj.body_radius + obj.neck_radius)
            bottle.add_geom(name="bottle_shoulder", type=cyl, size=[shoulder_r, obj.shoulder_height / 2, 0],
                            pos=[0, 0, obj.body_height + obj.shoulder_height / 2], rgba=list(obj.body_rgba))
            bottle.add_geom(name="bottle_neck", type=cyl, size=[obj.neck_radius, obj.neck_height / 2, 0],
                            pos=[0, 0, obj.body_height + obj.shoulder_height + obj.neck_height / 2],
                            rgba=list(obj.body_rgba))
            cap = bottle.add_body(name="cap", pos=[0, 0, obj.cap_base])
            cap.add_joint(name="cap_hinge", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1], range=[0, 2 * math.pi],
                          limited=mujoco.mjtLimited.mjLIMITED_TRUE, damping=cfg.cap_damping)
            cap.add_geom(name="cap", type=cyl, size=[obj.cap_radius, obj.cap_height / 2, 0], pos=[0, 0, obj.cap_height / 2],
                         rgba=list(obj.cap_rgba), mass=obj.cap_mass, condim=4, friction=[cfg.cap_friction, 0.02, 0.001])
            # a visual stripe so a camera can see the cap turn
            cap.add_geom(name="cap_mark", type=mujoco.mjtGeom.mjGEOM_BOX,
                         size=[obj.cap_radius * 0.8, 0.0025, 0.0006], pos=[obj.cap_radius * 0.2, 0, obj.cap_height],
                         rgba=[1, 1, 1, 1], contype=0, conaffinity=0, mass=0, density=0)
        if cfg.placement == "task":
            shift = self.placement_shift(obj)
            shift_new_bodies(spec, before, shift, "bottle", getattr(obj, "body_radius", 0.03))
            pos, quat = scene.palm_down_mount((-cfg.knuckle_offset, 0.0),
                                              top + cfg.cap_top_height + cfg.mount_clearance)
        else:
            pos, quat = scene.palm_down_mount((-cfg.knuckle_offset, 0.0), top + obj.cap_top + cfg.palm_clearance)
        attach_hand(spec, "rh/", pos, quat)
        # contact sensors: is there a contact with the cap inside pad i's sensing volume (either geom order)?
        for pad in PAD_NAMES:
            spec.add_sensor(name=f"cap_contact_{pad}", type=mujoco.mjtSensor.mjSENS_CONTACT,
                            objtype=mujoco.mjtObj.mjOBJ_SITE, objname=f"rh/robot0:touch_{pad}",
                            reftype=mujoco.mjtObj.mjOBJ_BODY, refname="cap", intprm=[1, 1, 1])
        scene.add_camera(spec, "ego", np.array([-0.25, 0.35, 0.5]) + [0, 0, top], np.array([0.02, -0.02, 0.1]) + [0, 0, top])
        scene.add_camera(spec, "third", np.array([0.25, 0.35, 0.5]) + [0, 0, top], np.array([-0.02, -0.02, 0.1]) + [0, 0, top])
        return spec

    def placement_shift(self, obj) -> np.ndarray:
        """Where `obj` stands relative to its own build position (x, y, z; m): with placement "task", its
        tabulated offset from the task's reference (the cap's top at `cap_top_height`, a user bottle at offset
        0); with placement "object", zero (the hand moves instead)."""
        cfg = self.config
        if check_placement(cfg.placement) == "object":
            return np.zeros(3)
        named = not isinstance(obj, UserBottle)
        dx, dz = (self._offsets(axis)[obj.name] if named else 0.0 for axis in (0, 1))
        return np.array([dx, 0.0, cfg.cap_top_height + dz - obj.cap_top])

    def _offsets(self, axis: int) -> dict[str, float]:
        cfg = self.config
        seen, unseen = ([b.name for b in bottles(s)] for s in ("seen", "unseen"))
        return part_offsets(seen, unseen, cfg.offset_half_span[axis], cfg.offset_unseen_beyond[axis], 101 + axis)

    def setup(self, env: VTDexEnv) -> None:
        m = env.model
        joint = m.joint("cap_hinge")
        self.cap_q, self.cap_d = int(joint.qposadr[0]), int(joint.dofadr[0])
        self.gate_adr = env.on_device(np.array([m.sensor_adr[m.sensor(f"cap_contact_{p}").id] for p in PAD_NAMES]))
        self.cap_body = m.body("cap").id
        self.cap_center_z = env.on_device(np.array([
            scene.TABLE_HEIGHT + env.objects[k].cap_center + self.placement_shift(env.objects[k])[2]
            for k in env.object_index]))

    # -- state access -------------------------------------------------------------------------------
    def cap_angle(self, env: VTDexEnv) -> np.ndarray:
        return env.sim.qpos[:, self.cap_q]

    def cap_velocity(self, env: VTDexEnv) -> np.ndarray:
        return env.sim.qvel[:, self.cap_d]

    def pads_on_cap(self, env: VTDexEnv) -> np.ndarray:
        """(N, 20) bool: pad i has a contact with the cap (either geom order)."""
        return env.sim["sensordata"][:, self.gate_adr] > 0

    # -- reset --------------------------------------------------------------------------------------
    def reset(self, env: VTDexEnv, ids: np.ndarray) -> None:
        cfg = self.config
        env.hand_state_reset(ids, cfg.hand_q_interval, cfg.hand_v_interval)
        env.hand_root_noise(ids, cfg.hand_root_noise)
        env.sim.qpos[ids, self.cap_q] = 0.0
        env.sim.qvel[ids, self.cap_d] = 0.0

    # -- reward, success, termination -----------------------------------------------------------------
    def reward_terms(self, env: VTDexEnv) -> dict[str, np.ndarray]:
        cfg = self.config
        theta, dtheta = self.cap_angle(env), self.cap_velocity(env)
        return {
            "angle": angle_term(theta, cfg.angle_cap),
            "velocity": velocity_term(dtheta, self.pads_on_cap(env), cfg.velocity_clip, cfg.touch_gate),
            "tip_height": tip_height_term(env.tip_positions()[:, :, 2], self.cap_center_z),
        }

    def angle(self, env: VTDexEnv) -> np.ndarray:
        """The turning angle whose thresholds are success and termination (`RotationTask`): the cap's."""
        return self.cap_angle(env)

    def privileged(self, env: VTDexEnv) -> np.ndarray:
        """(N, 10): angle, scaled velocity, sin, cos, any pad on the cap, tip heights above the cap's centre
        (numpy float64, or tensors in the state's dtype)."""
        theta, dtheta = self.cap_angle(env), self.cap_velocity(env)
        tips = env.tip_positions()
        return namespace(theta).concat([
            *turning_state(theta, dtheta, self.pads_on_cap(env)),
            tips[:, :, 2] - self.cap_center_z[:, None],
        ], axis=1)


def velocity_term(dtheta: np.ndarray, pads_on_cap: np.ndarray, clip: float = 10.0, gate: bool = True) -> np.ndarray:
    """Clamped cap velocity; positive values count only while at least one pad touches the cap.
    (numpy arrays or torch tensors, vtdexmanip.xp)"""
    xp = namespace(dtheta, pads_on_cap)
    v = xp.clip(dtheta, -clip, clip)
    if gate:
        touching = xp.any(pads_on_cap, axis=1)
        v = xp.where((v > 0) & ~touching, 0.0, v)
    return v


__all__ = ["BottleCapConfig", "BottleCapTask", "angle_term", "velocity_term", "tip_height_term", "hand_names"]
