"""User bottles for bottle_cap: URDF (the original benchmark's layout) and MJCF fragments."""

import mujoco
import numpy as np
import pytest
from test_bottle_cap import press_index_onto_cap
from test_user_objects import write_cylinder_obj

from vtdexmanip.sim.user_bottles import load_user_bottle
from vtdexmanip.tasks.base import EnvConfig, VTDexEnv
from vtdexmanip.tasks.bottle_cap import BottleCapTask

# the original benchmark's layout: meshes in cm with a scale attribute, <mass> beside <inertial>, an <origin>
# directly in the cap link, one revolute bottle_cap_joint; sized like the built-in water_500ml
BENCHMARK_URDF = """<robot name="root">
  <link name="bottle_body">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/></inertial>
    <mass value="1.00E-02"/>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><mesh filename="body.obj" scale="1.0E-02 1.0E-02 1.0E-02"/>
      </geometry><material name=""><color rgba="0.6 0.2 0.2 1"/></material></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><mesh filename="body.obj" scale="1.0E-02 1.0E-02 1.0E-02"/>
      </geometry></collision>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><mesh filename="neck.obj" scale="1.0E-02 1.0E-02 1.0E-02"/>
      </geometry><material name=""><color rgba="0.6 0.2 0.2 1"/></material></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><mesh filename="neck.obj" scale="1.0E-02 1.0E-02 1.0E-02"/>
      </geometry></collision>
  </link>
  <link name="bottle_cap">
    <origin xyz="0 0 0.002" rpy="0 0 0"/>
    <mass value="2.00E-02"/>
    <visual><origin xyz="0 0 0.002" rpy="0 0 0"/><geometry><mesh filename="cap.obj" scale="1.0E-02 1.0E-02 1.0E-02"/>
      </geometry><material name=""><color rgba="0.3 0.6 0.6 1"/></material></visual>
    <collision><origin xyz="0 0 0.002" rpy="0 0 0"/><geometry><mesh filename="cap.obj" scale="1.0E-02 1.0E-02 1.0E-02"/>
      </geometry></collision>
  </link>
  <joint name="bottle_cap_joint" type="revolute">
    <origin xyz="0 0 0" rpy="0 0 0"/><parent link="bottle_body"/><child link="bottle_cap"/>
    <axis xyz="0 0 1"/><limit lower="0.00" upper="6.28"/><dynamics damping="0.05"/>
  </joint>
</robot>
"""


def write_bottle(folder, urdf=BENCHMARK_URDF, name="bottle.urdf"):
    write_cylinder_obj(folder / "body.obj", 3.2, 14.0)  # cm
    write_cylinder_obj(folder / "neck.obj", 1.4, 1.0, z0=14.0)
    write_cylinder_obj(folder / "cap.obj", 1.6, 1.4, z0=15.0)  # + the 2 mm origin: 15.2 .. 16.6 cm
    path = folder / name
    path.write_text(urdf)
    return str(path)


def make(objects, n=1):
    env = VTDexEnv(BottleCapTask(), EnvConfig(num_envs=n, nthread=1, objects=tuple(objects), reset_noise=False))
    env.reset(seed=0)
    return env


def turn_with_torque(env, steps=60):
    qfrc = env.sim.batch.bind("qfrc_applied")
    qfrc[:, env.task.cap_d] = 0.5 * env.task.config.cap_damping  # steady speed 0.5 rad/s
    for _ in range(steps):
        env.step(-np.ones((env.num_envs, env.num_actions)))  # fingers straight: nothing touches the cap
    qfrc[:, env.task.cap_d] = 0.0
    return env.task.cap_angle(env)


def cap_bottle_contacts(env):
    m, d = env.model, env.sim.get_data(0)
    mujoco.mj_forward(m, d)
    cap = m.body("cap").id
    bottle = {b for b in range(m.nbody) if m.body(b).name == "bottle" or m.body(b).name.startswith("bottle/")}
    pairs = [(m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]) for c in d.contact[:d.ncon]]
    return [p for p in pairs if cap in p and (set(p) & bottle)]


def test_benchmark_style_urdf_bottle(tmp_path):
    path = write_bottle(tmp_path)
    bottle = load_user_bottle(path)
    assert bottle.kind == "urdf" and bottle.cap_joint == "bottle_cap_joint" and bottle.cap_body == "bottle_cap"
    assert bottle.cap_top == pytest.approx(0.166, abs=1e-6) and bottle.cap_bottom == pytest.approx(0.152, abs=1e-6)
    assert bottle.cap_radius == pytest.approx(0.016, abs=1e-6) and bottle.cap_mass == pytest.approx(0.02)
    env = make([path], n=2)
    m, task = env.model, env.task
    assert m.body("cap").id == task.cap_body and m.jnt_range[m.joint("cap_hinge").id].tolist() == [0, 2 * np.pi]
    assert m.dof_damping[task.cap_d] == task.config.cap_damping  # the task's, not the file's 0.05
    cap_geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == task.cap_body and m.geom_contype[g]]
    assert cap_geoms and all(m.geom_friction[g][0] == task.config.cap_friction for g in cap_geoms)
    # hand height and the fingertip target come from the file's cap
    # the task's mount: the bottle stands so that its cap's top is at cap_top_height (16 cm), its centre 7 mm below
    np.testing.assert_allclose(task.cap_center_z, 0.6 + 0.16 - (0.166 - 0.159), atol=1e-6)
    builtin = make(["water_500ml"])  # same cap top (16.6 cm): the same hand height
    np.testing.assert_allclose(m.body("rh/mount").pos, builtin.model.body("rh/mount").pos, atol=1e-6)
    theta = turn_with_torque(env)
    assert np.all(theta > 0.3) and np.all(theta < 0.7) and env.unstable_resets == 0
    assert not cap_bottle_contacts(env)


def test_user_cap_contact_sensors_fire(tmp_path):
    env = make([write_bottle(tmp_path)])
    press_index_onto_cap(env)
    assert env.task.pads_on_cap(env).any()


def test_tilted_and_scaled_bottle_is_stood_up(tmp_path):
    # the same bottle authored along +y and in decimetres: turned upright, scaled to metres
    urdf = BENCHMARK_URDF.replace('<axis xyz="0 0 1"/>', '<axis xyz="0 1 0"/>').replace(
        'xyz="0 0 0.002"', 'xyz="0 0.02 0"').replace('scale="1.0E-02 1.0E-02 1.0E-02"', 'scale="1 1 1"')
    path = write_bottle(tmp_path, urdf)
    for name, (r, h, z0) in {"body": (0.32, 1.4, 0.0), "neck": (0.14, 0.1, 1.4), "cap": (0.16, 0.14, 1.5)}.items():
        obj = tmp_path / f"{name}.obj"
        write_cylinder_obj(obj, r, h, z0=z0)
        lines = []
        for line in obj.read_text().splitlines():  # z -> y: the file's bottle lies along +y
            if line.startswith("v "):
                _, x, y, z = line.split()
                line = f"v {x} {z} {-float(y)}"
            lines.append(line)
        obj.write_text("\n".join(lines) + "\n")
    bottle = load_user_bottle(f"{path}@0.1")
    assert bottle.tilt == pytest.approx(np.pi / 2) and bottle.scale == pytest.approx(0.1)
    assert bottle.cap_top == pytest.approx(0.166, abs=1e-6) and bottle.cap_radius == pytest.approx(0.016, abs=1e-6)
    env = make([f"{path}@0.1"])
    d = env.sim.get_data(0)
    mujoco.mj_forward(env.model, d)
    j = env.model.joint("cap_hinge").id
    np.testing.assert_allclose(d.xaxis[j], [0, 0, 1], atol=1e-9)
    np.testing.assert_allclose(d.xanchor[j][:2], [0, 0], atol=1e-9)
    assert turn_with_torque(env)[0] > 0.3


MJCF_BOTTLE = """<mujoco><compiler angle="degree"/><worldbody>
  <body name="jar">
    <geom type="cylinder" size="0.04 0.04" pos="0 0 0.04" rgba="0.9 0.9 0.8 1"/>
    <body name="lid" pos="0 0 0.08">
      <joint name="turn" type="hinge" axis="0 0 1" range="0 90"/>
      <geom type="cylinder" size="0.042 0.01" pos="0 0 0.005" mass="0.03"/>
    </body>
  </body>
</worldbody></mujoco>
"""


def test_mjcf_bottle_with_overlapping_cap(tmp_path):
    path = tmp_path / "jar.xml"
    path.write_text(MJCF_BOTTLE)  # the lid reaches 5 mm into the jar: contacts between them are excluded
    bottle = load_user_bottle(str(path))
    assert (bottle.kind, bottle.cap_body, bottle.cap_joint) == ("mjcf", "lid", "turn")
    assert bottle.cap_top == pytest.approx(0.095) and bottle.cap_radius == pytest.approx(0.042, abs=1e-9)
    env = make([str(path)])
    assert env.model.jnt_range[env.model.joint("cap_hinge").id][1] == pytest.approx(2 * np.pi)  # not degrees
    assert not cap_bottle_contacts(env)
    assert turn_with_torque(env)[0] > 0.3


@pytest.mark.parametrize("case,pattern", [
    ("fixed", r"no revolute cap joint; the URDF's joints are: bottle_cap_joint \(fixed: bottle_body -> bottle_cap\)"),
    ("prismatic", r"cap joint 'bottle_cap_joint' is prismatic"),
    ("two_roots", r"2 root links \(bottle_body, bottle_cap\)"),
    ("missing_mesh", r"link 'bottle_cap' visual 0: mesh file 'cap\.obj' not found"),
    ("cap_below", r"the bottle rises .* above the top of its cap \(link 'bottle_cap'\)"),
    ("mesh", r"a single mesh has no cap that turns"),
    ("mjcf_free", r"free joint"),
    ("mjcf_two_hinges", r"several joints \(turn, turn2\)"),
    ("mjcf_no_joint", r"no cap joint"),
    ("mjcf_two_bodies", r"2 top-level bodies \(jar, other\)"),
])
def test_bad_bottles_name_what_is_wrong(tmp_path, case, pattern):
    path = write_bottle(tmp_path)
    text = BENCHMARK_URDF
    if case == "fixed":
        text = text.replace('type="revolute"', 'type="fixed"')
    elif case == "prismatic":
        text = text.replace('type="revolute"', 'type="prismatic"')
    elif case == "two_roots":
        text = text[:text.index("<joint")] + "</robot>"
    elif case == "missing_mesh":
        (tmp_path / "cap.obj").unlink()
    elif case == "cap_below":
        write_cylinder_obj(tmp_path / "neck.obj", 1.4, 4.0, z0=14.0)  # the neck pokes 1.4 cm through the cap
    elif case == "mesh":
        path = str(tmp_path / "body.obj")
    elif case.startswith("mjcf"):
        path = str(tmp_path / "jar.xml")
        text = MJCF_BOTTLE
        if case == "mjcf_free":
            text = text.replace('<body name="jar">', '<body name="jar"><freejoint/>')
        elif case == "mjcf_two_hinges":
            text = text.replace('range="0 90"/>', 'range="0 90"/><joint name="turn2" type="hinge"/>')
        elif case == "mjcf_no_joint":
            text = text.replace('<joint name="turn" type="hinge" axis="0 0 1" range="0 90"/>', "")
        elif case == "mjcf_two_bodies":
            text = text.replace("</worldbody>", '<body name="other"><geom size="0.01"/></body></worldbody>')
    if case not in ("missing_mesh", "cap_below", "mesh"):
        with open(path, "w") as fh:
            fh.write(text)
    with pytest.raises(ValueError, match=pattern) as err:
        load_user_bottle(path)
    assert path in str(err.value)
    if case == "fixed":  # and through the task's --object path
        with pytest.raises(ValueError, match=r"no revolute cap joint"):
            make([path])
