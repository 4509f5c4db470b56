"""Table Reorientation: turn a free object on the table by 180 degrees about the vertical axis
with a palm-down Shadow Hand.

Scene. A fixed table (top at z = 0.6, friction 0.8), the object free on it at the origin, and
the hand hanging palm-down above it (fingers along +x, thumb toward +y), its palm 2 cm above the
object's top and its index/middle knuckles 1.5 cm behind the object's centre, so the object
sits under the knuckles where the fingers can curl around it. The hand height depends on the
object, so `reset` moves each simulation's mocap mount to its object's height.

Reward (facts 2.4), per step, each term logged on its own:
    distance    -10 * d_xy                          (object xy to goal xy)
    rotation     1 / (|rot| + 0.1)                  rot = 2 asin(min(1, |(q_obj * q_goal^-1)_xyz|))
    action      -0.0002 * sum(a^2)
    spin         clamp(omega_z, -10, 10)            world-frame angular velocity about +z
    tip_height   0.25 * exp(-10 * sum_tips |z_obj - z_tip|)
    success      250 on the success step
Goal: the start orientation turned by pi about world z (start yaw ~ U[-pi, pi]); goal position
is the start position (z is ignored). Success |rot| <= 0.1 rad ends the episode (terminated);
so do d_xy >= 0.05 (slid away) and a tilt of the object's z axis beyond 45 degrees; 600 steps
is a truncation.

Objects. `ShapeObject` is a family of everyday objects built from MuJoCo primitives with
real-world sizes and masses: cans, boxes, a cube, a ball, fruit (ellipsoids), cups, wooden blocks
and toys. Every object has exactly `NUM_SLOTS` collision geoms ("object_g0".."object_g3"; unused
slots are 1 mm massless spheres that neither collide nor show) plus one visual orientation mark
("object_mark", a dark spot on the top surface, so a camera can see the yaw of round objects),
so all of them compile to the same model layout and one `mujoco.batch.Batch` can run a
different object in every simulation. (Two details keep the layout equal: unused slots collide
on a contype/conaffinity bit (2) that nothing else uses, because MuJoCo's bounding-volume tree
counts only collidable geoms; and the mark carries 1 % of the mass off-centre, so that no
object is a "simple" body with a diagonal mass matrix.) Parts are authored with z measured from the table and
re-centred so the body origin is the centre of the object's bounding box. The in-hand task
reuses this family at palm size (`scaled`). A path to an .obj / .stl / .xml file in
`EnvConfig.objects` makes that file the object instead (`sim/user_objects.py`; its mass comes
from the loader, the hand height from its bounding box).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache

import mujoco
import numpy as np

from ..sim import scene
from ..sim.hand import attach_hand
from ..sim.user_objects import UserObject, load_user_object
from ..sim.quat import quat_conj, quat_mul  # noqa: F401  (re-exported)
from .base import EnvConfig, Task, VTDexEnv

NUM_SLOTS = 4
OBJECT_FRICTION = 0.8
MARK_RGBA = (0.1, 0.1, 0.12, 1.0)
MARK_MASS_FRACTION = 0.01
"""The mark carries 1 % of the mass. Being off-centre it keeps every object's centre of mass off the
body origin, so MuJoCo never treats one as a "simple" body (which would change the model layout)."""
_GEOM_TYPES = {
    "box": mujoco.mjtGeom.mjGEOM_BOX,
    "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
    "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
    "ellipsoid": mujoco.mjtGeom.mjGEOM_ELLIPSOID,
    "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
}


# -- the object family -------------------------------------------------------------------------------
@dataclass(frozen=True)
class Part:
    """One primitive of an object, in MuJoCo's size convention (metres)."""

    kind: str  # box (hx, hy, hz) | cylinder (r, hh) | sphere (r,) | ellipsoid (rx, ry, rz) | capsule (r, hh)
    size: tuple[float, ...]
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    euler: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Rotation of the part (radians, xyz order); cylinders and capsules lie along their local z."""
    rgba: tuple[float, float, float, float] | None = None

    def quat(self) -> np.ndarray:
        q = np.zeros(4)
        mujoco.mju_euler2Quat(q, np.asarray(self.euler, dtype=float), "xyz")
        return q

    def volume(self) -> float:
        s = self.size
        return {
            "box": lambda: 8 * s[0] * s[1] * s[2],
            "cylinder": lambda: math.pi * s[0] ** 2 * 2 * s[1],
            "sphere": lambda: 4 / 3 * math.pi * s[0] ** 3,
            "ellipsoid": lambda: 4 / 3 * math.pi * s[0] * s[1] * s[2],
            "capsule": lambda: math.pi * s[0] ** 2 * 2 * s[1] + 4 / 3 * math.pi * s[0] ** 3,
        }[self.kind]()

    def aabb(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounding box (lo, hi) of the placed part (exact for boxes, spheres and ellipsoids)."""
        s = self.size
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, self.quat())
        rot = mat.reshape(3, 3)
        if self.kind == "ellipsoid":
            half = np.sqrt((rot ** 2) @ (np.asarray(s[:3]) ** 2))
        else:
            if self.kind == "box":
                local = s[:3]
            elif self.kind == "sphere":
                local = (s[0],) * 3
            elif self.kind == "cylinder":
                local = (s[0], s[0], s[1])
            else:  # capsule
                local = (s[0], s[0], s[1] + s[0])
            half = np.abs(rot) @ np.asarray(local, dtype=float)
        pos = np.asarray(self.pos, dtype=float)
        return pos - half, pos + half

    def mj_size(self) -> list[float]:
        return list(self.size) + [0.0] * (3 - len(self.size))


@dataclass(frozen=True)
class ShapeObject:
    """A rigid everyday object made of 1..NUM_SLOTS primitives; mass in kg, lengths in metres.

    `parts` are given with z measured from the supporting surface; `parts_centered` shifts them so
    that the body origin is the centre of the bounding box.
    """

    name: str
    category: str
    parts: tuple[Part, ...]
    mass: float
    rgba: tuple[float, float, float, float] = (0.8, 0.8, 0.0, 1.0)

    def validate(self) -> "ShapeObject":
        if not 1 <= len(self.parts) <= NUM_SLOTS:
            raise ValueError(f"object {self.name!r}: needs 1..{NUM_SLOTS} parts, has {len(self.parts)}")
        for p in self.parts:
            if p.kind not in _GEOM_TYPES:
                raise ValueError(f"object {self.name!r}: unknown part kind {p.kind!r}")
            if not all(0.0005 < x < 0.3 for x in p.size):
                raise ValueError(f"object {self.name!r}: part size {p.size} outside (0.5 mm, 0.3 m)")
        if not 0.001 <= self.mass <= 5.0:
            raise ValueError(f"object {self.name!r}: mass {self.mass} kg outside [0.001, 5]")
        lo, hi = self.raw_bounds()
        if lo[2] < -1e-9:
            raise ValueError(f"object {self.name!r}: a part reaches below the supporting surface (z = {lo[2]:.4f})")
        return self

    def raw_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        boxes = [p.aabb() for p in self.parts]
        return np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)

    @property
    def center_offset(self) -> np.ndarray:
        lo, hi = self.raw_bounds()
        return 0.5 * (lo + hi)

    @property
    def half_extents(self) -> np.ndarray:
        lo, hi = self.raw_bounds()
        return 0.5 * (hi - lo)

    @property
    def bounds(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        h = self.half_extents
        return tuple(-h), tuple(h)

    def parts_centered(self) -> tuple[Part, ...]:
        c = self.center_offset
        return tuple(replace(p, pos=tuple(np.asarray(p.pos) - c)) for p in self.parts)

    def part_masses(self) -> np.ndarray:
        """Mass of each part (by volume), after the orientation mark's share (`MARK_MASS_FRACTION`)."""
        vol = np.array([p.volume() for p in self.parts])
        return (1.0 - MARK_MASS_FRACTION) * self.mass * vol / vol.sum()

    def scaled(self, factor: float, mass: float | None = None) -> "ShapeObject":
        """The same object `factor` times the size (mass given, or kept)."""
        parts = tuple(replace(p, size=tuple(s * factor for s in p.size), pos=tuple(x * factor for x in p.pos))
                      for p in self.parts)
        return replace(self, parts=parts, mass=self.mass if mass is None else mass)


def _obj(name, category, mass, rgba, *parts) -> ShapeObject:
    return ShapeObject(name, category, tuple(parts), mass, rgba).validate()


_X = (0.0, math.pi / 2, 0.0)  # lay a cylinder / capsule along x
_Y = (math.pi / 2, 0.0, 0.0)  # ... along y

SEEN_OBJECTS: tuple[ShapeObject, ...] = (
    _obj("soup_can", "can", 0.35, (0.75, 0.12, 0.1, 1),
         Part("cylinder", (0.0335, 0.051), (0, 0, 0.051))),
    _obj("tuna_can", "can", 0.17, (0.55, 0.6, 0.7, 1),
         Part("cylinder", (0.0425, 0.0195), (0, 0, 0.0195))),
    _obj("tea_box", "box", 0.10, (0.2, 0.5, 0.3, 1),
         Part("box", (0.06, 0.035, 0.032), (0, 0, 0.032))),
    _obj("rubiks_cube", "block", 0.09, (0.9, 0.5, 0.1, 1),
         Part("box", (0.0285, 0.0285, 0.0285), (0, 0, 0.0285))),
    _obj("apple", "fruit", 0.20, (0.8, 0.15, 0.1, 1),
         Part("ellipsoid", (0.038, 0.038, 0.034), (0, 0, 0.034)),
         Part("cylinder", (0.003, 0.008), (0.003, 0, 0.072), (0.2, 0.0, 0.0), (0.35, 0.25, 0.1, 1))),
    _obj("tennis_ball", "ball", 0.058, (0.8, 0.9, 0.2, 1),
         Part("sphere", (0.0335,), (0, 0, 0.0335))),
    _obj("mug", "cup", 0.33, (0.9, 0.9, 0.85, 1),
         Part("cylinder", (0.04, 0.048), (0, 0, 0.048)),
         Part("box", (0.012, 0.005, 0.028), (0.05, 0, 0.05))),
    _obj("wood_block_l", "blocks", 0.07, (0.85, 0.65, 0.4, 1),
         Part("box", (0.045, 0.015, 0.015), (0, 0, 0.015)),
         Part("box", (0.015, 0.015, 0.025), (0.03, 0, 0.055), rgba=(0.3, 0.5, 0.8, 1))),
    _obj("toy_airplane", "toy", 0.05, (0.9, 0.9, 0.9, 1),
         Part("capsule", (0.011, 0.05), (0, 0, 0.011), _X),
         Part("box", (0.018, 0.065, 0.003), (0.005, 0, 0.012), rgba=(0.2, 0.4, 0.8, 1)),
         Part("box", (0.01, 0.025, 0.0025), (-0.048, 0, 0.014), rgba=(0.2, 0.4, 0.8, 1)),
         Part("box", (0.01, 0.002, 0.013), (-0.05, 0, 0.03), rgba=(0.8, 0.2, 0.2, 1))),
    _obj("rubber_duck", "toy", 0.05, (0.95, 0.8, 0.1, 1),
         Part("ellipsoid", (0.04, 0.03, 0.025), (0, 0, 0.025)),
         Part("sphere", (0.018,), (0.02, 0, 0.058)),
         Part("box", (0.01, 0.008, 0.003), (0.042, 0, 0.055), rgba=(0.95, 0.45, 0.1, 1))),
)

UNSEEN_OBJECTS: tuple[ShapeObject, ...] = (
    _obj("lemon", "fruit", 0.10, (0.95, 0.85, 0.2, 1),
         Part("ellipsoid", (0.035, 0.026, 0.026), (0, 0, 0.026))),
    _obj("potted_meat_can", "can", 0.37, (0.2, 0.3, 0.7, 1),
         Part("box", (0.05, 0.028, 0.041), (0, 0, 0.041))),
    _obj("yogurt_cup", "cup", 0.15, (0.95, 0.95, 0.95, 1),
         Part("cylinder", (0.028, 0.02), (0, 0, 0.02)),
         Part("cylinder", (0.034, 0.022), (0, 0, 0.062), rgba=(0.9, 0.4, 0.6, 1))),
    _obj("toy_car", "toy", 0.08, (0.8, 0.1, 0.1, 1),
         Part("box", (0.045, 0.022, 0.012), (0, 0, 0.022)),
         Part("box", (0.022, 0.018, 0.01), (-0.005, 0, 0.044), rgba=(0.6, 0.8, 0.95, 1)),
         Part("cylinder", (0.01, 0.024), (0.03, 0, 0.01), _Y, (0.1, 0.1, 0.1, 1)),
         Part("cylinder", (0.01, 0.024), (-0.03, 0, 0.01), _Y, (0.1, 0.1, 0.1, 1))),
    _obj("orange", "fruit", 0.18, (0.95, 0.55, 0.1, 1),
         Part("ellipsoid", (0.037, 0.037, 0.035), (0, 0, 0.035))),
)


def shape_objects(split: str) -> tuple[ShapeObject, ...]:
    """The named object set of a split: "seen" or "unseen"."""
    if split == "seen":
        return SEEN_OBJECTS
    if split == "unseen":
        return UNSEEN_OBJECTS
    raise ValueError(f"unknown split {split!r}; use 'seen' or 'unseen'")


@lru_cache(maxsize=None)
def _top_height(obj: ShapeObject, x: float, y: float) -> float:
    """Height (body frame) of the object's top surface above (x, y), by a ray cast in a tiny model."""
    spec = mujoco.MjSpec()
    body = spec.worldbody.add_body(name="o")
    for k, p in enumerate(obj.parts_centered()):
        body.add_geom(type=_GEOM_TYPES[p.kind], size=p.mj_size(), pos=list(p.pos), quat=list(p.quat()))
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    top = float(obj.half_extents[2]) + 0.05
    dist = mujoco.mj_ray(model, data, np.array([x, y, top]), np.array([0.0, 0.0, -1.0]), None, 1, -1,
                         np.zeros(1, dtype=np.int32))
    return top - dist if dist >= 0 else float(obj.half_extents[2])


def mark_position(obj: ShapeObject) -> np.ndarray:
    """Where the orientation mark sits: on the top surface, towards the object's +x side."""
    h = obj.half_extents
    x = 0.45 * min(h[0], h[1])
    return np.array([x, 0.0, _top_height(obj, x, 0.0)])


def add_object_body(spec: mujoco.MjSpec, obj, pos, friction: float = OBJECT_FRICTION) -> mujoco.MjsBody:
    """The free body "object" (joint "object_joint") with `obj`'s geoms: a family object's slots or a user mesh."""
    body = spec.worldbody.add_body(name="object", pos=list(pos))
    body.add_freejoint(name="object_joint")
    fr = [friction, 0.005, 0.0001]
    if isinstance(obj, UserObject):
        obj.add_geoms(body, "object_", friction=fr, contype=1, conaffinity=1, condim=3)
        return body
    parts = obj.parts_centered()
    masses = obj.part_masses()
    for k in range(NUM_SLOTS):
        if k < len(parts):
            p = parts[k]
            body.add_geom(name=f"object_g{k}", type=_GEOM_TYPES[p.kind], size=p.mj_size(), pos=list(p.pos),
                          quat=list(p.quat()), mass=float(masses[k]), rgba=list(p.rgba or obj.rgba),
                          friction=fr, contype=1, conaffinity=1, condim=3)
        else:  # an unused slot: same layout, no physics, not drawn
            body.add_geom(name=f"object_g{k}", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.001, 0, 0],
                          mass=0.0, rgba=[0, 0, 0, 0], contype=2, conaffinity=2, group=3)
    mark = mark_position(obj)
    body.add_geom(name="object_mark", type=mujoco.mjtGeom.mjGEOM_ELLIPSOID, size=[0.006, 0.006, 0.0015],
                  pos=list(mark), mass=MARK_MASS_FRACTION * obj.mass, rgba=list(MARK_RGBA), contype=0,
                  conaffinity=0)
    return body


# -- quaternion helpers (MuJoCo order w, x, y, z; arrays (..., 4)) ----------------------------------------


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4)."""
    q = np.asarray(q, dtype=float)
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def yaw_quat(yaw: np.ndarray) -> np.ndarray:
    yaw = np.asarray(yaw, dtype=float)
    return np.stack([np.cos(yaw / 2), np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2)], axis=-1)


def rotation_distance(q_obj: np.ndarray, q_goal: np.ndarray) -> np.ndarray:
    """The benchmark's rotation error 2 asin(min(1, |(q_obj * q_goal^-1)_xyz|)) in [0, pi]."""
    diff = quat_mul(q_obj, quat_conj(q_goal))
    return 2.0 * np.arcsin(np.minimum(1.0, np.linalg.norm(diff[..., 1:], axis=-1)))


def tilt_cos(q: np.ndarray) -> np.ndarray:
    """cos of the angle between the body's z axis and world z (= R[2, 2])."""
    q = np.asarray(q, dtype=float)
    return 1.0 - 2.0 * (q[..., 1] ** 2 + q[..., 2] ** 2)


def world_angular_velocity(q: np.ndarray, qvel_rot: np.ndarray) -> np.ndarray:
    """A free joint's angular velocity is in the body frame; this rotates it into the world frame."""
    return quat_rotate(q, qvel_rot)


# -- reward terms ----------------------------------------------------------------------------------------------
def distance_term(d_xy: np.ndarray) -> np.ndarray:
    return -np.asarray(d_xy, dtype=float)


def rotation_term(rot: np.ndarray, eps: float = 0.1) -> np.ndarray:
    return 1.0 / (np.abs(rot) + eps)


def action_term(actions: np.ndarray) -> np.ndarray:
    return -np.sum(np.asarray(actions, dtype=np.float64) ** 2, axis=1)


def spin_term(omega_z: np.ndarray, clip: float = 10.0) -> np.ndarray:
    return np.clip(omega_z, -clip, clip)


def tip_height_term(tip_z: np.ndarray, object_z: np.ndarray) -> np.ndarray:
    return np.exp(-10.0 * np.sum(np.abs(np.asarray(object_z)[:, None] - tip_z), axis=1))


# -- the task --------------------------------------------------------------------------------------------------
@dataclass
class TableReorientConfig:
    episode_length: int = 600
    distance_weight: float = 10.0
    rotation_weight: float = 1.0
    rotation_eps: float = 0.1
    action_weight: float = 0.0002
    spin_weight: float = 1.0
    spin_clip: float = 10.0
    tip_weight: float = 0.25
    success_bonus: float = 250.0
    success_tolerance: float = 0.1
    """rad: |rot| at or below this is success."""
    goal_yaw: float = math.pi
    fall_distance: float = 0.05
    """m: d_xy at or above this ends the episode (slid away)."""
    max_tilt_deg: float = 45.0
    xy_noise: float = 0.015
    friction: float = OBJECT_FRICTION
    density: float | None = 1000.0
    """kg/m^3 of the built-in objects (the original's default density); None keeps their real-world masses,
    which are 2-5x lighter and let a flicking hand slide or tip them in most random episodes (deviations)."""
    palm_clearance: float = 0.02
    """Palm surface above the object's top at the zero pose (m)."""
    knuckle_offset: float = 0.015
    """How far the index/middle knuckles sit behind the object's centre, towards the wrist (m)."""
    hand_q_interval: float = 0.2
    hand_v_interval: float = 0.0
    drop_gap: float = 0.001
    """The object starts this far above the table."""
    ego_eye: tuple[float, float, float] = (0.3, 0.25, 0.25)
    ego_lookat: tuple[float, float, float] = (0.0, 0.0, 0.04)
    third_eye: tuple[float, float, float] = (0.1, -0.38, 0.22)
    third_lookat: tuple[float, float, float] = (0.0, 0.0, 0.04)
    """Cameras, relative to the table top's centre (0, 0, 0.6)."""


# Palm-frame facts from the hand model (mount frame, metres): the palm's collision box spans
# x in [-0.043, 0.043], z in [0.279, 0.377]; its palmar face is at y = -0.0011 (the pads stand
# 3 mm proud of it). The knuckle line (index/middle) is at z = 0.387.
PALM_FACE_Y = -0.0011
PALM_CENTER = np.array([0.0, PALM_FACE_Y, 0.33])
KNUCKLE_MID = np.array([0.022, PALM_FACE_Y, 0.387])
PALM_DOWN_ROT = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # fingers +x, thumb +y, palm -z


def _mount(rot: np.ndarray, local_point: np.ndarray, world_point) -> tuple[np.ndarray, np.ndarray]:
    """Mount pose that puts the hand-frame point `local_point` at `world_point` with orientation `rot`."""
    pos = np.asarray(world_point, dtype=float) - rot @ local_point
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rot.flatten())
    return pos, quat


class FreeObjectState:
    """State accessors of a task whose object sits on a free joint (``obj_q`` / ``obj_d`` addresses, ``goal_pos``)."""

    def object_pos(self, env: VTDexEnv) -> np.ndarray:
        return env.sim.qpos[:, self.obj_q:self.obj_q + 3]

    def object_quat(self, env: VTDexEnv) -> np.ndarray:
        return env.sim.qpos[:, self.obj_q + 3:self.obj_q + 7]

    def object_linvel(self, env: VTDexEnv) -> np.ndarray:
        return env.sim.qvel[:, self.obj_d:self.obj_d + 3]

    def object_angvel(self, env: VTDexEnv) -> np.ndarray:
        """World-frame angular velocity (N, 3)."""
        return world_angular_velocity(self.object_quat(env), env.sim.qvel[:, self.obj_d + 3:self.obj_d + 6])

    def xy_distance(self, env: VTDexEnv) -> np.ndarray:
        return np.linalg.norm(self.object_pos(env)[:, :2] - self.goal_pos[:, :2], axis=1)


class TableReorientTask(FreeObjectState, Task):
    name = "table_reorient"
    gym_id = "VTDex-TableReorient-v0"
    title = "Table Reorientation"
    episode_length = 600
    progress_label = "rotation progress pi - |rot| (rad)"

    @classmethod
    def default_config(cls) -> TableReorientConfig:
        return TableReorientConfig()

    def __init__(self, config=None):
        super().__init__(config)
        self.episode_length = self.config.episode_length

    def objects(self, split: str) -> tuple[ShapeObject, ...]:
        objs = shape_objects(split)
        d = self.config.density
        if d is None:
            return objs
        return tuple(o.scaled(1.0, mass=float(np.clip(d * sum(p.volume() for p in o.parts), 0.01, 5.0)))
                     for o in objs)

    def user_object(self, path: str) -> UserObject:
        return load_user_object(path)

    # -- scene ------------------------------------------------------------------------------------
    def mount_pose(self, obj) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.config
        top = scene.TABLE_HEIGHT + 2.0 * float(obj.half_extents[2])
        return _mount(PALM_DOWN_ROT, KNUCKLE_MID, (-cfg.knuckle_offset, 0.0, top + cfg.palm_clearance))

    def object_start(self, obj) -> np.ndarray:
        return np.array([0.0, 0.0, scene.TABLE_HEIGHT + float(obj.half_extents[2]) + self.config.drop_gap])

    def build_spec(self, obj, env_config: EnvConfig) -> mujoco.MjSpec:
        cfg = self.config
        spec = scene.new_scene(env_config.timestep)
        scene.add_table(spec, friction=cfg.friction)
        add_object_body(spec, obj, self.object_start(obj), cfg.friction)
        # the goal pose lives in a geom-less mocap body: part of the simulation state (saved, restored)
        spec.worldbody.add_body(name="goal", pos=list(self.object_start(obj)), mocap=True)
        pos, quat = self.mount_pose(obj)
        attach_hand(spec, "rh/", pos, quat)
        top = scene.TABLE_HEIGHT
        # facts: eye (0.3, 0.3, 0.4), lookat (0, 0, 0.05) above the table top. Our fingers point along +x
        # (the original's along -y), so the same offset looks at the hand from the fingertip / thumb side;
        # it is lowered a little so that the object under the fingers stays visible.
        scene.add_camera(spec, "ego", np.array(cfg.ego_eye) + [0, 0, top], np.array(cfg.ego_lookat) + [0, 0, top])
        scene.add_camera(spec, "third", np.array(cfg.third_eye) + [0, 0, top], np.array(cfg.third_lookat) + [0, 0, top])
        return spec

    def setup(self, env: VTDexEnv) -> None:
        m = env.model
        joint = m.joint("object_joint")
        self.obj_q = int(m.jnt_qposadr[joint.id])
        self.obj_d = int(m.jnt_dofadr[joint.id])
        self.goal_mocap = int(m.body_mocapid[m.body("goal").id])
        self._sim = env.sim
        n = env.num_envs
        self.start_pos = np.array([self.object_start(env.objects[k]) for k in env.object_index])
        self.mount_pos = np.array([self.mount_pose(env.objects[k])[0] for k in env.object_index])
        self.start_quat = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))

    @property
    def goal_pos(self) -> np.ndarray:
        """(N, 3) goal position: a view of the "goal" mocap body, so it is saved with the simulation state."""
        return self._sim.mocap_pos[:, self.goal_mocap]

    @property
    def goal_quat(self) -> np.ndarray:
        """(N, 4) goal orientation (w, x, y, z): a view of the "goal" mocap body's quaternion."""
        return self._sim.mocap_quat[:, self.goal_mocap]

    # -- state access -------------------------------------------------------------------------------
    def rotation_error(self, env: VTDexEnv) -> np.ndarray:
        return rotation_distance(self.object_quat(env), self.goal_quat)

    # -- reset --------------------------------------------------------------------------------------
    def reset(self, env: VTDexEnv, ids: np.ndarray) -> None:
        cfg = self.config
        ids = np.asarray(ids)
        n = len(ids)
        env.hand_state_reset(ids, cfg.hand_q_interval, cfg.hand_v_interval)
        env.sim.mocap_pos[ids, env.mocap_ids["rh/"]] = self.mount_pos[ids]
        noise = env.cfg.reset_noise
        xy = cfg.xy_noise * env.rng.uniform(-1.0, 1.0, size=(n, 2)) if noise else np.zeros((n, 2))
        yaw = env.rng.uniform(-math.pi, math.pi, size=n) if noise else np.zeros(n)
        pos = self.start_pos[ids].copy()
        pos[:, :2] += xy
        quat = yaw_quat(yaw)
        env.sim.qpos[ids, self.obj_q:self.obj_q + 3] = pos
        env.sim.qpos[ids, self.obj_q + 3:self.obj_q + 7] = quat
        env.sim.qvel[ids, self.obj_d:self.obj_d + 6] = 0.0
        self.start_quat[ids] = quat
        self.goal_pos[ids] = pos
        self.goal_quat[ids] = quat_mul(yaw_quat(np.full(n, cfg.goal_yaw)), quat)

    # -- reward, success, termination -----------------------------------------------------------------
    def reward_terms(self, env: VTDexEnv) -> dict[str, np.ndarray]:
        cfg = self.config
        return {
            "distance": cfg.distance_weight * distance_term(self.xy_distance(env)),
            "rotation": cfg.rotation_weight * rotation_term(self.rotation_error(env), cfg.rotation_eps),
            "action": cfg.action_weight * action_term(env.last_actions),
            "spin": cfg.spin_weight * spin_term(self.object_angvel(env)[:, 2], cfg.spin_clip),
            "tip_height": cfg.tip_weight * tip_height_term(env.tip_positions()[:, :, 2], self.object_pos(env)[:, 2]),
            "success": cfg.success_bonus * env.success_buf.astype(np.float64),
        }

    def success(self, env: VTDexEnv) -> np.ndarray:
        return self.rotation_error(env) <= self.config.success_tolerance

    def slid_away(self, env: VTDexEnv) -> np.ndarray:
        return self.xy_distance(env) >= self.config.fall_distance

    def tilted(self, env: VTDexEnv) -> np.ndarray:
        return tilt_cos(self.object_quat(env)) <= math.cos(math.radians(self.config.max_tilt_deg))

    def terminated(self, env: VTDexEnv) -> np.ndarray:
        return env.success_buf | self.success(env) | self.slid_away(env) | self.tilted(env)

    def progress(self, env: VTDexEnv) -> np.ndarray:
        return math.pi - self.rotation_error(env)

    def privileged(self, env: VTDexEnv) -> np.ndarray:
        """Object pos - goal pos (3), object quat (4), linear velocity (3), 0.2 x angular velocity (3),
        goal quat (4), rotation error (1): 18 values."""
        return np.concatenate([
            self.object_pos(env) - self.goal_pos, self.object_quat(env), self.object_linvel(env),
            0.2 * self.object_angvel(env), self.goal_quat, self.rotation_error(env)[:, None],
        ], axis=1)


for _o in SEEN_OBJECTS + UNSEEN_OBJECTS:
    assert not any(_o.name == other.name for other in SEEN_OBJECTS + UNSEEN_OBJECTS if other is not _o), _o.name

__all__ = [
    "Part", "ShapeObject", "SEEN_OBJECTS", "UNSEEN_OBJECTS", "shape_objects", "add_object_body", "NUM_SLOTS",
    "TableReorientConfig", "TableReorientTask", "distance_term", "rotation_term", "action_term", "spin_term",
    "tip_height_term", "rotation_distance", "tilt_cos", "quat_mul", "quat_conj", "quat_rotate", "yaw_quat",
    "world_angular_velocity",
]
