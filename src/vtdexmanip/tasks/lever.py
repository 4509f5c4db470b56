"""Lever Sliding: slide a handle along its rail by more than 15 cm with a palm-down Shadow Hand.

Each object is a rail-and-slider mechanism welded to the table: a fixed part (rail, tube,
housing, lock body) and a 1 kg slider on a prismatic joint (stiffness 1 N/m, damping 0.5 N s/m,
dry friction 1.5 N). The slider moves along -y, sideways under the hand toward its little
finger, where the wrist's larger deviation range points. Let s be the slider's joint position,
h the handle point at reset (world), d_f = sum_tips |h - tip| and d_p = |h - palm point|.
Reward per step, each term logged on its own:
    up          (d_f < 1.5) ? s + 2 ds/dt : 0
    fingers     exp(-10 d_f)
    palm        exp(-10 d_p)
    success     5 while success is latched (the original's bonus never fired, facts 7.8)
Success: s > 0.15 m (latched). Reset: s > 0.17 m, d_f >= 1.5 m, or timeout at 250 steps.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import mujoco
import numpy as np

from ..sim import scene
from ..sim.hand import PAD_NAMES, attach_hand, hand_names
from ..sim.objects.levers import (BASE_SLOTS, KINDS, SEEN_MECHANISMS, SLIDER_SLOTS, Mechanism, layout_top,
                                  mechanisms, slot_volume)
from ..sim.quat import quat_rotate, quat_rotate_inverse
from ..xp import namespace
from .base import EnvConfig, Task, VTDexEnv
from .common import (check_placement, mount_homes, part_offsets, place_hands, shift_new_bodies,
                     top_level_bodies)

BOX = mujoco.mjtGeom.mjGEOM_BOX
CAPSULE = mujoco.mjtGeom.mjGEOM_CAPSULE
CYLINDER = mujoco.mjtGeom.mjGEOM_CYLINDER

SLIDE_AXIS = (0.0, -1.0, 0.0)
USER_HANDLE_SHARE = 0.1  # of the slider's mass carried by a user handle


@dataclass(frozen=True)
class UserMechanism:
    """A telescoping slide whose pull handle is a user mesh / MJCF object (see `LeverTask.user_object`).

    The object stands on the inner member's front end (its bounding box's bottom on the member's
    top) in place of the procedural tab and bar; the slider's total mass stays `slider_mass`. Its
    model layout differs from the procedural mechanisms', so an env runs either user objects of one
    file or named mechanisms.
    """

    name: str
    rail: Mechanism
    handle: object  # sim.user_objects.UserObject

    @property
    def kind(self) -> str:
        return self.rail.kind

    @property
    def axis_height(self) -> float:
        return self.rail.axis_height

    @property
    def base_rgba(self):
        return self.rail.base_rgba

    @property
    def slider_rgba(self):
        return self.rail.slider_rgba

    def layout(self) -> dict[str, tuple | None]:
        out = dict(self.rail.layout())
        out["slider_stem"] = out["slider_grip"] = None
        return out

    @property
    def handle_offset(self) -> tuple[float, float, float]:
        pos, size, _ = self.rail.layout()["slider_main"]
        return (0.0, 0.006, pos[2] + size[2] + float(self.handle.half_extents[2]))

    @property
    def handle_height(self) -> float:
        return self.axis_height + self.handle_offset[2]

    @property
    def top(self) -> float:
        user_top = self.handle_height + float(self.handle.half_extents[2])
        return max(layout_top(self.layout(), self.axis_height), user_top)


@dataclass
class LeverConfig:
    episode_length: int = 250
    reward_scales: dict[str, float] = field(default_factory=lambda: {
        "up": 1.0, "fingers": 1.0, "palm": 1.0, "success": 5.0})
    """Scale of each reward term (the env multiplies and sums them in this order)."""
    up_velocity_weight: float = 2.0
    """The weight of ds/dt inside the `up` term (s + 2 ds/dt)."""
    distance_scale: float = 10.0
    far_distance: float = 1.5
    """d_f at or beyond which the `up` term is zero and the episode resets (m, summed over 5 tips)."""
    success_position: float = 0.15
    reset_position: float = 0.17
    slide_range: tuple[float, float] = (-0.016, 0.2)
    slide_stiffness: float = 1.0
    slide_damping: float = 0.5
    slide_frictionloss: float = 1.5
    surface_friction: float = 1.0
    slider_mass: float = 1.0
    placement: str = "task"
    """"task": one hand mount for every lever, each mechanism at its own offset (`part_offsets`); "object": the
    mount follows each mechanism's top (`palm_clearance` above it), as runs before protocol 2."""
    palm_clearance: float = 0.025
    """Placement "object": palm surface height above the mechanism's top at the zero pose (m)."""
    top_height: float = 0.10
    """Placement "task": height of the mechanism's top above the table for a lever at offset 0 (m)."""
    mount_clearance: float = 0.0375
    """Placement "task": palm surface height above `top_height` at the zero pose (m)."""
    offset_half_span: tuple[float, float] = (0.01, 0.015)
    """Placement "task": the seen levers' offsets (x along the fingers, z) span +-these (m)."""
    offset_unseen_beyond: tuple[float, float] = (0.005, 0.0075)
    """Placement "task": the unseen levers' offsets lie up to this far beyond the seen span (m)."""
    handle_reach: float = 0.05
    """How far ahead of the index/middle knuckles (along the fingers) the handle sits (m)."""
    handle_lateral: float = -0.011
    """Sideways offset of the handle from the index/middle knuckle midpoint (m; -0.011 = under the middle finger)."""
    palm_point: tuple[float, float, float] = (0.0, -0.02, 0.08)
    """The palm point of d_p in the palm body's frame (the original: 0.08 along local z, -0.02 along local y)."""
    hand_q_interval: float = 0.05
    hand_v_interval: float = 0.1
    hand_root_noise: float = 0.01


class LeverTask(Task):
    sim_outputs = ("site_xpos", "xpos", "xquat")
    name = "lever"
    gym_id = "VTDex-Lever-v0"
    title = "Lever Sliding"
    progress_label = "max slider position (m)"
    array_backends = ("numpy", "torch")

    @classmethod
    def default_config(cls) -> LeverConfig:
        return LeverConfig()

    def objects(self, split: str) -> tuple[Mechanism, ...]:
        return mechanisms(split)

    def user_object(self, path: str) -> UserMechanism:
        """A telescoping slide with the user's mesh / MJCF object as its pull handle.

        The handle carries USER_HANDLE_SHARE of the slider's mass; the rest is in the slide's members."""
        from ..sim.user_objects import load_user_object

        rail = SEEN_MECHANISMS[KINDS.index("telescoping_slide")]
        handle = load_user_object(path, mass=USER_HANDLE_SHARE * self.config.slider_mass)
        return UserMechanism(name=os.path.basename(path), rail=rail, handle=handle)

    # -- scene ------------------------------------------------------------------------------------
    def build_spec(self, obj: Mechanism | UserMechanism, env_config: EnvConfig) -> mujoco.MjSpec:
        cfg = self.config
        spec = scene.new_scene(env_config.timestep)
        spec.compiler.degree = False  # angles in this spec are radians (MjSpec's default unit is degrees)
        scene.add_table(spec)
        top = scene.TABLE_HEIGHT
        layout = obj.layout()
        friction = [cfg.surface_friction, 0.005, 0.0001]
        before = top_level_bodies(spec)
        base = spec.worldbody.add_body(name="mechanism", pos=[0, 0, top])
        slider = spec.worldbody.add_body(name="slider", pos=[0, 0, top + obj.axis_height])
        user = isinstance(obj, UserMechanism)
        # the slider's mass is split over its visible geoms by volume (a user handle has its own share)
        volumes = {slot: slot_volume(slot, layout[slot][1]) for slot in SLIDER_SLOTS if layout[slot] is not None}
        own_mass = cfg.slider_mass - (obj.handle.mass if user else 0.0)
        slider.add_joint(name="slide", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=list(SLIDE_AXIS),
                         range=list(cfg.slide_range), limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                         stiffness=cfg.slide_stiffness, springref=0.0, damping=cfg.slide_damping,
                         frictionloss=cfg.slide_frictionloss)
        types = {"base_main": BOX, "base_tube": CYLINDER, "base_foot_a": BOX, "base_foot_b": BOX,
                 "slider_main": BOX, "slider_rod": CYLINDER, "slider_stem": CAPSULE, "slider_grip": CAPSULE}
        for slot in BASE_SLOTS + SLIDER_SLOTS:
            body, rgba = (base, obj.base_rgba) if slot in BASE_SLOTS else (slider, obj.slider_rgba)
            mass = own_mass * volumes[slot] / sum(volumes.values()) if slot in volumes else 0.0
            geom = body.add_geom(name=slot, type=types[slot], rgba=list(rgba), friction=friction, mass=mass,
                                 density=0.0)
            item = layout[slot]
            if item is None:
                scene.hide_geom(geom)
                continue
            pos, size, quat = item
            geom.pos = list(pos)
            geom.size = list(size) + [0.0] * (3 - len(size))
            if quat is not None:
                geom.quat = list(quat)
        if user:  # the user geometry is centred on its bounding box; move it onto the inner member
            before = {f.id for f in slider.frames}
            obj.handle.add_geoms(slider, "user_", friction=friction)
            for frame in slider.frames:
                if frame.id not in before:
                    frame.pos = (np.asarray(frame.pos) + obj.handle_offset).tolist()
        slider.add_site(name="handle", pos=list(obj.handle_offset), size=[0.004] * 3, group=5)
        spec.add_exclude(bodyname1="mechanism", bodyname2="slider")  # the slider rides in / on its rail
        knuckle = (-cfg.handle_reach, -cfg.handle_lateral)
        if cfg.placement == "task":
            shift_new_bodies(spec, before, self.placement_shift(obj), "mechanism", 0.02)
            pos, quat = scene.palm_down_mount(knuckle, top + cfg.top_height + cfg.mount_clearance)
        else:
            pos, quat = scene.palm_down_mount(knuckle, top + obj.top + cfg.palm_clearance)
        attach_hand(spec, "rh/", pos, quat)
        for pad in PAD_NAMES:  # a contact with the slider (subtree) inside pad i's volume?
            spec.add_sensor(name=f"slider_contact_{pad}", type=mujoco.mjtSensor.mjSENS_CONTACT,
                            objtype=mujoco.mjtObj.mjOBJ_SITE, objname=f"rh/robot0:touch_{pad}",
                            reftype=mujoco.mjtObj.mjOBJ_XBODY, refname="slider", intprm=[1, 1, 1])
        ref = np.array([0.0, 0.0, top])
        scene.add_camera(spec, "ego", np.array([0.3, -0.25, 0.3]) + ref, np.array([0.0, 0.0, 0.06]) + ref)
        scene.add_camera(spec, "third", np.array([0.35, 0.3, 0.35]) + ref, np.array([0.0, -0.05, 0.05]) + ref)
        return spec

    def placement_shift(self, obj) -> np.ndarray:
        """Where `obj` stands relative to its own build position (x, y, z; m): with placement "task", its
        tabulated offset from the task's reference (the mechanism's top at `top_height`; a user lever at offset
        0); with placement "object", zero (the hand moves instead)."""
        cfg = self.config
        if check_placement(cfg.placement) == "object":
            return np.zeros(3)
        named = not isinstance(obj, UserMechanism)
        dx, dz = (self._offsets(axis)[obj.name] if named else 0.0 for axis in (0, 1))
        return np.array([dx, 0.0, cfg.top_height + dz - obj.top])

    def _offsets(self, axis: int) -> dict[str, float]:
        cfg = self.config
        seen, unseen = ([m.name for m in mechanisms(s)] for s in ("seen", "unseen"))
        return part_offsets(seen, unseen, cfg.offset_half_span[axis], cfg.offset_unseen_beyond[axis], 301 + axis)

    def setup(self, env: VTDexEnv) -> None:
        m = env.model
        joint = m.joint("slide")
        self.slide_q, self.slide_d = int(joint.qposadr[0]), int(joint.dofadr[0])
        self.contact_adr = env.on_device(np.array([m.sensor_adr[m.sensor(f"slider_contact_{p}").id]
                                                   for p in PAD_NAMES]))
        self.handle_site = m.site("handle").id
        self.palm_body = m.body(hand_names(env.task.tactile_hand)["palm"]).id
        self.mount_home = mount_homes(env)
        # h: the handle point at reset (s = 0), fixed in the world for each object
        h = []
        for model in env.object_models:
            data = mujoco.MjData(model)
            mujoco.mj_kinematics(model, data)
            h.append(data.site_xpos[model.site("handle").id].copy())
        self.handle_home = env.on_device(np.array(h)[env.object_index])
        self._palm_offset = env.on_device(np.asarray(self.config.palm_point, dtype=float))

    # -- state access -------------------------------------------------------------------------------
    def slider_position(self, env: VTDexEnv) -> np.ndarray:
        return env.sim.qpos[:, self.slide_q]

    def slider_velocity(self, env: VTDexEnv) -> np.ndarray:
        return env.sim.qvel[:, self.slide_d]

    def pads_on_slider(self, env: VTDexEnv) -> np.ndarray:
        """(N, 20) bool: pad i has a contact with the slider (either geom order)."""
        return env.sim["sensordata"][:, self.contact_adr] > 0

    def handle_position(self, env: VTDexEnv) -> np.ndarray:
        """Where the handle is now (world)."""
        return env.sim["site_xpos"][:, self.handle_site]

    def palm_point(self, env: VTDexEnv) -> np.ndarray:
        pos = env.sim["xpos"][:, self.palm_body]
        quat = env.sim["xquat"][:, self.palm_body]
        offset = namespace(pos).broadcast_to(self._palm_offset, pos.shape)  # config.palm_point, set up once
        return pos + quat_rotate(quat, offset)

    def distances(self, env: VTDexEnv) -> tuple[np.ndarray, np.ndarray]:
        """(d_f, d_p) to the reset handle point h."""
        d = self.handle_home - self.palm_point(env)
        return fingertip_distance(env.tip_positions(), self.handle_home), namespace(d).linalg.vector_norm(d, axis=1)

    # -- reset --------------------------------------------------------------------------------------
    def reset(self, env: VTDexEnv, ids: np.ndarray) -> None:
        cfg = self.config
        env.hand_state_reset(ids, cfg.hand_q_interval, cfg.hand_v_interval)
        place_hands(env, ids, self.mount_home)
        env.hand_root_noise(ids, cfg.hand_root_noise)
        env.sim.qpos[ids, self.slide_q] = 0.0
        env.sim.qvel[ids, self.slide_d] = 0.0

    # -- reward, success, termination -----------------------------------------------------------------
    def reward_terms(self, env: VTDexEnv) -> dict[str, np.ndarray]:
        cfg = self.config
        d_f, d_p = self.distances(env)
        return {
            "up": up_term(self.slider_position(env), self.slider_velocity(env), d_f, cfg.far_distance,
                          cfg.up_velocity_weight),
            "fingers": proximity_term(d_f, cfg.distance_scale),
            "palm": proximity_term(d_p, cfg.distance_scale),
        }

    def success(self, env: VTDexEnv) -> np.ndarray:
        return self.slider_position(env) > self.config.success_position

    def terminated(self, env: VTDexEnv) -> np.ndarray:
        d_f, _ = self.distances(env)
        return (self.slider_position(env) > self.config.reset_position) | (d_f >= self.config.far_distance)

    def progress(self, env: VTDexEnv) -> np.ndarray:
        s = self.slider_position(env)
        return namespace(s).asarray(s, copy=True)

    def privileged(self, env: VTDexEnv) -> np.ndarray:
        """s, ds/dt, touching, handle in the palm frame (3), h - palm point (3), tips - handle (15)
        (numpy float64, or tensors in the state's dtype)."""
        s, ds = self.slider_position(env), self.slider_velocity(env)
        handle = self.handle_position(env)
        palm_pos = env.sim["xpos"][:, self.palm_body]
        palm_quat = env.sim["xquat"][:, self.palm_body]
        tips = env.tip_positions()
        xp = namespace(s)
        touching = xp.any(self.pads_on_slider(env), axis=1, keepdims=True)
        return xp.concat([
            s[:, None], ds[:, None],
            xp.astype(touching, s.dtype if xp is not np else np.float64),
            quat_rotate_inverse(palm_quat, handle - palm_pos),
            self.handle_home - self.palm_point(env),
            xp.reshape(tips - handle[:, None, :], (env.num_envs, -1)),
        ], axis=1)


def fingertip_distance(tips: np.ndarray, h: np.ndarray) -> np.ndarray:
    """d_f = sum over the five tips of |h - tip|; tips (N, 5, 3), h (N, 3) (numpy arrays or torch tensors)."""
    xp = namespace(tips, h)
    return xp.sum(xp.linalg.vector_norm(h[:, None, :] - tips, axis=2), axis=1)


def up_term(s: np.ndarray, ds: np.ndarray, d_f: np.ndarray, far: float = 1.5,
            velocity_weight: float = 2.0) -> np.ndarray:
    """s + 2 ds/dt while the fingers are near (d_f < far), else 0."""
    return namespace(s, ds, d_f).where(d_f < far, s + velocity_weight * ds, 0.0)


def proximity_term(d: np.ndarray, scale: float = 10.0) -> np.ndarray:
    return namespace(d).exp(-scale * d)


__all__ = ["LeverConfig", "LeverTask", "Mechanism", "UserMechanism", "mechanisms", "fingertip_distance", "up_term",
           "proximity_term"]
