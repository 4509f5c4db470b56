import math

import mujoco
import numpy as np
import pytest

from vtdexmanip.rl.env_factory import policy_groups  # before any EGL context: importing tensordict after one segfaults
from vtdexmanip.sim.hand import PAD_NAMES, hand_names
from vtdexmanip.tasks.base import EnvConfig, VTDexEnv
from vtdexmanip.sim.objects.handover import NUM_SLOTS, SEEN_OBJECTS, UNSEEN_OBJECTS
from vtdexmanip.sim.quat import rotation_distance
from vtdexmanip.tasks.handover import GOAL_GROUP, PRIVILEGED_DIM, HandoverTask, goal_reward, quat_about

ALL = tuple(o.name for o in SEEN_OBJECTS + UNSEEN_OBJECTS)


def make(n=4, **kw):
    env = VTDexEnv(HandoverTask(), EnvConfig(num_envs=n, nthread=1, **kw))
    env.reset(seed=0)
    return env


def straight_hands(env):
    """Actions whose targets are the zero pose (flat, palm-up hands), clipped to the limits."""
    lo, hi = env.ctrl_lo, env.ctrl_hi
    return np.tile(np.clip((-lo - hi) / (hi - lo), -1.0, 1.0), (env.num_envs, 1))


def place_object(env, pos, quat=(1.0, 0.0, 0.0, 0.0)):
    t = env.task
    env.sim.qpos[:, t.obj_q:t.obj_q + 3] = pos
    env.sim.qpos[:, t.obj_q + 3:t.obj_q + 7] = quat
    env.sim.qvel[:, t.obj_d:t.obj_d + 6] = 0.0
    env.sim.forward()


def test_every_object_compiles_to_one_layout():
    task = HandoverTask()
    assert (len(task.objects("seen")), len(task.objects("unseen"))) == (5, 3)
    env = VTDexEnv(task, EnvConfig(num_envs=len(ALL), objects=ALL, nthread=1))  # one batch, a different object each
    sizes = {(m.nbody, m.ngeom, m.nq, m.nv, m.nu, m.nsensor, m.nmocap, m.nbvh, m.nC) for m in env.object_models}
    assert len(sizes) == 1
    for obj, m in zip(env.objects, env.object_models):
        assert 0.02 < obj.mass < 0.3 and 0.015 < obj.half_extents.max() < 0.06
        assert math.isclose(m.body_mass[m.body("object").id], obj.mass, rel_tol=1e-6)
        for k in range(NUM_SLOTS):
            geom, marker = m.geom(f"object_{k}"), m.geom(f"goal_{k}")
            assert marker.group[0] == GOAL_GROUP and marker.contype[0] == 0 and marker.conaffinity[0] == 0
            if k >= len(obj.parts):  # unused slot: collides with nothing, invisible, massless
                assert geom.contype[0] == 0 and geom.rgba[3] == 0.0 and geom.group[0] > 2
                assert not any(geom.conaffinity[0] & m.geom_contype[i] for i in range(m.ngeom))
            else:
                assert geom.contype[0] == 1 and geom.conaffinity[0] == 1
    shapes = {tuple(np.round(m.geom_size[m.geom("object_0").id], 4)) + (int(m.geom("object_0").type[0]),)
              for m in env.object_models}
    assert len(shapes) == len(ALL)


def test_scene_geometry_and_cameras():
    env = make(1, reset_noise=False, objects=("rubiks_cube",))
    t, m = env.task, env.model
    d = env.sim.get_data(0)
    mujoco.mj_forward(m, d)
    giver, recv = (d.xpos[m.body(p + "robot0:palm").id] for p in ("giver/", "receiver/"))
    # palm-up hands facing each other: palm normals (-y of the hand) point up, fingers at each other
    for prefix, sign in (("giver/", -1.0), ("receiver/", 1.0)):
        mat = d.xmat[m.body(prefix + "robot0:palm").id].reshape(3, 3)
        np.testing.assert_allclose(-mat[:, 1], [0, 0, 1], atol=1e-9)
        np.testing.assert_allclose(mat[:, 2], [0, sign, 0], atol=1e-9)
    np.testing.assert_allclose(recv - giver, [0, -0.42, 0], atol=1e-6)  # mounts 1 m apart, palms 0.42 m
    pad = d.site_xpos[m.site("receiver/robot0:touch_palm").id]
    assert abs(pad[2] + m.site("receiver/robot0:touch_palm").size[2] - 0.0015 - t.palm_surface_z) < 1e-5
    start, goal = t.start_pos[0], t.goal_pos[0]
    np.testing.assert_allclose(start[:2], [0, -0.39], atol=1e-9)
    np.testing.assert_allclose(goal[:2], [0, -0.64], atol=1e-9)
    assert goal[2] - t.palm_surface_z == pytest.approx(0.0285)
    # both hands' fingertips, both palms, the start and the goal are inside the ego and third views
    tips = [d.xpos[m.body(b).id] for p in ("giver/", "receiver/") for b in hand_names(p)["fingertips"]]
    for cam in ("ego", "third"):
        c = m.camera(cam)
        pos, mat = d.cam_xpos[c.id], d.cam_xmat[c.id].reshape(3, 3)
        half = math.tan(math.radians(c.fovy[0]) / 2)
        for point in tips + [giver, recv, start, goal]:
            v = mat.T @ (point - pos)
            assert v[2] < 0 and abs(v[0] / -v[2]) < 0.9 * half and abs(v[1] / -v[2]) < 0.9 * half, (cam, point)


def test_random_actions_full_episode_is_stable():
    env = make(16, objects=ALL)
    rng = np.random.default_rng(1)
    for i in range(env.episode_length):
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, (16, 40)))
        assert all(np.isfinite(v).all() for v in obs.values()) and np.isfinite(reward).all()
        assert np.all((reward >= 0) & (reward <= 1))
    assert env.unstable_resets == 0 and env.sim.warning_counts().sum() == 0
    assert obs["proprio"].shape == (16, 96) and obs["tactile"].shape == (16, 20)


def test_action_and_privileged_layout():
    env = make(3)
    assert env.num_actions == 40 and env.single_action_space.shape == (40,)
    assert env.privileged_dim == PRIVILEGED_DIM == 338
    names = [env.model.actuator(int(i)).name for i in env.act_ids]
    assert all(n.startswith("giver/") for n in names[:20]) and all(n.startswith("receiver/") for n in names[20:])
    rng = np.random.default_rng(2)
    for _ in range(10):
        obs, *_ = env.step(rng.uniform(-1, 1, (3, 40)))
    t, sim = env.task, env.sim
    p = t.privileged(env)
    assert p.shape == (3, 338) and np.abs(p).max() <= 5.0
    for h, prefix in enumerate(("giver/", "receiver/")):
        o = 157 * h
        np.testing.assert_allclose(p[:, o:o + 24], np.clip(obs["proprio"][:, 24 * h:24 * h + 24], -5, 5), atol=1e-6)
        qd = sim.qvel[:, env.hand_dadr[24 * h:24 * h + 24]]
        np.testing.assert_allclose(p[:, o + 24:o + 48], np.clip(qd, -5, 5))
        frc = env.sim.batch.bind("qfrc_actuator")[:, env.hand_dadr[24 * h:24 * h + 24]]
        np.testing.assert_allclose(p[:, o + 48:o + 72], np.clip(10 * frc, -5, 5))
        assert np.abs(p[:, o + 48:o + 72]).max() > 0
        tips = p[:, o + 72:o + 137].reshape(3, 5, 13)
        ids = [env.model.body(b).id for b in hand_names(prefix)["fingertips"]]
        np.testing.assert_allclose(tips[:, :, 0:3], sim["xpos"][:, ids])
        np.testing.assert_allclose(tips[:, :, 3:7], sim["xquat"][:, ids])
        assert np.abs(tips[:, :, 7:13]).max() > 0  # the fingers are moving
        np.testing.assert_allclose(p[:, o + 137:o + 157], env.last_actions[:, 20 * h:20 * h + 20], atol=1e-6)
    q_obj = sim.qpos[:, t.obj_q + 3:t.obj_q + 7]
    np.testing.assert_allclose(p[:, 314:317], sim.qpos[:, t.obj_q:t.obj_q + 3])
    np.testing.assert_allclose(p[:, 317:321], q_obj)
    np.testing.assert_allclose(p[:, 321:324], np.clip(sim.qvel[:, t.obj_d:t.obj_d + 3], -5, 5), atol=1e-9)
    ang_world = np.stack([sim["xquat"][i, t.obj_body] for i in range(3)])
    for i in range(3):
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, ang_world[i])
        w = mat.reshape(3, 3) @ sim.qvel[i, t.obj_d + 3:t.obj_d + 6]  # free-joint angular velocity is local
        np.testing.assert_allclose(p[i, 324:327], np.clip(0.2 * w, -5, 5), atol=1e-9)
    np.testing.assert_allclose(p[:, 327:330], t.goal_pos)
    np.testing.assert_allclose(p[:, 330:334], sim.mocap_quat[:, t.goal_mocap])
    assert np.all(np.abs(np.linalg.norm(p[:, 334:338], axis=1) - 1) < 1e-9)


def test_object_at_goal_succeeds_without_reset_and_latches():
    env = make(2, reset_noise=False)
    t = env.task
    a = straight_hands(env)
    env.step(a)
    place_object(env, t.goal_pos)
    _, reward, terminated, truncated, info = env.step(a)
    assert info["success"].all() and not terminated.any() and not truncated.any() and "episode" not in info
    assert (env.progress_buf == 2).all() and np.all(t.goal_dist(env) < 0.01)
    assert np.all(t.progress(env) > 0.95)
    assert np.all(info["reward_terms"]["success"] == 0.0)  # no bonus by default
    place_object(env, t.start_pos)  # away from the goal again: success stays latched
    _, _, terminated, _, info = env.step(a)
    assert info["success"].all() and not terminated.any()


def test_drop_is_termination_and_timeout_is_truncation():
    env = make(2)
    t = env.task
    env.step(np.zeros((2, 40)))
    place_object(env, [0.0, -0.5, 0.15])
    _, _, terminated, truncated, info = env.step(np.zeros((2, 40)))
    assert terminated.all() and not truncated.any() and not info["episode"]["success"].any()
    assert np.all(env.progress_buf == 0) and np.all(t.object_pos(env)[:, 2] > 0.5)  # reset in the same step
    env.progress_buf[:] = env.episode_length - 1
    _, _, terminated, truncated, info = env.step(np.zeros((2, 40)))
    assert truncated.all() and not terminated.any() and "final_obs" in info


def test_reward_matches_hand_computation():
    env = make(3)
    t = env.task
    axis = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    angles_obj, angles_goal = np.array([0.3, 2.0, 1.0]), np.array([0.3, -0.5, 1.0])
    offsets = np.array([[0.0, 0.0, 0.0], [0.02, 0.0, 0.0], [0.0, -0.03, 0.04]])
    for i in range(3):
        env.sim.qpos[i, t.obj_q:t.obj_q + 3] = t.goal_pos[i] + offsets[i]
        env.sim.qpos[i, t.obj_q + 3:t.obj_q + 7] = quat_about(axis, angles_obj[i])
        env.sim.mocap_quat[i, t.goal_mocap] = quat_about(axis, angles_goal[i])
    env.sim.mocap_quat[2, t.goal_mocap] *= -1.0  # q and -q are the same orientation
    env.sim.forward()
    terms = env.reward_terms()
    dist = np.linalg.norm(offsets, axis=1)
    rot = np.abs(angles_obj - angles_goal)
    np.testing.assert_allclose(terms["goal"], np.exp(-0.2 * (50 * dist + rot)), rtol=1e-9)
    assert terms["goal"][0] == pytest.approx(1.0)
    half_turn = rotation_distance(quat_about(axis, np.array([0.0])), quat_about(axis, np.array([math.pi])))
    np.testing.assert_allclose(half_turn, [math.pi])
    assert goal_reward(np.array([0.01]), np.array([0.5]))[0] == pytest.approx(math.exp(-0.2))


def test_goal_orientation_is_random_per_reset():
    env = make(4)
    first = env.sim.mocap_quat[:, env.task.goal_mocap].copy()
    env.reset()
    second = env.sim.mocap_quat[:, env.task.goal_mocap]
    assert np.allclose(np.linalg.norm(first, axis=1), 1) and not np.allclose(first, second)
    assert len({tuple(np.round(q, 6)) for q in first}) == 4


def test_tactile_is_the_receivers_only():
    env = make(1, reset_noise=False, objects=("rubiks_cube",))
    t = env.task
    a = straight_hands(env)
    for _ in range(30):  # the cube drops onto the giver's palm and rests there
        obs, *_ = env.step(a)
    assert t.hand_touch(env, "giver/").sum() > 0.5  # about the cube's weight, 0.98 N
    assert obs["tactile"].sum() == 0 and obs["tactile_force"].sum() == 0
    place_object(env, t.goal_pos + [0.0, 0.0, 0.01])  # drop it onto the receiver's palm
    for _ in range(30):
        obs, *_ = env.step(a)
    fired = {PAD_NAMES[i] for i in np.flatnonzero(obs["tactile"][0])}
    assert fired & {"palm", "knuckle_ring", "knuckle_middle", "knuckle_index"}
    assert obs["tactile_force"][0].sum() > 0.5 and t.hand_touch(env, "giver/").sum() == 0
    np.testing.assert_allclose(obs["tactile_force"][0], t.hand_touch(env, "receiver/")[0], rtol=1e-6)


def test_goal_marker_not_visible_to_cameras():
    env = make(1, objects=("meat_can",))
    m, t = env.model, env.task
    marker = [m.geom(f"goal_{k}").id for k in range(NUM_SLOTS)]
    assert all(m.geom_group[g] == GOAL_GROUP for g in marker)
    try:
        from vtdexmanip.sim.render import render

        d = env.sim.get_data(0)
        mujoco.mj_forward(m, d)
        plain = render(m, d, "ego", 96)
    except Exception as err:  # no OpenGL here
        pytest.skip(f"no offscreen rendering: {err}")
    d.mocap_pos[t.goal_mocap] = [0.0, -0.5, t.palm_surface_z + 0.05]  # the centre of the ego view
    mujoco.mj_forward(m, d)
    moved = render(m, d, "ego", 96)
    np.testing.assert_array_equal(plain, moved)
    shown = render(m, d, "ego", 96, geomgroups=(0, 1, 2, GOAL_GROUP))
    assert np.abs(shown.astype(int) - moved).sum() > 0  # the marker is there, only not drawn by default


def test_privileged_flag_and_registry():
    from vtdexmanip.tasks.registry import get_task_class

    assert get_task_class("handover") is HandoverTask
    assert "privileged" in policy_groups("t", HandoverTask)
    assert "privileged" not in policy_groups("t", HandoverTask, privileged=False)
    assert HandoverTask.episode_length == 75 and HandoverTask.tactile_hand == "receiver/"


CUBE_OBJ = """# a 5 cm cube
v -0.025 -0.025 -0.025
v 0.025 -0.025 -0.025
v 0.025 0.025 -0.025
v -0.025 0.025 -0.025
v -0.025 -0.025 0.025
v 0.025 -0.025 0.025
v 0.025 0.025 0.025
v -0.025 0.025 0.025
f 1 3 2
f 1 4 3
f 5 6 7
f 5 7 8
f 1 2 6
f 1 6 5
f 2 3 7
f 2 7 6
f 3 4 8
f 3 8 7
f 4 1 5
f 4 5 8
"""

HAMMER_XML = """<mujoco><worldbody>
  <geom name="handle" type="capsule" size="0.008 0.03" pos="0.01 0 0" euler="0 90 0" density="600"/>
  <geom name="head" type="box" size="0.01 0.02 0.01" pos="0.045 0.005 0" density="3000"/>
</worldbody></mujoco>
"""


@pytest.mark.parametrize("filename,text", [("cube5.obj", CUBE_OBJ), ("hammer.xml", HAMMER_XML)])
def test_user_objects(tmp_path, filename, text):
    path = tmp_path / filename
    path.write_text(text)
    env = make(2, objects=(str(path),), reset_noise=False)
    t = env.task
    assert env.objects[0].name == path.stem
    a = straight_hands(env)
    for _ in range(30):
        env.step(a)
    assert env.unstable_resets == 0 and env.sim.warning_counts().sum() == 0
    y = t.object_pos(env)[:, 1]
    assert np.all((y > -0.45) & (y < -0.26))  # resting on the giver's hand (a capsule rolls to the palm's heel)
    # resting, not falling: at the original's start point (over the knuckles) the hammer lies on the fingers
    assert np.all(t.object_pos(env)[:, 2] - t.palm_surface_z < 0.07)
    assert np.all(np.abs(env.sim.qvel[:, t.obj_d + 2]) < 0.05)
    # at the goal pose, the (invisible) marker's geoms lie exactly on the object's
    m = env.model
    place_object(env, t.goal_pos, env.sim.mocap_quat[:, t.goal_mocap])
    d = env.sim.get_data(0)
    mujoco.mj_forward(m, d)
    obj_geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == t.obj_body]
    marker = [g for g in range(m.ngeom) if m.body(int(m.geom_bodyid[g])).name.startswith("goal")]
    assert len(obj_geoms) == len(marker) > 0 and all(m.geom_group[g] == GOAL_GROUP for g in marker)
    np.testing.assert_allclose(d.geom_xpos[obj_geoms], d.geom_xpos[marker], atol=1e-9)
    np.testing.assert_allclose(d.geom_xmat[obj_geoms], d.geom_xmat[marker], atol=1e-9)
