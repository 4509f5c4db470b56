import math

import mujoco
import numpy as np
import pytest

from vtdexmanip.sim.hand import PAD_NAMES
from vtdexmanip.tasks.base import EnvConfig, VTDexEnv
from vtdexmanip.tasks.inhand_reorient import InHandReorientTask, twist_angle, wrap_angle, yaw_term
from vtdexmanip.sim.quat import quat_mul, rotation_distance, tilt_cos, yaw_quat
from vtdexmanip.tasks.table_reorient import TableReorientTask

TASKS = (TableReorientTask, InHandReorientTask)
PALM_PADS = [PAD_NAMES.index(n) for n in PAD_NAMES if n.startswith(("knuckle_", "palm"))]


def make(cls, n=2, **kw):
    kw.setdefault("nthread", 1)
    env = VTDexEnv(cls(), EnvConfig(num_envs=n, **kw))
    env.reset(seed=0)
    return env


def hold_action(env):
    """The action whose targets are the current ones (the hand keeps its pose)."""
    a = 2.0 * (env.sim.ctrl[:, env.act_ids] - env.ctrl_lo) / (env.ctrl_hi - env.ctrl_lo) - 1.0
    return np.clip(a, -1, 1)


def quat_x(angle):
    return np.array([math.cos(angle / 2), math.sin(angle / 2), 0.0, 0.0])


def set_object(env, i, pos=None, quat=None, vel=None):
    t = env.task
    if pos is not None:
        env.sim.qpos[i, t.obj_q:t.obj_q + 3] = pos
    if quat is not None:
        env.sim.qpos[i, t.obj_q + 3:t.obj_q + 7] = quat
    env.sim.qvel[i, t.obj_d:t.obj_d + 6] = 0.0 if vel is None else vel
    env.sim.forward()


@pytest.mark.parametrize("cls", TASKS)
def test_every_object_compiles_to_one_layout(cls):
    task = cls()
    assert (len(task.objects("seen")), len(task.objects("unseen"))) == (10, 5)
    names = task.object_names("seen") + task.object_names("unseen")
    assert len(set(names)) == 15
    # all 15 objects in one batch: set_models accepts them only if the layouts match
    env = VTDexEnv(task, EnvConfig(num_envs=15, objects=tuple(names), nthread=1))
    sizes = {(m.nbody, m.ngeom, m.njnt, m.nq, m.nv, m.nC) for m in env.object_models}
    assert len(sizes) == 1
    assert len(env.sim.groups) == 1  # one mujoco.batch.Batch for all of them
    masses = [float(m.body("object").mass[0]) for m in env.object_models]
    np.testing.assert_allclose(masses, [o.mass for o in env.objects])
    assert env.privileged_dim == 18 and env.num_actions == 20
    extents = np.array([2 * o.half_extents for o in env.objects])
    assert extents.max() <= (0.14 if cls is TableReorientTask else 0.0701)
    if cls is InHandReorientTask:
        assert 0.5 - 1e-9 <= min(masses) and max(masses) <= 1.0 + 1e-9


@pytest.mark.parametrize("cls", TASKS)
def test_random_actions_stay_stable(cls):
    env = make(cls, 16)
    rng = np.random.default_rng(1)
    for _ in range(300):
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, (16, 20)))
        assert all(np.isfinite(v).all() for v in obs.values()) and np.isfinite(reward).all()
    assert env.unstable_resets == 0
    assert env.sim.warning_counts().sum() == 0


def test_table_goal_pose_succeeds():
    env = make(TableReorientTask, 2, reset_noise=False)
    t = env.task
    np.testing.assert_allclose(rotation_distance(t.start_quat, t.goal_quat), math.pi, atol=1e-9)
    set_object(env, 0, quat=t.goal_quat[0])
    _, reward, terminated, truncated, info = env.step(hold_action(env))
    assert info["success"].tolist() == [True, False]
    assert terminated.tolist() == [True, False] and not truncated.any()
    assert info["reward_terms"]["success"][0] == 250.0 and info["reward_terms"]["success"][1] == 0.0
    assert info["episode"]["success"].tolist() == [True]
    assert t.rotation_error(env)[0] == pytest.approx(math.pi)  # reset in the same step


def test_inhand_goal_turn_succeeds_and_yaw_unwraps():
    env = make(InHandReorientTask, 2, reset_noise=False)
    t = env.task
    start = t.object_quat(env)[0].copy()
    pos = t.object_pos(env)[0].copy()
    for yaw, expect in ((1.5, 1.5), (2.9, 2.9)):  # below the threshold: no success yet
        set_object(env, 0, pos=pos, quat=quat_mul(yaw_quat(yaw), start))
        np.testing.assert_allclose(t.yaw(env)[0], expect, atol=1e-9)
        np.testing.assert_allclose(t.yaw(env)[0], expect, atol=1e-9)  # reading twice changes nothing
    set_object(env, 0, pos=pos, quat=quat_mul(yaw_quat(3.1), start))
    _, reward, terminated, truncated, info = env.step(hold_action(env))
    assert info["success"].tolist() == [True, False] and terminated.tolist() == [True, False]
    assert info["reward_terms"]["success"][0] == 250.0 and not truncated.any()
    assert t.yaw(env)[0] == 0.0  # reset
    # past pi: 1.6 -> 3.2 (twist wraps to -3.08) -> 4.7 rad, also for a tilted object
    env2 = make(InHandReorientTask, 1, reset_noise=False)
    t2 = env2.task
    tilt = quat_x(0.4)
    for yaw in (1.6, 3.2, 4.7):
        set_object(env2, 0, quat=quat_mul(yaw_quat(yaw), quat_mul(tilt, t2.init_quat[0])))
        np.testing.assert_allclose(t2.yaw(env2)[0], yaw, atol=1e-9)
    assert twist_angle(quat_mul(quat_x(0.5), yaw_quat(0.7))) == pytest.approx(0.7)
    assert twist_angle(quat_mul(yaw_quat(-2.0), quat_x(-0.9))) == pytest.approx(-2.0)
    assert wrap_angle(np.array([3 * math.pi / 2]))[0] == pytest.approx(-math.pi / 2)


def test_table_failures_reset():
    env = make(TableReorientTask, 3, reset_noise=False, objects=("soup_can",))
    t = env.task
    start = t.object_pos(env).copy()
    set_object(env, 0, pos=start[0] + [0.055, 0.0, 0.0])  # slid away
    set_object(env, 1, quat=quat_x(math.radians(80)))  # tipped over (clear of the table: the can is tall)
    assert t.slid_away(env).tolist() == [True, False, False]
    assert t.tilted(env).tolist() == [False, True, False]
    _, _, terminated, truncated, info = env.step(hold_action(env))
    assert terminated.tolist() == [True, True, False] and not truncated.any() and not info["success"].any()
    env.progress_buf[:] = env.episode_length - 1
    _, _, terminated, truncated, _ = env.step(hold_action(env))
    assert truncated.all() and not terminated.any()


def test_inhand_failures_reset():
    env = make(InHandReorientTask, 4, reset_noise=False)
    t = env.task
    start = t.object_pos(env).copy()
    set_object(env, 0, pos=start[0] + [0.0, 0.045, 0.0])  # drifted
    set_object(env, 1, quat=quat_x(math.radians(65)))  # tilted past 60 degrees
    set_object(env, 2, pos=[0.0, 0.0, t.drop_z - 0.03])  # dropped below the palm
    assert t.drifted(env).tolist()[:2] == [True, False]
    assert t.tilted(env).tolist() == [False, True, False, False]
    assert t.dropped(env).tolist() == [False, False, True, False]
    _, _, terminated, truncated, info = env.step(hold_action(env))
    assert terminated.tolist() == [True, True, True, False] and not truncated.any()
    assert not info["success"].any()
    env.progress_buf[:] = env.episode_length - 1
    _, _, terminated, truncated, _ = env.step(hold_action(env))
    assert truncated.all() and not terminated.any()


def _check_common_terms(env, terms, z_obj):
    np.testing.assert_allclose(terms["action"], -0.0002 * np.sum(env.last_actions.astype(float) ** 2, axis=1))
    tip_z = env.tip_positions()[:, :, 2]
    np.testing.assert_allclose(terms["tip_height"], 0.25 * np.exp(-10 * np.abs(z_obj[:, None] - tip_z).sum(axis=1)))


def _world_omega_z(quat, body_omega):
    out = np.zeros(3)
    mujoco.mju_rotVecQuat(out, np.asarray(body_omega, float), np.asarray(quat, float))
    return out[2]


def test_table_reward_terms_match_hand_computation():
    env = make(TableReorientTask, 3)
    for _ in range(3):
        env.step(np.zeros((3, 20)))
    t = env.task
    goal_pos, goal_quat = t.goal_pos.copy(), t.goal_quat.copy()
    quats = [goal_quat[0], quat_mul(yaw_quat(0.6), goal_quat[1]),
             np.array([math.cos(-math.pi / 4), 0, math.sin(-math.pi / 4), 0])]  # body x -> world z
    offsets = [[0.01, 0, 0], [0.0, -0.02, 0.01], [0.03, 0.04, 0]]
    body_omega = [[0, 0, 3.0], [0, 0, -20.0], [2.0, 0, 0]]
    for i in range(3):
        set_object(env, i, pos=goal_pos[i] + offsets[i], quat=quats[i], vel=[0.1, 0, 0] + body_omega[i])
    env.last_actions[:] = np.linspace(-1, 1, 60).reshape(3, 20)
    terms = env.reward_terms()
    d = np.array([0.01, 0.02, 0.05])
    np.testing.assert_allclose(terms["distance"], -10 * d, atol=1e-12)
    rot = []
    for i in range(3):  # 2 asin |(q_obj * q_goal^-1)_xyz| with MuJoCo's own quaternion algebra
        inv, diff = np.zeros(4), np.zeros(4)
        mujoco.mju_negQuat(inv, goal_quat[i])
        mujoco.mju_mulQuat(diff, quats[i] / np.linalg.norm(quats[i]), inv)
        rot.append(2 * math.asin(min(1.0, np.linalg.norm(diff[1:]))))
    np.testing.assert_allclose(rot[:2], [0.0, 0.6], atol=1e-7)
    np.testing.assert_allclose(terms["rotation"], 1 / (np.abs(rot) + 0.1), rtol=1e-6)
    omega_z = [_world_omega_z(quats[i], body_omega[i]) for i in range(3)]
    np.testing.assert_allclose(omega_z, [3.0, -20.0, 2.0], atol=1e-9)
    np.testing.assert_allclose(terms["spin"], [3.0, -10.0, 2.0], atol=1e-9)
    _check_common_terms(env, terms, t.object_pos(env)[:, 2])
    env.success_buf[:] = [True, False, False]
    assert env.reward_terms()["success"].tolist() == [250.0, 0.0, 0.0]
    np.testing.assert_allclose(t.progress(env), math.pi - np.array(rot), atol=1e-6)
    assert set(terms) == {"distance", "rotation", "action", "spin", "tip_height", "success"}


def test_inhand_reward_terms_match_hand_computation():
    env = make(InHandReorientTask, 3)
    t = env.task
    start, init = t.goal_pos.copy(), t.init_quat.copy()
    yaws = [0.5, -1.0, 2.0]
    for i in range(3):
        set_object(env, i, pos=start[i] + [0.0, 0.03, 0.0], quat=quat_mul(yaw_quat(yaws[i]), init[i]),
                   vel=[0, 0, 0, 0, 0, 12.0 if i == 0 else 1.0])
    env.last_actions[:] = 0.5
    terms = env.reward_terms()
    np.testing.assert_allclose(terms["distance"], -10 * 0.03, atol=1e-12)
    np.testing.assert_allclose(terms["yaw"], yaws, atol=1e-9)
    np.testing.assert_allclose(terms["spin"], [10.0, 1.0, 1.0], atol=1e-9)  # body z stays world z under yaw
    _check_common_terms(env, terms, t.object_pos(env)[:, 2])
    assert set(terms) == {"distance", "yaw", "action", "tip_height", "spin", "success"}
    np.testing.assert_allclose(t.progress(env), yaws, atol=1e-9)
    np.testing.assert_allclose(yaw_term(np.array([-5.0, 4.0]), "signed"), [-math.pi, math.pi])
    np.testing.assert_allclose(yaw_term(np.array([-2.0, 4.0]), "abs"), [2.0, math.pi])


def test_table_pads_fire_when_object_pressed_against_palm():
    env = make(TableReorientTask, 1, reset_noise=False, objects=("tea_box",))
    t = env.task
    xfrc = env.sim.batch.bind("xfrc_applied")
    body = env.model.body("object").id
    a = hold_action(env)
    a[:, 2:] = -1.0  # fingers straight
    # under the palm (7 cm towards the wrist; the goal moves along so it is no slide-away) ...
    t.goal_pos[0, 0] = -0.07
    set_object(env, 0, pos=t.start_pos[0] + [-0.07, 0.0, 0.0])
    xfrc[0, body, 2] = 9.81 * env.objects[0].mass + 6.0  # ... and lifted into it with 6 N
    for _ in range(60):
        obs, *_ = env.step(a)
    assert t.object_pos(env)[0, 2] > t.start_pos[0, 2] + 0.01
    assert (obs["tactile_force"][0, PALM_PADS] > 0).any()
    assert (obs["tactile"][0, PALM_PADS] > 0).any()
    xfrc[:] = 0.0


def test_inhand_object_resting_on_palm_fires_palm_pads():
    env = make(InHandReorientTask, 2, reset_noise=False, objects=("rubiks_cube", "tuna_can"))
    a = hold_action(env)
    for _ in range(45):
        obs, *_ = env.step(a)
    assert not env.task.dropped(env).any()
    force = obs["tactile_force"][:, PALM_PADS]
    assert (force > 0).any(axis=1).all()
    # about the object's weight goes through the palm-side pads and fingers
    assert (force.sum(axis=1) < 5 * 9.81 * np.array([o.mass for o in env.objects])).all()


@pytest.mark.parametrize("cls", TASKS)
def test_user_mesh_becomes_the_object(tmp_path, cls):
    from test_user_objects import write_obj

    path = write_obj(tmp_path / "cube.obj", edge=0.05)
    env = make(cls, 2, objects=(path,))
    assert env.model.geom("object_mesh").type == mujoco.mjtGeom.mjGEOM_MESH
    assert env.model.body("object").mass == pytest.approx(500.0 * 0.05 ** 3)
    for _ in range(30):
        obs, *_ = env.step(hold_action(env))
    assert np.isfinite(obs["privileged"]).all() and env.unstable_resets == 0
    assert tilt_cos(env.task.object_quat(env)).min() > 0.7


@pytest.mark.parametrize("cls", TASKS)
def test_task_state_is_saved_with_the_env_state(cls):
    """Goal (and the in-hand yaw tracker) live in mocap bodies, so get_state / set_state resume exactly."""
    env = make(cls, 4)
    rng = np.random.default_rng(5)
    for _ in range(20):
        env.step(rng.uniform(-1, 1, (4, 20)))
    state = env.get_state()
    actions = rng.uniform(-1, 1, (40, 4, 20))
    runs = []
    for _ in range(2):
        env.set_state(state)
        seq = []
        for a in actions:
            obs, reward, *_ = env.step(a)
            seq.append(np.concatenate([obs["privileged"], reward[:, None]], axis=1))
        runs.append(np.stack(seq))
    np.testing.assert_array_equal(runs[0], runs[1])
    # a fresh env (as after a restart) restored from the state sees the same goals and task state
    fresh = make(cls, 4)
    fresh.set_state(state)
    np.testing.assert_allclose(fresh.task.privileged(fresh), state["obs"]["privileged"], atol=1e-6)
