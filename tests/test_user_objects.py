import os
import struct

import mujoco
import numpy as np
import pytest

from vtdexmanip.sim.meshes import edge_face_counts, mesh_volume, read_obj, read_stl
from vtdexmanip.sim.user_objects import load_user_object

CORNERS = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float)
QUADS = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]  # outward


def triangles(quads):
    return [t for q in quads for t in ([q[0], q[1], q[2]], [q[0], q[2], q[3]])]


def write_obj(path, edge=0.05, quads=QUADS, verts=None):
    verts = CORNERS * edge if verts is None else verts
    with open(path, "w") as fh:
        fh.write("# cube\no cube\n")
        for v in verts:
            fh.write(f"v {v[0]} {v[1]} {v[2]}\n")
        fh.write("vn 0 0 1\n")
        for q in quads:
            fh.write("f " + " ".join(f"{i + 1}//1" for i in q) + "\n")
    return str(path)


def write_stl_binary(path, edge=0.05):
    tris = triangles(QUADS)
    with open(path, "wb") as fh:
        fh.write(b"solid but actually binary".ljust(80, b" "))
        fh.write(struct.pack("<I", len(tris)))
        for t in tris:
            fh.write(struct.pack("<3f", 0, 0, 0) + struct.pack("<9f", *(CORNERS[t] * edge).ravel()) + b"\0\0")
    return str(path)


def write_stl_ascii(path, edge=0.05):
    with open(path, "w") as fh:
        fh.write("solid cube\n")
        for t in triangles(QUADS):
            fh.write("  facet normal 0 0 0\n    outer loop\n")
            for i in t:
                fh.write("      vertex {} {} {}\n".format(*(CORNERS[i] * edge)))
            fh.write("    endloop\n  endfacet\n")
        fh.write("endsolid cube\n")
    return str(path)


def compile_with(obj):
    spec = mujoco.MjSpec()
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[1, 1, 0.1])
    body = spec.worldbody.add_body(name="object", pos=[0, 0, 0.2])
    body.add_freejoint(name="object_joint")
    names = obj.add_geoms(body, "object_", friction=[0.8, 0.005, 0.0001])
    model = spec.compile()
    return model, names


@pytest.mark.parametrize("writer,name", [(write_obj, "cube.obj"), (write_stl_binary, "cube.stl"),
                                         (write_stl_ascii, "cube_ascii.stl")])
def test_cube_loads_and_compiles(tmp_path, writer, name):
    path = writer(tmp_path / name)
    obj = load_user_object(path)
    assert obj.kind == "mesh" and obj.name == name.rsplit(".", 1)[0]
    assert len(obj.vertices) == 8 and len(obj.faces) == 12  # welded
    np.testing.assert_allclose(obj.bounds[1], [0.025] * 3, atol=1e-7)
    np.testing.assert_allclose(obj.mass, 500.0 * 0.05 ** 3, rtol=1e-5)  # default density
    model, names = compile_with(obj)
    assert names == ["object_mesh"] and model.geom("object_mesh").type == mujoco.mjtGeom.mjGEOM_MESH
    np.testing.assert_allclose(model.body("object").mass, obj.mass, rtol=1e-6)
    np.testing.assert_allclose(model.geom("object_mesh").friction[0], 0.8)
    data = mujoco.MjData(model)
    for _ in range(200):  # it falls onto the plane and rests with its centre 2.5 cm up
        mujoco.mj_step(model, data)
    assert abs(data.body("object").xpos[2] - 0.025) < 0.003


def test_scale_mass_and_rgba(tmp_path):
    path = write_obj(tmp_path / "cube.obj", edge=50.0)  # millimetres
    obj = load_user_object(path, scale=0.001, mass=0.3, rgba=(1, 0, 0, 1))
    assert obj.extent == pytest.approx(0.05) and obj.mass == 0.3
    model, _ = compile_with(obj)
    assert model.body("object").mass == pytest.approx(0.3)
    assert model.geom("object_mesh").rgba.tolist() == [1, 0, 0, 1]


def test_mjcf_fragment(tmp_path):
    stl = write_stl_binary(tmp_path / "part.stl", edge=0.03)
    frag = tmp_path / "toy.xml"
    frag.write_text(f"""<mujoco><asset><mesh name="m" file="{stl.rsplit('/', 1)[1]}"/></asset><worldbody>
        <geom type="box" size="0.03 0.02 0.01" pos="0.05 0 0.01"/>
        <geom type="mesh" mesh="m" pos="0 0 0"/>
        <body pos="0 0.04 0.01"><geom type="sphere" size="0.01"/></body>
        </worldbody></mujoco>""")
    obj = load_user_object(str(frag), mass=0.25)
    assert obj.kind == "mjcf"
    model, names = compile_with(obj)
    assert len(names) == 3
    np.testing.assert_allclose(model.body_subtreemass[model.body("object").id], 0.25, rtol=1e-6)
    # the bounding box is centred on the body origin
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for g in names:
        gid = model.geom(g).id
        rot = data.geom_xmat[gid].reshape(3, 3)
        c = data.geom_xpos[gid] + rot @ model.geom_aabb[gid, :3]
        h = np.abs(rot) @ model.geom_aabb[gid, 3:]
        lo, hi = np.minimum(lo, c - h), np.maximum(hi, c + h)
    np.testing.assert_allclose(0.5 * (lo + hi), data.body("object").xpos, atol=1e-6)
    frag.write_text('<mujoco><worldbody><body><joint type="hinge"/><geom size="0.02"/></body></worldbody></mujoco>')
    with pytest.raises(ValueError, match=r"toy\.xml.*joints"):
        load_user_object(str(frag))


def test_readers_and_mesh_helpers(tmp_path):
    v, f = read_obj(write_obj(tmp_path / "c.obj"))
    assert v.shape == (8, 3) and f.shape == (12, 3)
    np.testing.assert_allclose(mesh_volume(v, f), 0.05 ** 3)
    assert set(edge_face_counts(f).tolist()) == {2}
    v2, f2 = read_stl(write_stl_ascii(tmp_path / "c.stl"))
    assert v2.shape == (36, 3) and f2.shape == (12, 3)


@pytest.mark.parametrize("case,pattern", [
    ("open", r"not closed.*only one face.*repair"),
    ("nonmanifold", r"more than two faces"),
    ("empty", r"no faces"),
    ("huge", r"10 m after scale 1.*scale.*0\.01"),
    ("tiny", r"1 mm after scale 1.*scale.*100"),
    ("nan", r"non-finite"),
])
def test_bad_meshes_fail_naming_the_file(tmp_path, case, pattern):
    path = tmp_path / f"bad_{case}.obj"
    if case == "open":
        write_obj(path, quads=QUADS[:-1])
    elif case == "nonmanifold":
        # a second cube sharing one edge with the first: that edge belongs to four faces
        verts = np.concatenate([CORNERS, CORNERS + [1, 1, 0]]) * 0.05
        quads = QUADS + [[i + 8 for i in q] for q in QUADS]
        write_obj(path, quads=quads, verts=verts)
    elif case == "empty":
        path.write_text("")
    elif case == "huge":
        write_obj(path, edge=10.0)
    elif case == "tiny":
        write_obj(path, edge=0.001)
    elif case == "nan":
        verts = CORNERS * 0.05
        verts[3, 1] = np.nan
        write_obj(path, verts=verts)
    with pytest.raises(ValueError, match=pattern) as err:
        load_user_object(str(path))
    assert str(path) in str(err.value)


def test_missing_file_and_bad_extension(tmp_path):
    with pytest.raises(ValueError, match=r"nope\.obj: file not found"):
        load_user_object(str(tmp_path / "nope.obj"))
    (tmp_path / "cube.ply").write_text("ply")
    with pytest.raises(ValueError, match=r"cube\.ply: unsupported file type '\.ply'.*\.obj or \.stl"):
        load_user_object(str(tmp_path / "cube.ply"))
    (tmp_path / "empty.stl").write_bytes(b"")
    with pytest.raises(ValueError, match=r"empty\.stl: the mesh has no faces"):
        load_user_object(str(tmp_path / "empty.stl"))


# -- scale, URDF, run records ---------------------------------------------------------------------------
def write_cylinder_obj(path, radius, height, z0=0.0, n=24):
    """A closed cylinder (axis z, from z0 to z0 + height) as an OBJ; outward triangles."""
    lines = []
    for z in (z0, z0 + height):
        lines += [f"v {radius * np.cos(2 * np.pi * k / n):.6f} {radius * np.sin(2 * np.pi * k / n):.6f} {z}"
                  for k in range(n)]
    lines += [f"v 0 0 {z0}", f"v 0 0 {z0 + height}"]
    bottom, top = 2 * n + 1, 2 * n + 2
    for k in range(n):
        i, j = k + 1, (k + 1) % n + 1
        lines += [f"f {i} {j} {j + n}", f"f {i} {j + n} {i + n}", f"f {bottom} {j} {i}", f"f {top} {i + n} {j + n}"]
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    return str(path)


def test_scale_suffix_and_size_message_names_the_option(tmp_path):
    from vtdexmanip.sim.user_objects import is_user_object_spec, split_object_spec, with_scale

    path = write_obj(tmp_path / "cube_mm.obj", edge=50.0)
    obj = load_user_object(f"{path}@0.001")
    assert obj.extent == pytest.approx(0.05) and obj.scale == pytest.approx(0.001)
    assert load_user_object(f"{path}@0.01", scale=0.1).extent == pytest.approx(0.05)  # the two multiply
    assert split_object_spec("a/b.obj@0.04") == ("a/b.obj", 0.04) and split_object_spec("b.obj") == ("b.obj", None)
    assert is_user_object_spec("x.urdf@2") and not is_user_object_spec("water_500ml")
    assert with_scale("b.obj", 0.5) == "b.obj@0.5" and with_scale("b.obj@2", 0.5) == "b.obj@2"
    assert with_scale("water_500ml", 0.5) == "water_500ml"
    with pytest.raises(ValueError) as err:
        load_user_object(path)  # 5 cm in "metres": 50 m
    assert f"--object {path}@0.001" in str(err.value) and "--scale " not in str(err.value)
    with pytest.raises(ValueError, match=r"scale after '@' must be a number"):
        load_user_object(f"{path}@big")


URDF_RIGID = """<robot name="toy">
  <material name="blue"><color rgba="0 0 1 1"/></material>
  <link name="base">
    <inertial><origin xyz="0 0 0"/></inertial>
    <mass value="0.2"/>
    <visual><geometry><mesh filename="{mesh}" scale="0.01 0.01 0.01"/></geometry><material name="blue"/></visual>
    <collision><geometry><mesh filename="{mesh}" scale="0.01 0.01 0.01"/></geometry></collision>
  </link>
  <link name="handle">
    <inertial><mass value="0.05"/><inertia ixx="1e-5" iyy="1e-5" izz="1e-5" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.01"/><geometry><sphere radius="0.012"/></geometry></visual>
    <collision><origin xyz="0 0 0" rpy="0 1.5707963 0"/><geometry><cylinder radius="0.01" length="0.04"/></geometry></collision>
  </link>
  <joint name="weld" type="fixed"><parent link="base"/><child link="handle"/><origin xyz="0.03 0 0.05"/></joint>
</robot>
"""


def test_urdf_rigid_object(tmp_path):
    write_cylinder_obj(tmp_path / "can_cm.obj", 3.0, 8.0)  # a can, in cm
    urdf = tmp_path / "toy.urdf"
    urdf.write_text(URDF_RIGID.format(mesh="can_cm.obj"))
    obj = load_user_object(str(urdf))
    assert obj.kind == "urdf" and obj.mass == pytest.approx(0.25)  # the misplaced <mass> counts
    hi = np.asarray(obj.bounds[1])
    # the can (x -3..3 cm, z 0..8 cm) and the handle cylinder sticking out to x = 5 cm
    np.testing.assert_allclose(hi, [0.04, 0.03, 0.04], atol=1e-6)
    np.testing.assert_allclose(obj.center, [0.01, 0.0, 0.04], atol=1e-6)
    model, names = compile_with(obj)
    np.testing.assert_allclose(model.body_subtreemass[model.body("object").id], 0.25, rtol=1e-6)
    geoms = {n: model.geom(n) for n in names}
    assert geoms["object_base_collision0"].rgba.tolist() == [0, 0, 1, 1]  # drawn with the visual's colour
    assert geoms["object_handle_collision0"].group == 3  # a collision shape not drawn (the visual differs)
    visual = geoms["object_handle_visual0"]
    assert visual.contype == 0 and visual.conaffinity == 0 and visual.type == mujoco.mjtGeom.mjGEOM_SPHERE
    assert geoms["object_base_collision0"].contype == 1 and geoms["object_handle_collision0"].contype == 1
    # rpy turned the cylinder's axis onto x
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    np.testing.assert_allclose(data.geom_xmat[geoms["object_handle_collision0"].id].reshape(3, 3)[:, 2], [1, 0, 0],
                               atol=1e-6)
    big = load_user_object(f"{urdf}@2")
    assert big.extent == pytest.approx(2 * obj.extent) and big.mass == pytest.approx(8 * obj.mass)
    # a free-object task builds with it
    from vtdexmanip.tasks.base import EnvConfig, VTDexEnv
    from vtdexmanip.tasks.table_reorient import TableReorientTask

    env = VTDexEnv(TableReorientTask(), EnvConfig(num_envs=1, nthread=1, objects=(str(urdf),)))
    env.reset(seed=0)
    env.step(np.zeros((1, env.num_actions)))
    assert env.objects[0].name == "toy" and env.unstable_resets == 0


def test_rpy_matches_fixed_axis_rotations():
    from vtdexmanip.sim.urdf import quat_to_mat, rpy_to_quat

    def rx(a):
        return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])

    def ry(a):
        return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])

    def rz(a):
        return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])

    r, p, y = 0.3, -1.1, 2.0
    np.testing.assert_allclose(quat_to_mat(rpy_to_quat([r, p, y])), rz(y) @ ry(p) @ rx(r), atol=1e-12)


@pytest.mark.parametrize("case,pattern", [
    ("missing_mesh", r"link 'base' visual 0: mesh file 'nothere\.obj' not found"),
    ("dae", r"'m\.dae': only OBJ and STL meshes are supported"),
    ("movable", r"movable joints \(spin \(revolute\)\).*rigid object"),
    ("two_roots", r"2 root links \(base, loose\)"),
    ("not_urdf", r"not a URDF: the root element is <mujoco>"),
    ("bad_parent", r"joint 'weld': its parent link 'ghost' is missing"),
])
def test_urdf_errors_name_the_problem(tmp_path, case, pattern):
    write_cylinder_obj(tmp_path / "can_cm.obj", 3.0, 8.0)
    text = URDF_RIGID.format(mesh="can_cm.obj")
    if case == "missing_mesh":
        text = text.replace('<visual><geometry><mesh filename="can_cm.obj"', '<visual><geometry><mesh filename="nothere.obj"')
    elif case == "dae":
        text = text.replace("can_cm.obj", "m.dae")
    elif case == "movable":
        text = text.replace('name="weld" type="fixed"', 'name="spin" type="revolute"')
    elif case == "two_roots":
        text = text.replace("</robot>", '<link name="loose"><visual><geometry><box size="0.01 0.01 0.01"/>'
                                        "</geometry></visual></link></robot>")
    elif case == "not_urdf":
        text = "<mujoco/>"
    elif case == "bad_parent":
        text = text.replace('<parent link="base"/>', '<parent link="ghost"/>')
    path = tmp_path / "toy.urdf"
    path.write_text(text)
    with pytest.raises(ValueError, match=pattern) as err:
        load_user_object(str(path))
    assert str(path) in str(err.value)


def test_object_files_hashes_and_change_detection(tmp_path):
    from vtdexmanip.sim.user_objects import check_file_hashes, file_hashes, object_files, resolve_object_specs

    mesh = write_cylinder_obj(tmp_path / "can_cm.obj", 3.0, 8.0)
    urdf = tmp_path / "toy.urdf"
    urdf.write_text(URDF_RIGID.format(mesh="can_cm.obj"))
    assert object_files(f"{urdf}@0.5") == [str(urdf), mesh] and object_files("water_500ml") == []
    specs = resolve_object_specs([os.path.relpath(f"{urdf}@0.5"), "water_500ml"])
    assert specs == (f"{urdf}@0.5", "water_500ml")
    hashes = file_hashes(specs)
    assert set(hashes) == {str(urdf), mesh} and all(len(h) == 64 for h in hashes.values())
    check_file_hashes(hashes, "ctx")  # unchanged: fine
    with open(mesh, "a") as fh:
        fh.write("# edited\n")
    with pytest.raises(ValueError, match=r"ctx: .*can_cm\.obj changed since training") as err:
        check_file_hashes(hashes, "ctx")
    assert "toy.urdf" not in str(err.value)
    os.remove(mesh)
    with pytest.raises(ValueError, match=r"can_cm\.obj is missing"):
        check_file_hashes(hashes, "ctx")
