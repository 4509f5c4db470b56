"""User bottles for BottleCap Turning: a URDF or an MJCF fragment with a bottle and a cap on a hinge.

Accepted files (`load_user_bottle("bottle.urdf")`, or `PATH@SCALE`):

* a URDF (read by `sim/urdf.py`) with one root link (the bottle; more links may hang on it with
  fixed joints) and exactly one movable joint, revolute or continuous, whose child link is the cap
  (links fixed to the cap move with it). The original benchmark's bottles (links `bottle_body`
  and `bottle_cap` on the revolute `bottle_cap_joint`, meshes with `scale`, `<mass>` beside
  `<inertial>`) load as they are;
* an MJCF fragment with exactly one hinge joint: the body that holds it is the cap (it may have no
  child bodies), every other geom is the bottle. The fragment has at most one top-level body and no
  free joint.

Placement. The file is turned so that the hinge axis points up, on the side of the cap (the
direction from the bottle's centre to the cap's centre along the axis), and shifted so that the
axis is the world z axis through the origin and the lowest point of the bottle rests on the table.
The cap's collision geometry then gives the task its numbers: the cap top (the hand hangs
`palm_clearance` above it), the cap centre height (the fingertip-height reward) and the cap radius
(the size of the white stripe drawn on the cap). In the scene the bottle is the static body
`bottle` (the file's bodies below it, prefixed `bottle/`), the cap is the body `cap` on the task's
hinge `cap_hinge` (the file's axis; range 0..2 pi, the task's damping; the file's limits and
damping are not used), its colliding geoms get the task's cap friction, and contacts between the
cap and the bottle are excluded, so only the hand turns it. The task's `cap_contact_<pad>` sensors
see body `cap`.

Errors (`ValueError`, naming the file and what is missing): a mesh instead of an articulated file,
no or several movable joints, a prismatic / ball / free joint, several root links or top-level
bodies, a cap or bottle without geometry, a cap that is not at an end of the bottle along the
axis or lies below part of the bottle, a cap centred off the joint axis (further than 20 % of its radius, at
least 3 mm: it would swing round the axis), missing mesh files, sizes outside 5 mm - 0.5 m.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import mujoco
import numpy as np

from .quat import quat_conj
from .urdf import compose, invert, quat_to_mat
from .user_objects import (MESH_EXTENSIONS, MJCF_EXTENSIONS, URDF_EXTENSIONS, _check_size, _compile_fragment,
                           _fragment_spec, _gather_in_frame, split_object_spec)

BOTTLE_EXTENSIONS = MJCF_EXTENSIONS + URDF_EXTENSIONS
MAX_CAP_BELOW_TOP = 0.005  # m the bottle may rise above the cap's top (a thread edge, a rim)
MARK_RGBA = (1.0, 1.0, 1.0, 1.0)
MAX_CAP_AXIS_OFFSET = 0.2  # of the cap's radius: how far the cap's centre may lie from the joint axis
MIN_CAP_AXIS_LIMIT = 0.003  # m, the smallest such limit (small caps, modelling slack)


@dataclass(frozen=True)
class UserBottle:
    """A checked user bottle. Heights are above the table (m), with the cap axis at x = y = 0."""

    name: str
    path: str
    scale: float
    kind: str  # "urdf" or "mjcf"
    cap_radius: float
    cap_bottom: float
    cap_top: float
    bottle_top: float
    cap_mass: float
    tilt: float
    """Angle (rad) by which the file was turned to make its cap axis vertical."""
    place_pos: tuple[float, float, float]
    place_quat: tuple[float, float, float, float]
    """The file's world frame in the scene's `bottle` body frame."""
    cap_body: str
    cap_joint: str
    mark_pos: tuple[float, float, float]
    mark_quat: tuple[float, float, float, float]
    """The cap stripe's pose in the cap body's frame."""

    @property
    def cap_center(self) -> float:
        return 0.5 * (self.cap_bottom + self.cap_top)

    @property
    def cap_height(self) -> float:
        return self.cap_top - self.cap_bottom

    def add_to(self, spec: mujoco.MjSpec, table_top: float, cap_damping: float, cap_friction: float) -> None:
        """Add body `bottle` (static) with the file's bodies and the cap body `cap` on hinge `cap_hinge`."""
        child, cap_name, joint_name = bottle_spec(self.path, self.scale)
        frame = _gather_in_frame(child, self.place_pos, self.place_quat)
        bottle = spec.worldbody.add_body(name="bottle", pos=[0.0, 0.0, table_top])
        bottle.attach_frame(frame, "bottle/", "")
        cap = spec.body("bottle/" + cap_name)
        cap.name = "cap"
        old = spec.joint("bottle/" + joint_name)
        pos, axis = np.asarray(old.pos, dtype=float).copy(), np.asarray(old.axis, dtype=float).copy()
        spec.delete(old)
        # added after attaching, so the scene's compiler (radians) reads the range
        cap.add_joint(name="cap_hinge", type=mujoco.mjtJoint.mjJNT_HINGE, pos=list(pos), axis=list(axis),
                      range=[0.0, 2.0 * math.pi], limited=mujoco.mjtLimited.mjLIMITED_TRUE, damping=cap_damping)
        for geom in cap.geoms:
            if geom.contype or geom.conaffinity:
                geom.condim = 4
                geom.friction = [cap_friction, 0.02, 0.001]
        cap.add_geom(name="cap_mark", type=mujoco.mjtGeom.mjGEOM_BOX,
                     size=[self.cap_radius * 0.8, 0.0025, 0.0006], pos=list(self.mark_pos),
                     quat=list(self.mark_quat), rgba=list(MARK_RGBA), contype=0, conaffinity=0, mass=0,
                     density=0)
        for body in spec.bodies:
            if body.name == "bottle" or body.name.startswith("bottle/"):
                spec.add_exclude(bodyname1="cap", bodyname2=body.name)


# -- loading -----------------------------------------------------------------------------------------------
def load_user_bottle(path: str, scale: float | None = None) -> UserBottle:
    """Read and check a user bottle (PATH or PATH@SCALE); see the module docstring."""
    path, spec_scale = split_object_spec(path)
    scale = (1.0 if scale is None else scale) * (1.0 if spec_scale is None else spec_scale)
    path = os.path.abspath(os.path.expanduser(str(path)))
    if not os.path.isfile(path):
        raise ValueError(f"user bottle {path}: file not found; pass the path of an existing .urdf or .xml file")
    ext = os.path.splitext(path)[1].lower()
    if ext in MESH_EXTENSIONS:
        raise ValueError(f"user bottle {path}: a single mesh has no cap that turns; bottle_cap needs a URDF "
                         "(a bottle link and a cap link on a revolute joint) or an MJCF fragment (a body with "
                         "the cap as a child body on a hinge joint) that uses the mesh(es)")
    if ext not in BOTTLE_EXTENSIONS:
        raise ValueError(f"user bottle {path}: unsupported file type {ext or '(none)'!r}; use a .urdf or an "
                         ".xml MJCF fragment")
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"user bottle {path}: scale must be a positive number, got {scale!r}")
    spec, cap_name, joint_name = bottle_spec(path, scale)
    model = _compile_fragment(path, spec)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    cap_id = model.body(cap_name).id
    jid = model.joint(joint_name).id
    anchor, axis = data.xanchor[jid].copy(), data.xaxis[jid].copy()
    geoms = [g for g in range(model.ngeom) if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_PLANE]
    colliding = [g for g in geoms if model.geom_contype[g] or model.geom_conaffinity[g]]
    cap_geoms = [g for g in colliding if model.geom_bodyid[g] == cap_id] or \
        [g for g in geoms if model.geom_bodyid[g] == cap_id]
    body_geoms = [g for g in colliding if model.geom_bodyid[g] != cap_id] or \
        [g for g in geoms if model.geom_bodyid[g] != cap_id]
    what = "link" if ext in URDF_EXTENSIONS else "body"
    if not cap_geoms:
        raise ValueError(f"user bottle {path}: the cap ({what} {cap_name!r}, on joint {joint_name!r}) has no geometry")
    if not body_geoms:
        raise ValueError(f"user bottle {path}: the bottle has no geometry besides the cap ({what} {cap_name!r})")
    cap_pts = np.concatenate([geom_points(model, data, g) for g in cap_geoms])
    body_pts = np.concatenate([geom_points(model, data, g) for g in body_geoms])
    along = float(np.dot(cap_pts.mean(axis=0) - body_pts.mean(axis=0), axis))
    if abs(along) < 1e-3 * max(1.0, scale):
        raise ValueError(f"user bottle {path}: the cap ({what} {cap_name!r}) is not at an end of the bottle along "
                         f"the axis of joint {joint_name!r} ({_vec(axis)} in the file's frame); the cap joint's "
                         "axis must be the bottle's axis")
    up = axis * math.copysign(1.0, along)
    # rotation that turns `up` into +z
    qz = np.zeros(4)
    mujoco.mju_quatZ2Vec(qz, up)
    rot_q = quat_conj(qz)
    rot = quat_to_mat(rot_q)
    all_pts = np.concatenate([cap_pts, body_pts]) @ rot.T
    a = rot @ anchor
    shift = np.array([-a[0], -a[1], -all_pts[:, 2].min()])
    cap_pts = cap_pts @ rot.T + shift
    body_pts = body_pts @ rot.T + shift
    _check_size(path, (all_pts + shift).max(axis=0) - (all_pts + shift).min(axis=0), scale)
    cap_radius = float(np.linalg.norm(cap_pts[:, :2], axis=1).max())
    cap_top, cap_bottom = float(cap_pts[:, 2].max()), float(cap_pts[:, 2].min())
    bottle_top = float(body_pts[:, 2].max())
    if bottle_top > cap_top + MAX_CAP_BELOW_TOP:
        raise ValueError(f"user bottle {path}: the bottle rises {1000 * (bottle_top - cap_top):.0f} mm above the top "
                         f"of its cap ({what} {cap_name!r}); the hand is placed above the cap, so the cap must be "
                         "the top of the bottle")
    offset, limit = cap_axis_offset(cap_pts)
    if offset > limit:
        raise ValueError(f"user bottle {path}: the cap ({what} {cap_name!r}) is centred {1000 * offset:.1f} mm from "
                         f"the axis of joint {joint_name!r} (at most {1000 * limit:.1f} mm: "
                         f"{100 * MAX_CAP_AXIS_OFFSET:.0f} % of the cap's radius, at least "
                         f"{1000 * MIN_CAP_AXIS_LIMIT:.0f} mm); the cap would swing round the axis instead of "
                         "turning in place: put the joint's origin on the cap's centre line")
    if cap_radius < 0.002:
        raise ValueError(f"user bottle {path}: the cap's radius about the joint axis is {1000 * cap_radius:.1f} mm; "
                         "is the joint's axis through the cap?")
    cap_mass = float(model.body_subtreemass[cap_id])
    # the cap body's frame in the scene's bottle frame, and the stripe on the cap's top in it
    cap_pose = compose((shift, rot_q), (data.xpos[cap_id], data.xquat[cap_id]))
    mark = compose(invert(cap_pose), (np.array([0.2 * cap_radius, 0.0, cap_top]), np.array([1.0, 0, 0, 0])))
    name = os.path.splitext(os.path.basename(path))[0]
    tilt = float(math.acos(max(-1.0, min(1.0, up[2]))))
    return UserBottle(name=name, path=path, scale=float(scale), kind="urdf" if ext in URDF_EXTENSIONS else "mjcf",
                      cap_radius=cap_radius, cap_bottom=cap_bottom, cap_top=cap_top, bottle_top=bottle_top,
                      cap_mass=cap_mass, tilt=tilt, place_pos=_t(shift), place_quat=_t(rot_q), cap_body=cap_name,
                      cap_joint=joint_name, mark_pos=_t(mark[0]), mark_quat=_t(mark[1]))


def cap_axis_offset(cap_pts: np.ndarray) -> tuple[float, float]:
    """(distance of the cap's centre from the joint axis, the most the check allows), in m: `cap_pts` are
    points of the cap's geometry with the axis along z through the origin; the centre is the middle of their
    bounding box across the axis, the limit `MAX_CAP_AXIS_OFFSET` of the cap's radius about that centre
    (at least `MIN_CAP_AXIS_LIMIT`)."""
    xy = cap_pts[:, :2]
    centre = 0.5 * (xy.min(axis=0) + xy.max(axis=0))
    own_radius = float(np.linalg.norm(xy - centre, axis=1).max())
    return float(np.linalg.norm(centre)), max(MIN_CAP_AXIS_LIMIT, MAX_CAP_AXIS_OFFSET * own_radius)


def bottle_spec(path: str, scale: float) -> tuple[mujoco.MjSpec, str, str]:
    """The bottle file as a spec with its joint: (spec, cap body name, joint name), structure checked."""
    ext = os.path.splitext(path)[1].lower()
    if ext in URDF_EXTENSIONS:
        from .urdf import urdf_to_spec

        spec, urdf, joint_bodies = urdf_to_spec(path, scale, articulated=True)
        movable = urdf.movable_joints()
        listed = ", ".join(f"{j.name} ({j.type}: {j.parent} -> {j.child})" for j in urdf.joints) or "none"
        if not movable:
            raise ValueError(f"user bottle {path}: no revolute cap joint; the URDF's joints are: {listed}. A bottle "
                             "needs its cap link as the child of a revolute (or continuous) joint whose parent is "
                             "the bottle link")
        if len(movable) > 1:
            raise ValueError(f"user bottle {path}: several movable joints ({listed}); a bottle has exactly one, the "
                             "cap's revolute joint: make the others fixed")
        joint = movable[0]
        if joint.type == "prismatic":
            raise ValueError(f"user bottle {path}: the cap joint {joint.name!r} is prismatic; it must be revolute "
                             "(or continuous) about the bottle's axis")
        return spec, joint_bodies[joint.name], joint.name
    spec, _ = _fragment_spec(path, scale, allow_joints=True)
    joints = list(spec.joints)
    top = [b for b in spec.worldbody.bodies]
    free = [j for j in joints if j.type == mujoco.mjtJoint.mjJNT_FREE]
    if free:
        raise ValueError(f"user bottle {path}: the fragment has a free joint ({free[0].name or 'unnamed'}): the "
                         "bottle is welded to the table and only its cap turns; remove the free joint")
    if len(top) > 1:
        names = ", ".join(b.name or "unnamed" for b in top)
        raise ValueError(f"user bottle {path}: the fragment has {len(top)} top-level bodies ({names}); a bottle "
                         "fragment has one body (the bottle) whose child body (the cap) turns on a hinge joint")
    if not joints:
        raise ValueError(f"user bottle {path}: no cap joint; the cap must be a body with one hinge joint")
    if len(joints) > 1:
        names = ", ".join(j.name or "unnamed" for j in joints)
        raise ValueError(f"user bottle {path}: several joints ({names}); a bottle has exactly one, the cap's hinge")
    joint = joints[0]
    if joint.type != mujoco.mjtJoint.mjJNT_HINGE:
        raise ValueError(f"user bottle {path}: the cap joint {joint.name or 'unnamed'!r} must be a hinge, "
                         f"got {mujoco.mjtJoint(joint.type).name}")
    cap = joint.parent
    if list(cap.bodies):
        raise ValueError(f"user bottle {path}: the cap body {cap.name or 'unnamed'!r} has child bodies; put all of "
                         "the cap's geoms in the body that holds the hinge")
    if not cap.name:
        cap.name = "cap_body"
    if not joint.name:
        joint.name = "cap_joint"
    return spec, cap.name, joint.name


def geom_points(model: mujoco.MjModel, data: mujoco.MjData, g: int) -> np.ndarray:
    """Points on geom g's surface (mesh vertices, box corners, sampled round shapes) in world coordinates."""
    t = model.geom_type[g]
    size = model.geom_size[g]
    G = mujoco.mjtGeom
    if t == G.mjGEOM_MESH:
        m = model.geom_dataid[g]
        adr, n = model.mesh_vertadr[m], model.mesh_vertnum[m]
        local = model.mesh_vert[adr:adr + n].astype(float)
    elif t == G.mjGEOM_BOX:
        local = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float) * size
    elif t in (G.mjGEOM_SPHERE, G.mjGEOM_ELLIPSOID, G.mjGEOM_CAPSULE):
        k = np.arange(200) + 0.5
        phi, theta = np.arccos(1 - 2 * k / 200), math.pi * (1 + 5 ** 0.5) * k
        unit = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], axis=1)
        if t == G.mjGEOM_ELLIPSOID:
            local = unit * size
        elif t == G.mjGEOM_SPHERE:
            local = unit * size[0]
        else:
            local = np.concatenate([unit * size[0] + [0, 0, size[1]], unit * size[0] - [0, 0, size[1]]])
    elif t == G.mjGEOM_CYLINDER:
        a = np.linspace(0, 2 * math.pi, 64, endpoint=False)
        ring = np.stack([size[0] * np.cos(a), size[0] * np.sin(a), np.zeros_like(a)], axis=1)
        local = np.concatenate([ring + [0, 0, size[1]], ring - [0, 0, size[1]]])
    else:  # anything else: its bounding box
        c, h = model.geom_aabb[g, :3], model.geom_aabb[g, 3:]
        local = c + np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float) * h
    return data.geom_xpos[g] + local @ data.geom_xmat[g].reshape(3, 3).T


def _t(v) -> tuple[float, ...]:
    return tuple(float(x) for x in v)


def _vec(v) -> str:
    return "(" + ", ".join(f"{x:.3g}" for x in v) + ")"


__all__ = ["UserBottle", "load_user_bottle", "bottle_spec", "geom_points"]
