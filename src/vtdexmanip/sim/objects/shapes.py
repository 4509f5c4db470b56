"""Everyday objects of the table and in-hand reorientation tasks, built from MuJoCo primitives.

`ShapeObject` is a family of objects with real-world sizes and masses: cans, boxes, a cube, a ball,
fruit (ellipsoids), cups, wooden blocks and toys. Every object has exactly `NUM_SLOTS` collision geoms
("object_g0".."object_g3"; unused slots are hidden, `sim.scene.hide_geom`) plus one visual orientation
mark ("object_mark", a dark spot on the top surface, so a camera can see the yaw of round objects), so
all of them compile to the same model layout. Parts are authored with z measured from the table and
re-centred so the body origin is the centre of the object's bounding box; the in-hand task uses the
family at palm size (`ShapeObject.scaled`).

Two details keep the layout equal: unused slots collide on a contype/conaffinity bit (2) that nothing
else uses, because MuJoCo's bounding-volume tree counts only collidable geoms; and the mark carries 1 %
of the mass off-centre, so that no object is a "simple" body with a diagonal mass matrix.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache

import mujoco
import numpy as np

from ..scene import add_hidden_sphere
from ..user_objects import UserObject
from . import split_of

NUM_SLOTS = 4
HIDDEN_BIT = 2
"""Collision bit of the unused slots (nothing else in the reorientation scenes uses it)."""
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
    return split_of(SEEN_OBJECTS, UNSEEN_OBJECTS, split)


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
            add_hidden_sphere(body, f"object_g{k}", contype=HIDDEN_BIT)
    mark = mark_position(obj)
    body.add_geom(name="object_mark", type=mujoco.mjtGeom.mjGEOM_ELLIPSOID, size=[0.006, 0.006, 0.0015],
                  pos=list(mark), mass=MARK_MASS_FRACTION * obj.mass, rgba=list(MARK_RGBA), contype=0,
                  conaffinity=0)
    return body


for _o in SEEN_OBJECTS + UNSEEN_OBJECTS:
    assert not any(_o.name == other.name for other in SEEN_OBJECTS + UNSEEN_OBJECTS if other is not _o), _o.name
