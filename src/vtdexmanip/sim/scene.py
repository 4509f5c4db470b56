"""Scene pieces shared by the tasks: physics options, table, lights, cameras, hand poses."""

from __future__ import annotations

import mujoco
import numpy as np

TABLE_HEIGHT = 0.6
TABLE_HALF = (0.5, 0.5, 0.3)

# Hand-frame facts of the gymnasium-robotics Shadow Hand at zero joint angles (metres, in the
# frame of `robot0:hand mount`): fingers along +z, palm normal along -y, thumb toward +x.
HAND_KNUCKLE_MID = np.array([0.022, 0.01, 0.387])  # midway between the index and middle knuckles
HAND_PALM_SURFACE_Y = -0.0011  # palm collision box face: palm body at y=+0.01, box half-size 0.0111


# The contact model of every task (docs/deviations.md, "contacts"): elliptic friction cones with
# impratio 10, the MuJoCo Menagerie Shadow Hand setting. With pyramidal cones and impratio 1 the
# fingertips slip on a 2-4 cm cap: an open-loop turning motion that turns the cap 6.26 rad under
# these settings turns it 0.00 rad under the old ones (same actions replayed).
CONTACT_CONE = "elliptic"
IMPRATIO = 10.0
FREE_OBJECT_ITERATIONS = 100
FREE_OBJECT_LS_ITERATIONS = 50
"""Solver iterations of the tasks with a free object resting on the hand or the table (table and in-hand
reorientation). With the default 30 / 15 the solver can stop unconverged in an impact of the object on the
palm or a finger and leave it spinning at 50-120 rad/s for a step, which the spin reward term pays for;
100 / 50 converges (measured under random actions, docs/deviations.md 45)."""
_CONES = {"elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC, "pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL}


def new_scene(timestep: float, iterations: int = 30, ls_iterations: int = 15, cone: str | None = None,
              impratio: float | None = None) -> mujoco.MjSpec:
    spec = mujoco.MjSpec()
    spec.compiler.degree = False  # MjSpec's default unit is degrees; all our angles are radians
    spec.option.timestep = timestep
    spec.option.iterations = iterations
    spec.option.ls_iterations = ls_iterations
    cone = CONTACT_CONE if cone is None else cone
    if cone not in _CONES:
        raise ValueError(f"contact cone must be one of {sorted(_CONES)}, got {cone!r}")
    spec.option.cone = _CONES[cone]
    spec.option.impratio = IMPRATIO if impratio is None else float(impratio)
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.visual.global_.offwidth = 640
    spec.visual.global_.offheight = 640
    spec.visual.quality.shadowsize = 0
    spec.stat.center = [0, 0, TABLE_HEIGHT]
    spec.stat.extent = 0.6
    world = spec.worldbody
    world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3, 3, 0.1], rgba=[0.45, 0.47, 0.5, 1],
                   contype=1, conaffinity=1)
    world.add_light(name="key", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, pos=[0.3, -0.3, 2.0],
                   dir=[-0.15, 0.15, -1.0], diffuse=[0.7, 0.7, 0.7], ambient=[0.25, 0.25, 0.25], castshadow=False)
    world.add_light(name="fill", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, pos=[-0.5, 0.5, 1.5],
                   dir=[0.3, -0.3, -1.0], diffuse=[0.3, 0.3, 0.3], castshadow=False)
    return spec


def add_table(spec: mujoco.MjSpec, friction: float = 1.0) -> None:
    """A fixed 1 x 1 x 0.6 m table with its top at z = 0.6 (the original's table was a free box)."""
    spec.worldbody.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(TABLE_HALF),
                            pos=[0, 0, TABLE_HALF[2]], rgba=[0.62, 0.5, 0.38, 1], friction=[friction, 0.005, 0.0001],
                            contype=1, conaffinity=1)


def look_at_quat(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Quaternion of a MuJoCo camera at `eye` looking at `target` (camera looks along -z)."""
    eye, target, up = (np.asarray(v, dtype=float) for v in (eye, target, up))
    back = eye - target
    back /= np.linalg.norm(back)
    right = np.cross(up, back)
    if np.linalg.norm(right) < 1e-9:
        right = np.cross((0.0, 1.0, 0.0), back)
    right /= np.linalg.norm(right)
    cam_up = np.cross(back, right)
    mat = np.stack([right, cam_up, back], axis=1)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, mat.flatten())
    return quat


def add_camera(spec: mujoco.MjSpec, name: str, eye, target, fovy: float = 45.0, body=None) -> None:
    parent = body if body is not None else spec.worldbody
    parent.add_camera(name=name, pos=list(eye), quat=list(look_at_quat(eye, target)), fovy=fovy)


def palm_down_mount(knuckle_xy, palm_surface_z: float) -> tuple[np.ndarray, np.ndarray]:
    """Mount pose of a palm-down hand with fingers along +x and the thumb toward +y.

    Places the index/middle knuckle midpoint above `knuckle_xy` and the palm's surface at
    height `palm_surface_z`.
    """
    rot = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # local (x, y, z) -> world (y, z, x)
    local = HAND_KNUCKLE_MID.copy()
    local[1] = HAND_PALM_SURFACE_Y
    pos = np.array([knuckle_xy[0], knuckle_xy[1], palm_surface_z]) - rot @ local
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rot.flatten())
    return pos, quat


def z_to(direction) -> list[float]:
    """Quaternion (w, x, y, z) turning the local z axis onto `direction`."""
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    quat = np.zeros(4)
    mujoco.mju_quatZ2Vec(quat, d)
    return quat.tolist()


# -- hidden geom slots -------------------------------------------------------------------------------
# Objects of one family compile to models of one layout only if they have the same geoms; an object that
# needs fewer fills the rest with hidden slots: tiny, massless, invisible, colliding with nothing.
HIDDEN_SIZE = 1e-4
HIDDEN_GROUP = 3
"""Geom group of hidden slots: not drawn by the renderer's default groups (0, 1, 2)."""
HIDDEN_COLLISION_BIT = 1 << 3
"""Collision bit of hidden geom slots. MuJoCo leaves geoms with contype = conaffinity = 0 out of a
body's bounding-volume tree, which changes the model's layout; a bit no other geom uses keeps them
in the tree while nothing can collide with them (hidden geoms share that bit only with each other, and
those of one object sit in one body or in bodies whose contacts the task excludes)."""


def hide_geom(geom: mujoco.MjsGeom, size=(HIDDEN_SIZE, HIDDEN_SIZE, HIDDEN_SIZE), contype: int = HIDDEN_COLLISION_BIT,
              conaffinity: int | None = None, group: int = HIDDEN_GROUP) -> mujoco.MjsGeom:
    """Make `geom` an inert slot: `size`, no mass, invisible, in `group`, colliding on `contype` /
    `conaffinity` (default: the same bit) only. Returns the geom."""
    geom.size = list(size)
    geom.contype = contype
    geom.conaffinity = contype if conaffinity is None else conaffinity
    geom.mass = 0.0
    geom.density = 0.0
    geom.rgba = [0, 0, 0, 0]
    geom.group = group
    return geom


def add_hidden_sphere(body: mujoco.MjsBody, name: str, radius: float = 0.001, **hide) -> mujoco.MjsGeom:
    """A hidden slot as a `radius` sphere on `body` (see `hide_geom` for the other arguments)."""
    geom = body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_SPHERE)
    return hide_geom(geom, size=(radius, 0, 0), **hide)
