"""Small free objects of the hand-over task (seen / unseen), built from MuJoCo primitives with realistic
sizes and masses: seen apple, rubiks_cube, wood_block, meat_can, lemon (the original's five YCB objects);
unseen tennis_ball, tuna_can, rubber_duck. Every object has `NUM_SLOTS` geoms (unused ones hidden) and its
body frame is its inertial frame (`principal_frame`), so all objects compile to one MjData layout."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import mujoco
import numpy as np

from . import split_of

NUM_SLOTS = 4
"""Geom slots of every object (and of the goal marker); unused slots are hidden."""


# -- objects ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Part:
    """One MuJoCo primitive of an object, in the object's body frame (metres)."""

    type: str  # sphere, box, cylinder, capsule, ellipsoid
    size: tuple[float, ...]  # MuJoCo size: sphere (r,), box / ellipsoid half sizes, cylinder / capsule (r, half-length)
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    euler: tuple[float, float, float] = (0.0, 0.0, 0.0)  # radians, xyz
    rgba: tuple[float, float, float, float] = (0.8, 0.8, 0.8, 1.0)
    quat: tuple[float, float, float, float] | None = None
    """Orientation (w, x, y, z); when given it replaces `euler`."""

    @property
    def full_size(self) -> tuple[float, float, float]:
        s = self.size
        if self.type == "sphere":
            return (s[0], 0.0, 0.0)
        if self.type in ("cylinder", "capsule"):
            return (s[0], s[1], 0.0)
        return (s[0], s[1], s[2])

    @property
    def local_half_extents(self) -> np.ndarray:
        s = self.size
        if self.type == "sphere":
            return np.array([s[0]] * 3)
        if self.type == "cylinder":
            return np.array([s[0], s[0], s[1]])
        if self.type == "capsule":
            return np.array([s[0], s[0], s[1] + s[0]])
        return np.array(s[:3], dtype=float)

    @property
    def volume(self) -> float:
        s = self.size
        if self.type == "sphere":
            return 4.0 / 3.0 * math.pi * s[0] ** 3
        if self.type == "box":
            return 8.0 * s[0] * s[1] * s[2]
        if self.type == "cylinder":
            return math.pi * s[0] ** 2 * 2.0 * s[1]
        if self.type == "capsule":
            return math.pi * s[0] ** 2 * 2.0 * s[1] + 4.0 / 3.0 * math.pi * s[0] ** 3
        return 4.0 / 3.0 * math.pi * s[0] * s[1] * s[2]

    def orientation(self) -> np.ndarray:
        if self.quat is not None:
            return np.asarray(self.quat, dtype=float)
        q = np.zeros(4)
        mujoco.mju_euler2Quat(q, np.asarray(self.euler, dtype=float), "xyz")
        return q

    def rotation(self) -> np.ndarray:
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, self.orientation())
        return mat.reshape(3, 3)


GEOM_TYPES = {
    "sphere": mujoco.mjtGeom.mjGEOM_SPHERE, "box": mujoco.mjtGeom.mjGEOM_BOX,
    "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER, "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
    "ellipsoid": mujoco.mjtGeom.mjGEOM_ELLIPSOID,
}


@dataclass(frozen=True)
class HandoverObject:
    """A small free object of up to `NUM_SLOTS` primitives; the mass is spread by volume."""

    name: str
    parts: tuple[Part, ...]
    mass: float  # kg
    friction: float = 1.0

    @property
    def half_extents(self) -> np.ndarray:
        """Half sizes of the axis-aligned box about the body origin that holds every part."""
        ext = np.zeros(3)
        for p in self.parts:
            box = np.abs(p.rotation()) @ p.local_half_extents
            ext = np.maximum(ext, np.abs(np.asarray(p.pos)) + box)
        return ext

    @property
    def bounding_radius(self) -> float:
        return float(max(np.linalg.norm(p.pos) + np.max(p.local_half_extents) *
                         (math.sqrt(3.0) if p.type == "box" else 1.0) for p in self.parts))

    @property
    def rest_height(self) -> float:
        """Typical height of the origin above a surface the object lies on."""
        ext = self.half_extents
        return float(0.5 * (ext.min() + ext.max()))

    def validate(self) -> "HandoverObject":
        if not 1 <= len(self.parts) <= NUM_SLOTS:
            raise ValueError(f"object {self.name!r}: needs 1..{NUM_SLOTS} parts, has {len(self.parts)}")
        if not 0.005 < self.mass < 1.0:
            raise ValueError(f"object {self.name!r}: mass {self.mass} kg is outside (0.005, 1)")
        for p in self.parts:
            if p.type not in GEOM_TYPES:
                raise ValueError(f"object {self.name!r}: unknown part type {p.type!r}")
        if not 0.015 < self.half_extents.max() < 0.06:
            raise ValueError(f"object {self.name!r}: half extent {self.half_extents.max():.3f} m is not hand-sized")
        return self


_RED, _GREEN, _BROWN = (0.78, 0.1, 0.1, 1.0), (0.25, 0.55, 0.15, 1.0), (0.35, 0.22, 0.1, 1.0)
_YELLOW = (0.95, 0.85, 0.15, 1.0)
_HALF_PI = math.pi / 2

# Everyday objects of the original's set (YCB apple, Rubik's cube, wood block, potted-meat can, lemon),
# re-made from primitives with real-world sizes and masses.
SEEN_OBJECTS: tuple[HandoverObject, ...] = (
    HandoverObject("apple", (
        Part("ellipsoid", (0.036, 0.036, 0.032), rgba=_RED),
        Part("cylinder", (0.0025, 0.006), pos=(0.0, 0.0, 0.035), rgba=_BROWN),
        Part("ellipsoid", (0.008, 0.004, 0.0012), pos=(0.007, 0.0, 0.036), euler=(0.0, -0.3, 0.0), rgba=_GREEN),
    ), mass=0.15),
    HandoverObject("rubiks_cube", (
        Part("box", (0.028, 0.028, 0.028), rgba=(0.1, 0.1, 0.1, 1.0)),
        Part("box", (0.0245, 0.0245, 0.0285), rgba=(0.95, 0.95, 0.95, 1.0)),  # white stickers, top / bottom
        Part("box", (0.0285, 0.0245, 0.0245), rgba=(0.1, 0.35, 0.85, 1.0)),  # blue, +-x
        Part("box", (0.0245, 0.0285, 0.0245), rgba=(0.95, 0.45, 0.05, 1.0)),  # orange, +-y
    ), mass=0.1),
    HandoverObject("wood_block", (
        Part("box", (0.03, 0.015, 0.015), rgba=(0.85, 0.65, 0.4, 1.0)),
    ), mass=0.035),
    HandoverObject("meat_can", (
        Part("cylinder", (0.029, 0.033), rgba=(0.15, 0.3, 0.7, 1.0)),
        Part("cylinder", (0.03, 0.002), pos=(0.0, 0.0, 0.032), rgba=(0.75, 0.75, 0.78, 1.0)),
        Part("cylinder", (0.03, 0.002), pos=(0.0, 0.0, -0.032), rgba=(0.75, 0.75, 0.78, 1.0)),
    ), mass=0.2),
    HandoverObject("lemon", (
        Part("ellipsoid", (0.033, 0.025, 0.025), rgba=_YELLOW),
        Part("sphere", (0.006,), pos=(0.031, 0.0, 0.0), rgba=_YELLOW),
        Part("sphere", (0.005,), pos=(-0.031, 0.0, 0.0), rgba=_YELLOW),
    ), mass=0.1),
)

UNSEEN_OBJECTS: tuple[HandoverObject, ...] = (
    HandoverObject("tennis_ball", (
        Part("sphere", (0.0335,), rgba=(0.8, 0.95, 0.2, 1.0)),
    ), mass=0.058),
    HandoverObject("tuna_can", (
        Part("cylinder", (0.041, 0.017), rgba=(0.8, 0.8, 0.82, 1.0)),
        Part("cylinder", (0.0415, 0.011), rgba=(0.9, 0.35, 0.1, 1.0)),  # paper label
    ), mass=0.17),
    HandoverObject("rubber_duck", (
        Part("ellipsoid", (0.034, 0.026, 0.021), pos=(-0.006, 0.0, -0.008), rgba=_YELLOW),
        Part("sphere", (0.016,), pos=(0.017, 0.0, 0.021), rgba=_YELLOW),
        Part("ellipsoid", (0.009, 0.007, 0.003), pos=(0.035, 0.0, 0.019), rgba=(0.95, 0.45, 0.05, 1.0)),
    ), mass=0.06),
)


def part_geom_kwargs(p: Part) -> dict:
    return dict(type=GEOM_TYPES[p.type], size=list(p.full_size), pos=list(p.pos), quat=list(p.orientation()))


def principal_frame(obj: HandoverObject) -> HandoverObject:
    """The same object with its parts expressed in its inertial (centre-of-mass, principal-axes) frame.

    MuJoCo marks a free body whose frame is its inertial frame as "simple", and that changes the
    layout of MjData; with every object in its principal frame all objects share one layout, so one
    batch can run a different object per simulation. Poses of the object (and of the goal) are
    those of this frame.
    """
    spec = mujoco.MjSpec()
    spec.compiler.alignfree = True
    body = spec.worldbody.add_body(name="object")
    body.add_freejoint()
    total = sum(p.volume for p in obj.parts)
    for p in obj.parts:
        body.add_geom(mass=obj.mass * p.volume / total, **part_geom_kwargs(p))
    m = spec.compile()
    parts = tuple(replace(p, pos=tuple(float(v) for v in m.geom_pos[i]), euler=(0.0, 0.0, 0.0),
                          quat=tuple(float(v) for v in m.geom_quat[i])) for i, p in enumerate(obj.parts))
    return replace(obj, parts=parts)


SEEN_OBJECTS = tuple(principal_frame(o) for o in SEEN_OBJECTS)
UNSEEN_OBJECTS = tuple(principal_frame(o) for o in UNSEEN_OBJECTS)


def handover_objects(split: str) -> tuple[HandoverObject, ...]:
    return split_of(SEEN_OBJECTS, UNSEEN_OBJECTS, split)


for _obj in SEEN_OBJECTS + UNSEEN_OBJECTS:
    _obj.validate()
