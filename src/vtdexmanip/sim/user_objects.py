"""User-supplied objects: a triangle mesh (.obj / .stl), an MJCF fragment (.xml) or a URDF (.urdf) as a
task's object.

`load_user_object` reads and checks the file once and returns a `UserObject`; the task then
calls `UserObject.add_geoms(body, prefix)` to put the object's geoms on its (free) object body.

Checks (each failure is a `ValueError` that names the file and says how to fix it):

* the file exists and has a supported extension (.obj, .stl ASCII or binary, .xml, .urdf);
* a mesh has faces, finite vertices, and is closed and manifold: after welding coincident
  vertices every edge belongs to exactly two triangles (MuJoCo collides a mesh as its convex
  hull, but its mass and inertia come from the enclosed volume, which needs a closed surface);
* an MJCF fragment compiles on its own, has at least one geom and no joints (it must be one
  rigid object); a URDF (read by `sim/urdf.py`, not MuJoCo's importer) has only fixed joints, and its
  links are merged into one rigid object;
* the object's largest extent after scaling lies in [5 mm, 0.5 m]; outside that range the file's
  units are almost certainly not metres, and the message suggests a scale factor.

Scale. `load_user_object("apple.obj@0.01")` (and `--object apple.obj@0.01` on the command line)
multiplies every length of the file by 0.01: a mesh's vertices, a fragment's positions and sizes, a
URDF's origins, primitive sizes and mesh vertices (after the URDF's own mesh `scale`). An explicit
`scale=` multiplies with the suffix. Explicit masses of fragments and URDFs scale with scale^3.

Run records. `object_files(spec)` lists the files an object is read from (the file and the meshes
it refers to), `resolve_object_specs` turns relative paths into absolute ones and
`file_hashes` / `check_file_hashes` record and check their sha256, so that a run can be resumed or
evaluated from anywhere and notices a changed file.

The mesh readers (`sim/meshes.py`) are small numpy parsers (no extra dependency). Mesh vertices are re-centred on
their bounding-box centre, so the object's body origin is the middle of its bounding box;
an MJCF fragment is shifted the same way when it is attached. Without an explicit mass, a mesh
gets the mass of its enclosed volume at `DEFAULT_DENSITY` and a fragment keeps its own masses.

Batching: user meshes mix in one env with one another (``--object a.obj --object b.obj``), and bottles
with bottles of as many links and meshes. Their models differ in MjData's layout (it holds the
bounding-volume nodes of every mesh, whose number depends on the face count), so the cpu back end
steps each layout group in a `mujoco.batch.Batch` of its own (`sim.batch.layout_groups`). A user object
and a task's procedural objects differ in their geoms too: those run in separate envs.

Names. An object is named after its file's stem; where two objects of one env share a stem
(``decomposed.obj`` in two folders), `distinct_names` adds the parent folders that tell them apart.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field

import mujoco
import numpy as np

from ..hashing import sha256_file
from .meshes import DEFAULT_DENSITY, DEFAULT_RGBA, edge_face_counts, mesh_volume, read_obj, read_stl, weld

MESH_EXTENSIONS = (".obj", ".stl")
MJCF_EXTENSIONS = (".xml",)
URDF_EXTENSIONS = (".urdf",)
USER_EXTENSIONS = MESH_EXTENSIONS + MJCF_EXTENSIONS + URDF_EXTENSIONS
MIN_EXTENT = 0.005  # m
MAX_EXTENT = 0.5  # m
TARGET_EXTENT = 0.08  # m, what a suggested scale aims for


@dataclass(frozen=True)
class UserObject:
    """A checked user object. Lengths in metres after scaling, mass in kg."""

    name: str
    path: str
    kind: str  # "mesh", "mjcf" or "urdf"
    scale: float
    mass: float
    rgba: tuple[float, float, float, float] | None
    bounds: tuple[tuple[float, float, float], tuple[float, float, float]]
    """(lo, hi) corners of the object's bounding box in its body frame (centred: lo = -hi)."""
    vertices: np.ndarray | None = field(default=None, compare=False, repr=False)
    """(V, 3) welded, scaled, centred vertices of a mesh; None for an MJCF fragment."""
    faces: np.ndarray | None = field(default=None, compare=False, repr=False)
    """(F, 3) triangle indices of a mesh; None for an MJCF fragment."""
    center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Bounding-box centre in the file's own (scaled) frame; the geometry is shifted by -center."""

    @property
    def half_extents(self) -> np.ndarray:
        return 0.5 * (np.asarray(self.bounds[1]) - np.asarray(self.bounds[0]))

    @property
    def extent(self) -> float:
        return float(2.0 * self.half_extents.max())

    def add_geoms(self, body: mujoco.MjsBody, name_prefix: str, **geom_kwargs) -> list[str]:
        """Add this object's geoms to `body` (of any spec); returns the new geoms' names.

        The geometry is built in a small spec of its own and attached to `body` through a frame,
        which copies mesh assets into `body`'s spec (with `name_prefix`), so the caller does not
        need the owning spec. `geom_kwargs` (e.g. friction, condim, contype) are set on every geom.
        """
        if self.kind == "mesh":
            child = mujoco.MjSpec()
            child.add_mesh(name="mesh", uservert=self.vertices.astype(float).ravel().tolist(),
                           userface=self.faces.astype(int).ravel().tolist())
            frame = child.worldbody.add_frame()
            geom = child.worldbody.add_geom(name="mesh", type=mujoco.mjtGeom.mjGEOM_MESH, meshname="mesh",
                                            mass=self.mass, rgba=list(self.rgba or DEFAULT_RGBA))
            geom.set_frame(frame)
            geoms = [geom]
        else:
            child, geoms = _fragment_spec(self.path, self.scale)
            _set_fragment_mass(self.path, child, geoms, self.mass)
            frame = _gather_in_frame(child, [-c for c in self.center])
            if self.rgba is not None:
                for geom in geoms:
                    geom.rgba = list(self.rgba)
        for geom in geoms:
            visual_only = geom.contype == 0 and geom.conaffinity == 0
            for key, value in geom_kwargs.items():
                if visual_only and key in ("contype", "conaffinity"):
                    continue  # a geom the file made visual-only stays visual-only
                setattr(geom, key, value)
        names = [geom.name for geom in geoms]
        body.attach_frame(frame, name_prefix, "")
        return [name_prefix + n for n in names]


# -- object specs: PATH[@SCALE] -----------------------------------------------------------------------
def split_object_spec(spec: str) -> tuple[str, float | None]:
    """'apple.obj@0.01' -> ('apple.obj', 0.01); 'apple.obj' -> ('apple.obj', None).

    A path that itself contains '@' works as long as the part after the last '@' is not a number."""
    spec = str(spec)
    head, sep, tail = spec.rpartition("@")
    if sep and head:
        try:
            value = float(tail)
        except ValueError:
            if not os.path.isfile(os.path.expanduser(spec)) and os.path.isfile(os.path.expanduser(head)):
                raise ValueError(f"user object {spec}: the scale after '@' must be a number, got {tail!r} "
                                 "(e.g. apple.obj@0.01)") from None
            return spec, None
        return head, value
    return spec, None


def is_user_object_spec(name: str) -> bool:
    """Whether an object name is a user file (PATH or PATH@SCALE with a supported extension)."""
    return split_object_spec(name)[0].lower().endswith(USER_EXTENSIONS)


def with_scale(spec: str, scale: float) -> str:
    """`spec` with `@scale` appended unless it is a built-in name or already has a scale."""
    if not is_user_object_spec(spec) or split_object_spec(spec)[1] is not None:
        return spec
    return f"{spec}@{scale:g}"


def distinct_names(objects: list) -> list:
    """`objects` with every name unique, for tables and logs. A user object (one with a ``path``: mesh,
    fragment, URDF or bottle) whose name (its file stem) another object also has is named after the fewest
    parent folders that tell the different files apart (``003_cracker_box/decomposed``), then also by its
    scale where one file comes at several (``fruit/apple@0.04``), and last by a number (``fruit/apple#2``,
    the same file twice). Built-in names and names that are unique already stay as they are."""
    names = [o.name for o in objects]
    if len(set(names)) == len(names):
        return list(objects)
    is_user = [hasattr(o, "path") for o in objects]
    new = list(names)
    for name in {n for n in names if names.count(n) > 1}:
        members = [i for i, n in enumerate(names) if n == name and is_user[i]]
        if not members:
            continue
        folders = {i: [p for p in os.path.dirname(os.path.abspath(objects[i].path)).split(os.sep) if p]
                   for i in members}
        files = len({os.path.abspath(objects[i].path) for i in members})

        def labels(depth: int) -> dict[int, str]:
            return {i: "/".join(folders[i][max(0, len(folders[i]) - depth):] + [name]) for i in members}

        depth, deepest = 1, max(len(f) for f in folders.values())
        while depth < deepest and len(set(labels(depth).values())) < files:
            depth += 1
        label = labels(depth)
        for i in members:
            same = [j for j in members if label[j] == label[i]]
            new[i] = label[i] + (f"@{objects[i].scale:g}" if len({objects[j].scale for j in same}) > 1 else "")
    counts: dict[str, int] = {}
    numbered = list(new)
    for i, n in enumerate(new):  # what still clashes (the same file at the same scale twice): a number
        if is_user[i] and new.count(n) > 1:
            counts[n] = counts.get(n, 0) + 1
            numbered[i] = f"{n}#{counts[n]}"
    return [dataclasses.replace(o, name=n) if n != o.name else o for o, n in zip(objects, numbered)]


def resolve_object_specs(objects) -> tuple[str, ...] | None:
    """User paths made absolute (their @SCALE kept); built-in object names unchanged."""
    if not objects:
        return None if objects is None else tuple(objects)
    out = []
    for spec in objects:
        if is_user_object_spec(spec):
            path, scale = split_object_spec(spec)
            path = os.path.abspath(os.path.expanduser(path))
            spec = path if scale is None else f"{path}@{scale:g}"
        out.append(spec)
    return tuple(out)


def object_files(spec: str) -> list[str]:
    """Absolute paths of the files a user object is read from: the file itself, then the mesh (and
    texture) files an MJCF fragment or URDF refers to. Built-in names give []."""
    if not is_user_object_spec(spec):
        return []
    path = os.path.abspath(os.path.expanduser(split_object_spec(spec)[0]))
    files = [path]
    if not os.path.isfile(path):
        return files
    ext = os.path.splitext(path)[1].lower()
    if ext in URDF_EXTENSIONS:
        from .urdf import read_urdf

        files += read_urdf(path).mesh_files
    elif ext in MJCF_EXTENSIONS:
        try:
            spec_ = mujoco.MjSpec.from_file(path)
        except Exception:  # reported properly when the object is loaded
            return files
        base = os.path.dirname(path)
        for items, attr in ((spec_.meshes, "meshdir"), (spec_.textures, "texturedir")):
            folder = getattr(spec_, attr) or ""
            for item in items:
                if item.file:
                    f = item.file if os.path.isabs(item.file) else os.path.normpath(os.path.join(base, folder, item.file))
                    files.append(f)
    return list(dict.fromkeys(files))


def file_hashes(objects) -> dict[str, str]:
    """{absolute file: sha256} of every file of the user objects in `objects` (built-in names are skipped)."""
    out = {}
    for spec in objects or ():
        for f in object_files(spec):
            if f not in out:
                if not os.path.isfile(f):
                    raise ValueError(f"user object {split_object_spec(spec)[0]}: file {f} not found")
                out[f] = sha256_file(f)
    return out


def check_file_hashes(recorded: dict[str, str] | None, context: str) -> None:
    """Raise a ValueError naming every recorded file that is missing or whose sha256 changed."""
    problems = []
    for f, digest in (recorded or {}).items():
        if not os.path.isfile(f):
            problems.append(f"{f} is missing")
        elif sha256_file(f) != digest:
            problems.append(f"{f} changed since training (sha256 {digest[:12]}... recorded)")
    if problems:
        raise ValueError(f"{context}: the run's user object files differ from training: {'; '.join(problems)}; "
                         "restore the files, or name the objects to use with --object (eval / view)")


# -- loading ---------------------------------------------------------------------------------------
def load_user_object(path: str, scale: float | None = None, mass: float | None = None,
                     rgba: tuple[float, float, float, float] | None = None) -> UserObject:
    """Read and check a user object file (PATH or PATH@SCALE); see the module docstring for the checks."""
    path, spec_scale = split_object_spec(path)
    scale = (1.0 if scale is None else scale) * (1.0 if spec_scale is None else spec_scale)
    path = os.path.abspath(os.path.expanduser(str(path)))
    if not os.path.isfile(path):
        raise ValueError(f"user object {path}: file not found; pass the path of an existing .obj, .stl, .xml "
                         "or .urdf file")
    ext = os.path.splitext(path)[1].lower()
    if ext not in USER_EXTENSIONS:
        raise ValueError(f"user object {path}: unsupported file type {ext or '(none)'!r}; export it as a "
                         "triangle mesh (.obj or .stl), or write an MJCF fragment (.xml) or a URDF (.urdf)")
    if not (isinstance(scale, (int, float)) and math.isfinite(scale) and scale > 0):
        raise ValueError(f"user object {path}: scale must be a positive number, got {scale!r}")
    if mass is not None and not (math.isfinite(mass) and mass > 0):
        raise ValueError(f"user object {path}: mass must be a positive number of kg, got {mass!r}")
    if rgba is not None:
        rgba = tuple(float(c) for c in rgba)
        if len(rgba) != 4:
            raise ValueError(f"user object {path}: rgba needs 4 values, got {rgba!r}")
    name = os.path.splitext(os.path.basename(path))[0]
    if ext in MESH_EXTENSIONS:
        return _load_mesh(path, name, float(scale), mass, rgba)
    return _load_fragment(path, name, float(scale), mass, rgba)


def _load_mesh(path, name, scale, mass, rgba) -> UserObject:
    try:
        verts, faces = read_obj(path) if path.lower().endswith(".obj") else read_stl(path)
    except (OSError, UnicodeDecodeError) as err:
        raise ValueError(f"user object {path}: could not read the file ({err}); re-export it as a text OBJ "
                         "or an ASCII/binary STL") from err
    if len(faces) == 0:
        raise ValueError(f"user object {path}: the mesh has no faces (empty file or only points/lines); "
                         "export a closed triangle mesh with its faces")
    if not np.isfinite(verts).all():
        raise ValueError(f"user object {path}: the mesh has non-finite vertex coordinates (NaN or inf); "
                         "repair or re-export the mesh")
    verts = verts * scale
    verts, faces = weld(verts, faces)
    if len(faces) == 0:
        raise ValueError(f"user object {path}: every face of the mesh is degenerate (zero area); "
                         "export a closed triangle mesh")
    _check_size(path, verts.max(axis=0) - verts.min(axis=0), scale)
    _check_closed(path, faces)
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    center = 0.5 * (lo + hi)
    verts = verts - center
    volume = abs(mesh_volume(verts, faces))
    if volume <= 0:
        raise ValueError(f"user object {path}: the mesh encloses no volume (it is flat); "
                         "export a solid, closed mesh")
    if mass is None:
        mass = DEFAULT_DENSITY * volume
    half = 0.5 * (hi - lo)
    return UserObject(name=name, path=path, kind="mesh", scale=scale, mass=float(mass), rgba=rgba,
                      bounds=(_floats(-half), _floats(half)), vertices=verts, faces=faces, center=_floats(center))


def _load_fragment(path, name, scale, mass, rgba) -> UserObject:
    spec, geoms = _fragment_spec(path, scale)
    kind = "urdf" if path.lower().endswith(URDF_EXTENSIONS) else "mjcf"
    model = _rigid_model(path, spec.copy())
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    lo, hi = _geom_bounds(model, data)
    _check_size(path, hi - lo, scale)
    own_mass = float(model.body_subtreemass[1])
    if mass is None:
        if own_mass <= 0:
            raise ValueError(f"user object {path}: the fragment has no mass; give its geoms a mass or density, "
                             "or pass mass=")
        mass = own_mass
    center = 0.5 * (lo + hi)
    half = 0.5 * (hi - lo)
    return UserObject(name=name, path=path, kind=kind, scale=scale, mass=float(mass), rgba=rgba,
                      bounds=(_floats(-half), _floats(half)), center=_floats(center))


def _floats(v) -> tuple[float, ...]:
    return tuple(float(x) for x in v)


def _check_closed(path: str, faces: np.ndarray) -> None:
    counts = edge_face_counts(faces)
    open_edges = int((counts == 1).sum())
    shared = int((counts > 2).sum())
    if open_edges or shared:
        what = []
        if open_edges:
            what.append(f"{open_edges} edge(s) belong to only one face (holes)")
        if shared:
            what.append(f"{shared} edge(s) are shared by more than two faces")
        raise ValueError(f"user object {path}: the mesh is not closed and manifold: {' and '.join(what)}; "
                         "repair it (fill holes, merge duplicate vertices, remove internal faces, e.g. with "
                         "Blender's 3D-Print toolbox or MeshLab) and export it again")


def _check_size(path: str, extent: np.ndarray, scale: float) -> None:
    largest = float(np.max(extent))
    if MIN_EXTENT <= largest <= MAX_EXTENT:
        return
    if largest <= 0:
        raise ValueError(f"user object {path}: the object has zero size; export a solid object")
    suggest = scale * 10.0 ** round(math.log10(TARGET_EXTENT / largest))
    raise ValueError(
        f"user object {path}: its largest extent is {_length(largest)} after scale {scale:g}, outside the "
        f"allowed {MIN_EXTENT * 1000:g} mm - {MAX_EXTENT:g} m (the file's units are probably not metres); "
        f"load it with a scale of {suggest:g}, which makes it {_length(largest * suggest / scale)}: "
        f"--object {path}@{suggest:g} (or `vtdex train --object-scale {suggest:g}`, or scale= in Python)")


def _length(x: float) -> str:
    return f"{x * 1000:.3g} mm" if x < 0.1 else f"{x:.3g} m"


# -- MJCF fragments ------------------------------------------------------------------------------------
def _fragment_spec(path: str, scale: float, allow_joints: bool = False) -> tuple[mujoco.MjSpec, list]:
    """The fragment (or rigid URDF) as a spec, scaled, with absolute asset paths and named geoms.

    allow_joints: keep the fragment's joints (and scale their positions); used for bottles."""
    if path.lower().endswith(URDF_EXTENSIONS):
        from .urdf import urdf_to_spec

        spec, _, _ = urdf_to_spec(path, scale, articulated=allow_joints)
        geoms = list(spec.geoms)
        if not geoms:
            raise ValueError(f"user object {path}: the URDF's links have no <visual> or <collision> geometry")
        return spec, geoms
    try:
        spec = mujoco.MjSpec.from_file(path)
    except Exception as err:  # MuJoCo raises ValueError with the XML error
        raise ValueError(f"user object {path}: not a valid MJCF file ({err}); an object fragment is "
                         "<mujoco><worldbody> with geoms (and optionally rigid bodies) </worldbody></mujoco>") from err
    base = os.path.dirname(path)
    for items, attr in ((spec.meshes, "meshdir"), (spec.textures, "texturedir")):
        folder = getattr(spec, attr) or ""
        for item in items:
            if item.file and not os.path.isabs(item.file):
                item.file = os.path.normpath(os.path.join(base, folder, item.file))
    spec.meshdir = ""
    spec.texturedir = ""
    if spec.joints and not allow_joints:
        joints = ", ".join(j.name or "?" for j in spec.joints)
        raise ValueError(f"user object {path}: the fragment has joints ({joints}); a user object must be one "
                         "rigid object: remove the joints (the task adds a free joint)")
    geoms = list(spec.geoms)
    if not geoms:
        raise ValueError(f"user object {path}: the fragment has no geoms; put the object's geoms in its <worldbody>")
    for k, geom in enumerate(geoms):
        if not geom.name:
            geom.name = f"geom{k}"
    if scale != 1.0:
        for body in spec.bodies:
            if body is not spec.worldbody:
                body.pos = np.asarray(body.pos) * scale
                if body.explicitinertial:
                    body.ipos = np.asarray(body.ipos) * scale
                    body.mass = body.mass * scale ** 3
                    body.inertia = np.asarray(body.inertia) * scale ** 5
        for frame in spec.frames:
            frame.pos = np.asarray(frame.pos) * scale
        for joint in spec.joints:
            joint.pos = np.asarray(joint.pos) * scale
            if joint.type == mujoco.mjtJoint.mjJNT_SLIDE:
                joint.range = np.asarray(joint.range) * scale
        for geom in geoms:
            geom.pos = np.asarray(geom.pos) * scale
            if not np.isnan(geom.fromto[0]):
                geom.fromto = np.asarray(geom.fromto) * scale
            if geom.type != mujoco.mjtGeom.mjGEOM_MESH:
                geom.size = np.asarray(geom.size) * scale
            if not np.isnan(geom.mass):
                geom.mass = geom.mass * scale ** 3
        for site in spec.sites:
            site.pos = np.asarray(site.pos) * scale
            site.size = np.asarray(site.size) * scale
        for mesh in spec.meshes:
            mesh.scale = np.asarray(mesh.scale) * scale
    return spec, geoms


def _gather_in_frame(spec: mujoco.MjSpec, pos, quat=(1.0, 0.0, 0.0, 0.0)) -> mujoco.MjsFrame:
    """Put everything at the top of the fragment's worldbody into one new frame at `pos`, `quat`."""
    frame = spec.worldbody.add_frame(pos=list(pos), quat=list(quat))
    for item in list(spec.worldbody.geoms) + list(spec.worldbody.bodies) + list(spec.worldbody.frames):
        if item is frame or item.frame is not None:
            continue  # inside a fragment frame, which itself moves with `frame`
        item.set_frame(frame)
    return frame


def _rigid_model(path: str, spec: mujoco.MjSpec) -> mujoco.MjModel:
    """The fragment compiled as one body (its worldbody geoms count towards the mass)."""
    wrapper = mujoco.MjSpec()
    root = wrapper.worldbody.add_body(name="root")
    root.attach_frame(_gather_in_frame(spec, [0, 0, 0]), "fragment_", "")
    return _compile_fragment(path, wrapper)


def _set_fragment_mass(path: str, spec: mujoco.MjSpec, geoms: list, mass: float) -> None:
    """Scale the fragment's densities / masses so that its total mass is `mass`."""
    own = float(_rigid_model(path, spec.copy()).body_subtreemass[1])
    if own <= 0:
        raise ValueError(f"user object {path}: the fragment has no mass to rescale; give its geoms a density")
    k = mass / own
    if abs(k - 1.0) < 1e-12:
        return
    for geom in geoms:
        if np.isnan(geom.mass):
            geom.density = geom.density * k
        else:
            geom.mass = geom.mass * k
    for body in spec.bodies:
        if body is not spec.worldbody and body.explicitinertial:
            body.mass = body.mass * k
            body.inertia = np.asarray(body.inertia) * k


def _compile_fragment(path: str, spec: mujoco.MjSpec) -> mujoco.MjModel:
    try:
        return spec.compile()
    except Exception as err:
        raise ValueError(f"user object {path}: the fragment does not compile ({err}); fix the MJCF "
                         "(missing mesh files are looked up relative to the fragment's folder)") from err


def _geom_bounds(model: mujoco.MjModel, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for g in range(model.ngeom):
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE:
            continue
        rot = data.geom_xmat[g].reshape(3, 3)
        center = data.geom_xpos[g] + rot @ model.geom_aabb[g, :3]
        half = np.abs(rot) @ model.geom_aabb[g, 3:]
        lo, hi = np.minimum(lo, center - half), np.maximum(hi, center + half)
    return lo, hi


__all__ = ["UserObject", "load_user_object", "read_obj", "read_stl", "weld", "edge_face_counts", "mesh_volume",
           "split_object_spec", "is_user_object_spec", "with_scale", "resolve_object_specs", "object_files",
           "file_hashes", "check_file_hashes", "sha256_file", "DEFAULT_DENSITY", "MIN_EXTENT", "MAX_EXTENT",
           "USER_EXTENSIONS"]
