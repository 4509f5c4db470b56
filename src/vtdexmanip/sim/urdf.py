"""A small URDF reader (xml.etree) that builds `mujoco.MjSpec` bodies and geoms.

MuJoCo's own URDF import is strict about details that real files get wrong (the original
benchmark's bottles put `<mass>` beside `<inertial>` instead of inside it, which MuJoCo rejects
with "missing element: 'mass'"), so user URDFs are read here instead. Supported:

* links with `<visual>` / `<collision>` geometry: `<mesh filename scale>` (OBJ or STL, read by the
  mesh readers of `meshes`; `package://NAME/...` and `file://` are looked up relative to the
  URDF's folder and its parents), `<box size>`, `<cylinder radius length>`, `<sphere radius>` and
  `<capsule radius length>`, each with its `<origin xyz rpy>`; colours from `<material><color>`
  (inline or defined at the top level); textures are ignored;
* `<inertial>` with `<origin>`, `<mass>` and `<inertia>`; a `<mass>` directly under `<link>` (outside
  `<inertial>`) is accepted as the link's mass;
* joints `fixed`, `revolute`, `continuous` and `prismatic` with `<origin xyz rpy>`, `<axis xyz>`
  (default x, as in the URDF spec), `<limit lower upper>` and `<dynamics damping>`; `floating` and
  `planar` joints are rejected.

Conversion. Links joined by fixed joints are merged into one MuJoCo body (the geoms keep their
poses). A collision geometry becomes a colliding geom; a visual geometry identical to one of the
link's collision geometries only colours it, any other visual becomes a non-colliding, massless
geom, and a link without collision elements collides with its visuals. Collision geoms that are
not drawn go to geom group 3 (not rendered). Masses: a link that becomes a body of its own and
has a complete, physically valid `<inertial>` keeps it as the body's inertia; otherwise the link's
mass (from `<inertial>` or a misplaced `<mass>`) is spread over its collision geoms in proportion to
their volume and MuJoCo computes the inertia from the geometry; a link without a mass gets
`meshes.DEFAULT_DENSITY`. `scale` multiplies all lengths (mesh vertices after the file's own
`scale`); explicit masses then scale with scale^3 and inertias with scale^5 (the same density).
Angles in URDF are radians; the spec is created with `compiler.degree = False`.

Errors are `ValueError`s that start with the file's path and name the link, joint or file at fault.
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import mujoco
import numpy as np

from .meshes import DEFAULT_DENSITY, DEFAULT_RGBA, edge_face_counts, mesh_volume, read_obj, read_stl, weld
from .quat import quat_conj, quat_mul

MESH_EXTENSIONS = (".obj", ".stl")
JOINT_TYPES = ("fixed", "revolute", "continuous", "prismatic")
IDENTITY_QUAT = (1.0, 0.0, 0.0, 0.0)


@dataclass
class UrdfGeometry:
    kind: str  # "mesh", "box", "cylinder", "sphere", "capsule"
    size: tuple[float, ...] = ()
    """box: full side lengths; cylinder / capsule: (radius, length); sphere: (radius,)."""
    mesh: str | None = None
    """Absolute path of the mesh file."""
    mesh_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = IDENTITY_QUAT
    rgba: tuple[float, float, float, float] | None = None

    def same_shape(self, other: "UrdfGeometry") -> bool:
        return (self.kind == other.kind and self.mesh == other.mesh
                and np.allclose(self.size, other.size) and np.allclose(self.mesh_scale, other.mesh_scale)
                and np.allclose(self.pos, other.pos, atol=1e-9)
                and abs(abs(float(np.dot(self.quat, other.quat))) - 1.0) < 1e-9)


@dataclass
class UrdfInertial:
    mass: float | None = None
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = IDENTITY_QUAT
    tensor: np.ndarray | None = None
    """(3, 3) inertia about the centre of mass in the inertial frame, or None when not given."""


@dataclass
class UrdfLink:
    name: str
    inertial: UrdfInertial = field(default_factory=UrdfInertial)
    visuals: list[UrdfGeometry] = field(default_factory=list)
    collisions: list[UrdfGeometry] = field(default_factory=list)


@dataclass
class UrdfJoint:
    name: str
    type: str
    parent: str
    child: str
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = IDENTITY_QUAT
    axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    lower: float = 0.0
    upper: float = 0.0
    damping: float = 0.0


@dataclass
class Urdf:
    path: str
    name: str
    links: dict[str, UrdfLink]
    joints: list[UrdfJoint]

    @property
    def mesh_files(self) -> list[str]:
        files = []
        for link in self.links.values():
            for g in link.visuals + link.collisions:
                if g.mesh and g.mesh not in files:
                    files.append(g.mesh)
        return files

    def roots(self) -> list[str]:
        children = {j.child for j in self.joints}
        return [n for n in self.links if n not in children]

    def movable_joints(self) -> list[UrdfJoint]:
        return [j for j in self.joints if j.type != "fixed"]


# -- small math helpers --------------------------------------------------------------------------------
def rpy_to_quat(rpy) -> np.ndarray:
    """URDF roll-pitch-yaw (fixed axes x, then y, then z: R = Rz(yaw) Ry(pitch) Rx(roll)) as (w, x, y, z)."""
    r, p, y = (0.5 * float(v) for v in rpy)
    qx = np.array([math.cos(r), math.sin(r), 0.0, 0.0])
    qy = np.array([math.cos(p), 0.0, math.sin(p), 0.0])
    qz = np.array([math.cos(y), 0.0, 0.0, math.sin(y)])
    return quat_mul(quat_mul(qz, qy), qx)


def quat_to_mat(q) -> np.ndarray:
    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, np.asarray(q, dtype=float))
    return out.reshape(3, 3)


def mat_to_quat(mat) -> np.ndarray:
    out = np.zeros(4)
    mujoco.mju_mat2Quat(out, np.asarray(mat, dtype=float).ravel())
    return out


def compose(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Pose a∘b: b given in a's frame, returned in a's parent frame. A pose is (pos, quat)."""
    pa, qa = np.asarray(a[0], dtype=float), np.asarray(a[1], dtype=float)
    return pa + quat_to_mat(qa) @ np.asarray(b[0], dtype=float), quat_mul(qa, np.asarray(b[1], dtype=float))


def invert(a: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    q = quat_conj(a[1])
    return -quat_to_mat(q) @ np.asarray(a[0], dtype=float), q


# -- reading -----------------------------------------------------------------------------------------------
def _err(path: str, msg: str) -> ValueError:
    return ValueError(f"user object {path}: {msg}")


def _floats(path: str, elem: ET.Element, attr: str, n: int, default=None, where: str = "") -> tuple[float, ...]:
    text = elem.get(attr)
    if text is None:
        if default is None:
            raise _err(path, f"{where}<{elem.tag}> needs the attribute {attr!r}")
        return tuple(default)
    try:
        values = tuple(float(v) for v in text.replace(",", " ").split())
    except ValueError as err:
        raise _err(path, f"{where}<{elem.tag} {attr}={text!r}> is not a list of numbers") from err
    if len(values) == 1 and n == 3 and attr == "scale":
        values = values * 3
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise _err(path, f"{where}<{elem.tag} {attr}={text!r}> needs {n} finite number(s)")
    return values


def _origin(path: str, parent: ET.Element, where: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    elem = parent.find("origin")
    if elem is None:
        return (0.0, 0.0, 0.0), IDENTITY_QUAT
    xyz = _floats(path, elem, "xyz", 3, (0.0, 0.0, 0.0), where)
    rpy = _floats(path, elem, "rpy", 3, (0.0, 0.0, 0.0), where)
    return xyz, tuple(float(v) for v in rpy_to_quat(rpy))


def _rgba(path: str, material: ET.Element | None, named: dict, where: str):
    if material is None:
        return None
    color = material.find("color")
    if color is not None:
        return _floats(path, color, "rgba", 4, None, where)
    return named.get(material.get("name", ""))


def resolve_mesh_path(urdf_path: str, filename: str) -> list[str]:
    """Candidate absolute paths of a URDF mesh reference (first existing one wins)."""
    base = os.path.dirname(urdf_path)
    if filename.startswith("file://"):
        rel = filename[len("file://"):]
        return [rel if os.path.isabs(rel) else os.path.normpath(os.path.join(base, rel))]
    if filename.startswith("package://"):
        package, _, rel = filename[len("package://"):].partition("/")
        out = [os.path.normpath(os.path.join(base, rel))]
        folder = base
        while True:
            if os.path.basename(folder) == package:
                out.append(os.path.normpath(os.path.join(folder, rel)))
            out.append(os.path.normpath(os.path.join(folder, package, rel)))
            parent = os.path.dirname(folder)
            if parent == folder:
                break
            folder = parent
        return list(dict.fromkeys(out))
    return [filename if os.path.isabs(filename) else os.path.normpath(os.path.join(base, filename))]


def _geometry(path: str, elem: ET.Element, named: dict, where: str) -> UrdfGeometry:
    geom = elem.find("geometry")
    if geom is None or len(geom) == 0:
        raise _err(path, f"{where} has no <geometry>")
    shape = geom[0]
    pos, quat = _origin(path, elem, where)
    rgba = _rgba(path, elem.find("material"), named, where)
    kind = shape.tag
    if kind == "mesh":
        filename = shape.get("filename")
        if not filename:
            raise _err(path, f"{where} has a <mesh> without a filename")
        ext = os.path.splitext(filename)[1].lower()
        if ext not in MESH_EXTENSIONS:
            raise _err(path, f"{where} uses the mesh {filename!r}: only OBJ and STL meshes are supported; "
                             "convert it (e.g. with Blender or MeshLab) and point the URDF at the .obj / .stl")
        candidates = resolve_mesh_path(path, filename)
        found = next((c for c in candidates if os.path.isfile(c)), None)
        if found is None:
            raise _err(path, f"{where}: mesh file {filename!r} not found (looked for {', '.join(candidates)}); "
                             "put the mesh there or fix the filename")
        scale = _floats(path, shape, "scale", 3, (1.0, 1.0, 1.0), where)
        if any(s == 0 for s in scale):
            raise _err(path, f"{where}: mesh {filename!r} has a zero scale {scale}")
        return UrdfGeometry("mesh", mesh=found, mesh_scale=scale, pos=pos, quat=quat, rgba=rgba)
    if kind == "box":
        size = _floats(path, shape, "size", 3, None, where)
    elif kind in ("cylinder", "capsule"):
        size = (_floats(path, shape, "radius", 1, None, where)[0], _floats(path, shape, "length", 1, None, where)[0])
    elif kind == "sphere":
        size = _floats(path, shape, "radius", 1, None, where)
    else:
        raise _err(path, f"{where} has an unsupported geometry <{kind}>; use mesh (OBJ/STL), box, cylinder, "
                         "sphere or capsule")
    if any(s <= 0 for s in size):
        raise _err(path, f"{where}: <{kind}> needs positive sizes, got {size}")
    return UrdfGeometry(kind, size=size, pos=pos, quat=quat, rgba=rgba)


def _inertial(path: str, link: ET.Element, where: str) -> UrdfInertial:
    out = UrdfInertial()
    elem = link.find("inertial")
    mass_elem = elem.find("mass") if elem is not None else None
    if mass_elem is None:
        mass_elem = link.find("mass")  # misplaced beside <inertial> (the original benchmark's bottles)
    if mass_elem is not None:
        out.mass = _floats(path, mass_elem, "value", 1, None, where)[0]
    if elem is not None:
        out.pos, out.quat = _origin(path, elem, where + " <inertial>")
        tensor = elem.find("inertia")
        if tensor is not None:
            v = {k: _floats(path, tensor, k, 1, (0.0,), where)[0] for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
            out.tensor = np.array([[v["ixx"], v["ixy"], v["ixz"]], [v["ixy"], v["iyy"], v["iyz"]],
                                   [v["ixz"], v["iyz"], v["izz"]]])
    return out


def read_urdf(path: str) -> Urdf:
    """Parse and check a URDF: links, geometry (mesh files must exist), inertials, joints and the tree."""
    path = os.path.abspath(os.path.expanduser(str(path)))
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as err:
        raise _err(path, f"not a valid XML file ({err})") from err
    except OSError as err:
        raise _err(path, f"could not read the file ({err})") from err
    if root.tag != "robot":
        raise _err(path, f"not a URDF: the root element is <{root.tag}>, expected <robot>")
    named = {}
    for mat in root.findall("material"):
        rgba = _rgba(path, mat, {}, f"material {mat.get('name', '')!r}")
        if rgba is not None:
            named[mat.get("name", "")] = rgba
    links: dict[str, UrdfLink] = {}
    for elem in root.findall("link"):
        name = elem.get("name")
        if not name:
            raise _err(path, "a <link> has no name")
        if name in links:
            raise _err(path, f"two links are named {name!r}")
        where = f"link {name!r}"
        link = UrdfLink(name, _inertial(path, elem, where))
        link.visuals = [_geometry(path, e, named, f"{where} visual {k}") for k, e in enumerate(elem.findall("visual"))]
        link.collisions = [_geometry(path, e, named, f"{where} collision {k}")
                           for k, e in enumerate(elem.findall("collision"))]
        links[name] = link
    if not links:
        raise _err(path, "the URDF has no <link>")
    joints: list[UrdfJoint] = []
    seen_child: dict[str, str] = {}
    for elem in root.findall("joint"):
        name = elem.get("name") or f"joint{len(joints)}"
        where = f"joint {name!r}"
        jtype = elem.get("type", "")
        if jtype not in JOINT_TYPES:
            raise _err(path, f"{where} has type {jtype!r}; supported: {', '.join(JOINT_TYPES)} (a user object "
                             "has no floating or planar joints: the task adds the free joint itself)")
        parent, child = elem.find("parent"), elem.find("child")
        if parent is None or child is None or not parent.get("link") or not child.get("link"):
            raise _err(path, f"{where} needs <parent link=...> and <child link=...>")
        parent, child = parent.get("link"), child.get("link")
        for role, link in (("parent", parent), ("child", child)):
            if link not in links:
                raise _err(path, f"{where}: its {role} link {link!r} is missing; links: {', '.join(links)}")
        if child in seen_child:
            raise _err(path, f"link {child!r} is the child of two joints ({seen_child[child]!r}, {name!r})")
        seen_child[child] = name
        pos, quat = _origin(path, elem, where)
        joint = UrdfJoint(name, jtype, parent, child, pos, quat)
        axis = elem.find("axis")
        if axis is not None:
            joint.axis = _floats(path, axis, "xyz", 3, (1.0, 0.0, 0.0), where)
        if jtype != "fixed" and np.linalg.norm(joint.axis) < 1e-9:
            raise _err(path, f"{where} has a zero axis")
        limit = elem.find("limit")
        if limit is not None:
            joint.lower = _floats(path, limit, "lower", 1, (0.0,), where)[0]
            joint.upper = _floats(path, limit, "upper", 1, (0.0,), where)[0]
        dynamics = elem.find("dynamics")
        if dynamics is not None:
            joint.damping = _floats(path, dynamics, "damping", 1, (0.0,), where)[0]
        joints.append(joint)
    urdf = Urdf(path, root.get("name", ""), links, joints)
    roots = urdf.roots()
    if len(roots) != 1:
        if not roots:
            raise _err(path, "the joints form a cycle (every link is some joint's child)")
        raise _err(path, f"the URDF has {len(roots)} root links ({', '.join(roots)}): a user object is one tree; "
                         "join the parts with fixed joints (or a revolute joint for a bottle's cap)")
    # every link reachable from the root (no cycle hides a link)
    reached, todo = set(), [roots[0]]
    while todo:
        n = todo.pop()
        reached.add(n)
        todo += [j.child for j in joints if j.parent == n and j.child not in reached]
    if len(reached) != len(links):
        raise _err(path, f"the joints form a cycle through {', '.join(sorted(set(links) - reached))}")
    return urdf


# -- building MjSpec bodies ------------------------------------------------------------------------------
def _inertia_ok(inertial: UrdfInertial) -> bool:
    """A complete inertial: positive mass, a symmetric positive tensor that satisfies the triangle inequality."""
    if inertial.mass is None or inertial.mass <= 0 or inertial.tensor is None:
        return False
    vals = np.linalg.eigvalsh(inertial.tensor)
    if vals.min() <= 0:
        return False
    a, b, c = np.sort(vals)
    return a + b >= c * (1.0 - 1e-6)


def _shape_volume(g: UrdfGeometry, verts: np.ndarray | None, closed: bool, vol: float) -> float:
    if g.kind == "box":
        return float(np.prod(g.size))
    if g.kind == "sphere":
        return 4.0 / 3.0 * math.pi * g.size[0] ** 3
    if g.kind == "cylinder":
        return math.pi * g.size[0] ** 2 * g.size[1]
    if g.kind == "capsule":
        return math.pi * g.size[0] ** 2 * (g.size[1] + 4.0 / 3.0 * g.size[0])
    if closed and vol > 0:
        return vol
    return float(np.prod(np.maximum(verts.max(axis=0) - verts.min(axis=0), 1e-9)))  # bounding box, open meshes


class _Builder:
    def __init__(self, urdf: Urdf, scale: float, density: float, rgba_default):
        self.urdf, self.scale, self.density, self.rgba_default = urdf, float(scale), density, rgba_default
        self.spec = mujoco.MjSpec()
        self.spec.compiler.degree = False
        self.meshes: dict[tuple, tuple[str, np.ndarray, bool, float]] = {}
        self.geom_names: set[str] = set()

    def mesh(self, g: UrdfGeometry, where: str) -> tuple[str, np.ndarray, bool, float]:
        key = (g.mesh, tuple(g.mesh_scale))
        if key in self.meshes:
            return self.meshes[key]
        path = self.urdf.path
        try:
            verts, faces = read_obj(g.mesh) if g.mesh.lower().endswith(".obj") else read_stl(g.mesh)
        except (OSError, UnicodeDecodeError) as err:
            raise _err(path, f"{where}: could not read the mesh {g.mesh} ({err})") from err
        except ValueError as err:
            raise _err(path, f"{where}: bad mesh ({err})") from err
        if len(faces) == 0 or not np.isfinite(verts).all():
            raise _err(path, f"{where}: the mesh {g.mesh} has no faces or non-finite vertices")
        verts = verts * (np.asarray(g.mesh_scale) * self.scale)
        if np.prod(g.mesh_scale) < 0:  # a mirroring scale turns the faces inside out
            faces = faces[:, ::-1]
        verts, faces = weld(verts, faces)
        if len(faces) == 0:
            raise _err(path, f"{where}: every face of the mesh {g.mesh} is degenerate")
        counts = edge_face_counts(faces)
        closed = bool(np.all(counts == 2))
        vol = abs(mesh_volume(verts, faces)) if closed else 0.0
        name = f"mesh{len(self.meshes)}"
        mesh = self.spec.add_mesh(name=name, uservert=verts.ravel().tolist(), userface=faces.ravel().tolist())
        if not closed:
            # MuJoCo collides a mesh as its convex hull; an open mesh gets its mass from that hull too
            mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_CONVEX
        self.meshes[key] = (name, verts, closed, vol)
        return self.meshes[key]

    def unique(self, name: str) -> str:
        out, k = name, 1
        while out in self.geom_names:
            out, k = f"{name}_{k}", k + 1
        self.geom_names.add(out)
        return out

    def add_link_geoms(self, body: mujoco.MjsBody, link: UrdfLink, pose, use_mass: bool) -> list:
        """Geoms of `link` on `body`, `pose` = the link frame in the body frame; returns the colliding geoms."""
        s = self.scale
        collisions = link.collisions or link.visuals
        drawn = [False] * len(collisions)
        colours: list = [None] * len(collisions)
        extra_visuals = []
        if link.collisions:
            for v in link.visuals:
                match = next((k for k, c in enumerate(collisions) if not drawn[k] and c.same_shape(v)), None)
                if match is None:
                    extra_visuals.append(v)
                else:
                    drawn[match], colours[match] = True, v.rgba
        if not link.visuals or not link.collisions:
            drawn = [True] * len(collisions)
            colours = [c.rgba for c in collisions]
        made, volumes = [], []
        for k, g in enumerate(collisions):
            geom, vol = self._geom(body, g, pose, f"{link.name}_collision{k}", f"link {link.name!r} collision {k}")
            geom.rgba = list(colours[k] or g.rgba or self.rgba_default)
            if not drawn[k]:
                geom.group = 3
            made.append(geom)
            volumes.append(vol)
        for k, g in enumerate(extra_visuals):
            geom, _ = self._geom(body, g, pose, f"{link.name}_visual{k}", f"link {link.name!r} visual {k}")
            geom.rgba = list(g.rgba or self.rgba_default)
            geom.contype, geom.conaffinity, geom.mass, geom.density = 0, 0, 0.0, 0.0
        mass = link.inertial.mass
        if not use_mass:
            for geom in made:
                geom.mass = 0.0
                geom.density = 0.0
        elif mass is not None and mass > 0 and made:
            total = sum(volumes)
            for geom, vol in zip(made, volumes):
                geom.mass = mass * s ** 3 * vol / total
        else:
            for geom in made:
                geom.density = self.density
        return made

    def _geom(self, body, g: UrdfGeometry, pose, name: str, where: str):
        s = self.scale
        pos, quat = compose(pose, (np.asarray(g.pos) * s, g.quat))
        kw = dict(name=self.unique(name), pos=list(pos), quat=list(quat))
        if g.kind == "mesh":
            mesh_name, verts, closed, vol = self.mesh(g, where)
            geom = body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh_name, **kw)
            return geom, _shape_volume(g, verts, closed, vol)
        size = [v * s for v in g.size]
        scaled = UrdfGeometry(g.kind, size=tuple(size))
        if g.kind == "box":
            geom = body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.5 * v for v in size], **kw)
        elif g.kind == "sphere":
            geom = body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[size[0], 0, 0], **kw)
        else:
            gtype = mujoco.mjtGeom.mjGEOM_CYLINDER if g.kind == "cylinder" else mujoco.mjtGeom.mjGEOM_CAPSULE
            geom = body.add_geom(type=gtype, size=[size[0], 0.5 * size[1], 0], **kw)
        return geom, _shape_volume(scaled, None, True, 0.0)


def urdf_to_spec(path: str, scale: float = 1.0, articulated: bool = False, density: float | None = None,
                 rgba_default=None) -> tuple[mujoco.MjSpec, Urdf, dict[str, str]]:
    """Build the URDF as an MjSpec; returns (spec, parsed URDF, {joint name: body name}).

    articulated=False: a rigid object. Every joint must be fixed; all geoms go on the spec's
    worldbody (in the root link's frame), ready to be attached to a task's object body.
    articulated=True: one body per group of links joined by fixed joints, under the worldbody (the
    root link's body has no joint); revolute / continuous joints become hinges, prismatic ones slides,
    each named after its URDF joint and placed in the body named after its child link.
    """
    urdf = read_urdf(path)
    builder = _Builder(urdf, scale, DEFAULT_DENSITY if density is None else density,
                       DEFAULT_RGBA if rgba_default is None else rgba_default)
    movable = urdf.movable_joints()
    if not articulated and movable:
        names = ", ".join(f"{j.name} ({j.type})" for j in movable)
        raise _err(urdf.path, f"the URDF has movable joints ({names}); this task needs one rigid object: make "
                              "them fixed (only bottle_cap takes a URDF with a revolute cap joint)")
    s = builder.scale
    root = urdf.roots()[0]
    # group links joined by fixed joints: every link's body and its pose in that body's frame
    group_of = {root: root}
    pose_in_group = {root: (np.zeros(3), np.array(IDENTITY_QUAT))}
    members: dict[str, list[str]] = {root: [root]}
    order = [root]
    todo = [root]
    joint_of_child = {j.child: j for j in urdf.joints}
    while todo:
        parent = todo.pop(0)
        for j in (j for j in urdf.joints if j.parent == parent):
            local = (np.asarray(j.pos) * s, np.asarray(j.quat))
            if j.type == "fixed":
                g = group_of[parent]
                group_of[j.child] = g
                pose_in_group[j.child] = compose(pose_in_group[parent], local)
                members[g].append(j.child)
            else:
                group_of[j.child] = j.child
                pose_in_group[j.child] = (np.zeros(3), np.array(IDENTITY_QUAT))
                members[j.child] = [j.child]
                order.append(j.child)
            todo.append(j.child)
    bodies: dict[str, mujoco.MjsBody] = {}
    joint_bodies: dict[str, str] = {}
    for g in order:
        links = [urdf.links[n] for n in members[g]]
        if not articulated:
            body = builder.spec.worldbody
        elif g == root:
            body = builder.spec.worldbody.add_body(name=g)
        else:
            j = joint_of_child[g]
            parent_group = group_of[j.parent]
            pos, quat = compose(pose_in_group[j.parent], (np.asarray(j.pos) * s, np.asarray(j.quat)))
            body = bodies[parent_group].add_body(name=g, pos=list(pos), quat=list(quat))
            axis = np.asarray(j.axis, dtype=float)
            axis = axis / np.linalg.norm(axis)
            jtype = mujoco.mjtJoint.mjJNT_SLIDE if j.type == "prismatic" else mujoco.mjtJoint.mjJNT_HINGE
            kw = dict(name=j.name, type=jtype, axis=list(axis), damping=max(0.0, j.damping))
            if j.type != "continuous" and j.upper > j.lower:
                lo, hi = (j.lower * s, j.upper * s) if j.type == "prismatic" else (j.lower, j.upper)
                kw.update(range=[lo, hi], limited=mujoco.mjtLimited.mjLIMITED_TRUE)
            body.add_joint(**kw)
            joint_bodies[j.name] = g
        bodies[g] = body
        explicit = articulated and len(links) == 1 and _inertia_ok(links[0].inertial)
        for link in links:
            builder.add_link_geoms(body, link, pose_in_group[link.name], use_mass=not explicit)
        if explicit:
            inertial = links[0].inertial
            vals, vecs = np.linalg.eigh(inertial.tensor)
            if np.linalg.det(vecs) < 0:
                vecs[:, 0] = -vecs[:, 0]
            body.explicitinertial = True
            body.mass = inertial.mass * s ** 3
            body.ipos = list(np.asarray(inertial.pos) * s)
            body.iquat = list(quat_mul(np.asarray(inertial.quat), mat_to_quat(vecs)))
            body.inertia = list(vals * s ** 5)
    return builder.spec, urdf, joint_bodies


__all__ = ["Urdf", "UrdfLink", "UrdfJoint", "UrdfGeometry", "UrdfInertial", "read_urdf", "urdf_to_spec",
           "rpy_to_quat", "compose", "invert", "quat_to_mat", "mat_to_quat", "resolve_mesh_path"]
