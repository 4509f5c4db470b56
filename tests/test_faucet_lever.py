import math

import mujoco
import numpy as np
import pytest

from vtdexmanip.sim import scene
from vtdexmanip.sim.objects.faucets import SEEN_FAUCETS
from vtdexmanip.sim.hand import PAD_NAMES, hand_names
from vtdexmanip.tasks.base import EnvConfig, VTDexEnv
from vtdexmanip.tasks.faucet import FaucetConfig, FaucetTask, angle_term, tip_height_term, velocity_term
from vtdexmanip.tasks.lever import LeverTask, fingertip_distance, proximity_term, up_term

TASKS = {"faucet": FaucetTask, "lever": LeverTask}


def make(task_cls, n=4, **kw):
    env = VTDexEnv(task_cls(), EnvConfig(num_envs=n, nthread=1, **kw))
    env.reset(seed=0)
    return env


def all_names(task):
    return task.object_names("seen") + task.object_names("unseen")


def press(env, finger, j2, j1, steps=90):
    """Curl one finger (FF or MF) with the wrist at its zero angles; the other fingers straight, thumb away."""
    a = -np.ones((env.num_envs, env.num_actions))
    names = [env.model.actuator(int(i)).name.split(":")[-1] for i in env.act_ids]
    a[:, names.index("A_WRJ1")] = 0.555  # WRJ1 = 0 rad
    a[:, names.index("A_WRJ0")] = 0.176  # WRJ0 = 0 rad
    a[:, names.index(f"A_{finger}J3")] = 0.0
    a[:, names.index(f"A_{finger}J2")] = j2
    a[:, names.index(f"A_{finger}J1")] = j1
    for _ in range(steps):
        obs, *_ = env.step(a)
    return obs


def site_pos(env, i, name):
    m = env.object_models[env.object_index[i]]
    d = env.sim.get_data(i)
    mujoco.mj_forward(m, d)
    return d.site(name).xpos.copy(), m, d


# -- objects ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(TASKS))
def test_every_object_compiles_to_one_layout(name):
    task = TASKS[name]()
    seen, unseen = task.object_names("seen"), task.object_names("unseen")
    assert (len(seen), len(unseen)) == (5, 10)
    assert unseen == [f"{s}_s{f}" for s in seen for f in ("0.9", "1.1")]
    # every seen and unseen object in one batch: set_models accepts them only with one layout
    env = VTDexEnv(task, EnvConfig(num_envs=15, objects=tuple(seen + unseen), nthread=1))
    sizes = {(m.nbody, m.ngeom, m.njnt, m.nq, m.nv, m.nsensordata, m.nbvh) for m in env.object_models}
    assert len(sizes) == 1
    assert len(env.sim.groups) == 1  # one mujoco.batch.Batch for all of them
    geom = "handle_hub" if name == "faucet" else "slider_main"
    shapes = {tuple(m.geom(geom).size.round(6)) + tuple(m.body("slider" if name == "lever" else "handle").pos.round(6))
              for m in env.object_models}
    assert len(shapes) == 15
    assert all(np.isfinite(m.body_subtreemass).all() for m in env.object_models)


@pytest.mark.parametrize("name", list(TASKS))
def test_nothing_touches_at_reset(name):
    task = TASKS[name]()
    env = VTDexEnv(task, EnvConfig(num_envs=15, objects=tuple(all_names(task)), nthread=1, reset_noise=False))
    env.reset(seed=0)
    for i in range(15):
        m, d = env.object_models[i], env.sim.get_data(i)
        mujoco.mj_forward(m, d)
        assert d.ncon == 0, [(m.geom(c.geom1).name, m.geom(c.geom2).name) for c in d.contact[: d.ncon]]


def test_faucet_handle_shapes_and_hidden_slots():
    task = FaucetTask()
    kinds = {f.handle for f in SEEN_FAUCETS}
    assert kinds == {"lever", "cross", "knob"}
    env = VTDexEnv(task, EnvConfig(num_envs=5, nthread=1))
    for f, m in zip(env.objects, env.object_models):
        arms = [m.geom(f"handle_arm{i}") for i in range(4)]
        visible = [g for g in arms if m.geom_rgba[g.id][3] > 0]
        assert len(visible) == (1 if f.handle == "lever" else 4)
        for g in arms:
            if g not in visible:  # hidden slots collide with nothing that exists
                assert m.geom_size[g.id].max() < 1e-3 and m.geom_group[g.id] == 3
                assert not (m.geom_contype[g.id] & 1) and not (m.geom_conaffinity[g.id] & 1)
        assert m.body_subtreemass[m.body("handle").id] == pytest.approx(f.handle_mass)
        j = m.joint("handle_hinge")
        assert j.damping[0] == pytest.approx(FaucetConfig().handle_damping) and j.frictionloss[0] == pytest.approx(0.5)
        np.testing.assert_allclose(j.range, [0, 2 * math.pi])


def test_faucet_hinge_has_dry_friction():
    env = make(FaucetTask, 3, reset_noise=False)
    torque = env.sim.batch.bind("qfrc_applied")
    torque[:, env.task.handle_d] = [0.3, 0.6, 1.0]  # N m; frictionloss 0.5
    for _ in range(60):
        env.step(-np.ones((3, 20)))  # fingers straight: nothing touches the handle
    v = env.task.handle_velocity(env)
    assert env.task.handle_angle(env)[0] < 0.05  # below the friction torque it holds
    b = FaucetConfig().handle_damping
    np.testing.assert_allclose(v[1:], [(0.6 - 0.5) / b, (1.0 - 0.5) / b], rtol=0.05)


def test_lever_slider_has_dry_friction():
    env = make(LeverTask, 2, reset_noise=False)
    force = env.sim.batch.bind("qfrc_applied")
    force[:, env.task.slide_d] = [1.0, 3.0]  # N along +s; frictionloss 1.5 N
    for _ in range(24):
        env.step(-np.ones((2, 20)))
    s = env.task.slider_position(env)
    assert s[0] < 0.002 and 0.05 < s[1] < 0.17


def test_lever_joint_and_mass():
    env = make(LeverTask, 5)
    for m in env.object_models:
        j = m.joint("slide")
        assert (j.stiffness[0], j.damping[0], j.frictionloss[0]) == pytest.approx((1.0, 0.5, 1.5))
        assert m.body_subtreemass[m.body("slider").id] == pytest.approx(1.0)
        assert j.range[1] > 0.17


@pytest.mark.parametrize("placement, reach", [("object", (0.09, 0.08)), ("task", (0.11, 0.10))])
@pytest.mark.parametrize("name", list(TASKS))
def test_hand_sits_over_each_object(name, placement, reach):
    """The fingertips start above the part and within reach of it; with the task's mount (the hand must find
    the part) up to 11 cm above and 10 cm beside it."""
    task = TASKS[name](TASKS[name].default_config().__class__(placement=placement))
    env = VTDexEnv(task, EnvConfig(num_envs=15, objects=tuple(all_names(task)), nthread=1, reset_noise=False))
    env.reset(seed=0)
    mocap = env.mocap_ids["rh/"]
    for i, obj in enumerate(env.objects):
        np.testing.assert_allclose(env.sim.mocap_pos[i, mocap], env.object_models[i].body("rh/mount").pos)
        point = task.grip_position(env)[i] if name == "faucet" else task.handle_position(env)[i]
        tips = env.tip_positions()[i, :4]  # the four fingers
        assert np.all(tips[:, 2] > point[2]) and np.all(tips[:, 2] - point[2] < reach[0])
        assert np.min(np.linalg.norm(tips[:, :2] - point[:2], axis=1)) < reach[1]


# -- stability --------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(TASKS))
def test_random_actions_stay_stable(name):
    task = TASKS[name]()
    env = VTDexEnv(task, EnvConfig(num_envs=16, objects=tuple(all_names(task)), nthread=1))
    env.reset(seed=0)
    rng = np.random.default_rng(1)
    for _ in range(300):
        obs, reward, *_ = env.step(rng.uniform(-1, 1, (16, 20)))
        assert np.isfinite(reward).all()
    assert all(np.isfinite(v).all() for v in obs.values())
    assert env.unstable_resets == 0
    assert env.sim.warning_counts().sum() == 0
    assert env.episode_progress_max.max() > 0.0  # random fingers do move the object


# -- faucet: direction, success, termination, reward ------------------------------------------------
def test_faucet_turns_clockwise_seen_from_above():
    env = make(FaucetTask, 5, reset_noise=False)
    env.sim.qpos[:, env.task.handle_q] = 0.5
    env.sim.forward()
    for i, f in enumerate(env.objects):
        _, m, d = site_pos(env, i, "handle_grip")
        rel = d.geom("handle_arm0").xpos - d.body("handle").xpos
        angle = math.atan2(rel[1], rel[0])
        assert math.remainder(angle - (f.arm_phase - 0.5), 2 * math.pi) == pytest.approx(0.0, abs=1e-6)


def test_faucet_success_latches_and_terminates():
    env = make(FaucetTask, 2, reset_noise=False)
    a = -np.ones((2, 20))  # fingers straight
    q = env.task.handle_q
    env.sim.qpos[0, q] = 6.05
    env.sim.forward()
    _, reward, terminated, truncated, info = env.step(a)
    assert info["success"].tolist() == [True, False]
    assert info["reward_terms"]["success"][0] == 5.0 and info["reward_terms"]["success"][1] == 0.0
    assert not terminated.any() and not truncated.any()
    env.sim.qpos[0, q] = 6.2
    env.sim.forward()
    _, _, terminated, truncated, info = env.step(a)
    assert terminated.tolist() == [True, False] and not truncated.any()
    assert info["episode"]["success"][0] and info["episode"]["progress_max"][0] > 6.15
    assert env.task.handle_angle(env)[0] == 0.0  # reset within the step
    # timeout
    env.progress_buf[:] = env.episode_length - 1
    _, _, terminated, truncated, info = env.step(a)
    assert truncated.all() and not terminated.any() and not info["episode"]["success"].any()


def test_faucet_reward_terms_match_hand_computation():
    env = make(FaucetTask, 5)
    for _ in range(5):
        env.step(np.zeros((5, 20)))
    q, dq = env.task.handle_q, env.task.handle_d
    env.sim.qpos[:, q] = [0.5, 7.5, 2.0, 0.0, 6.1]
    env.sim.qvel[:, dq] = [1.0, -20.0, 3.0, 12.0, 0.0]
    env.sim.forward()
    env.success_buf[:] = [False, False, False, False, True]
    terms = env.reward_terms()
    np.testing.assert_allclose(terms["angle"], 0.5 * np.array([0.5, 7.0, 2.0, 0.0, 6.1]))
    np.testing.assert_allclose(terms["velocity"], [1.0, -10.0, 3.0, 10.0, 0.0])
    np.testing.assert_allclose(terms["success"], [0, 0, 0, 0, 5.0])
    tips = hand_names("rh/")["tip_sites"]
    for i in range(5):
        _, m, d = site_pos(env, i, "handle_grip")
        z_arms = d.geom("handle_arm0").xpos[2]  # the grip height is the arms' axis
        expect = 0.5 * math.exp(-10 * sum(abs(z_arms - d.site(t).xpos[2]) for t in tips))
        assert terms["tip_height"][i] == pytest.approx(expect, rel=1e-9)
    assert sum(terms.values()).shape == (5,)
    np.testing.assert_allclose(angle_term(np.array([8.0, -1.0])), [7.0, -1.0])
    np.testing.assert_allclose(velocity_term(np.array([-11.0, 4.0])), [-10.0, 4.0])
    np.testing.assert_allclose(tip_height_term(np.full((1, 5), 0.7), np.array([0.7])), [1.0])


def test_faucet_pads_touch_the_handle():
    env = make(FaucetTask, 5, reset_noise=False)  # one env per seen faucet
    obs = press(env, "FF", 0.6, 0.6)
    on = env.task.pads_on_handle(env)
    # with elliptic friction cones a curled finger sticks where it first lands instead of sliding on,
    # so on some faucets it rests beside the handle; on most it lands on it, and force and bit agree
    assert on.any(axis=1).sum() >= 3
    force = obs["tactile_force"]
    assert on.sum() >= 3 and (force[on] > 0).all()
    assert (obs["tactile"][on] == 1.0).all()
    touching = on.any(axis=1).astype(float)
    assert obs["privileged"][:, 4].tolist() == touching.tolist()  # the "touching" bit


# -- lever: direction, success, resets, reward -------------------------------------------------------
def test_lever_slides_toward_minus_y():
    env = make(LeverTask, 5, reset_noise=False)
    home = env.task.handle_position(env).copy()
    np.testing.assert_allclose(home, env.task.handle_home)
    env.sim.qpos[:, env.task.slide_q] = 0.1
    env.sim.forward()
    np.testing.assert_allclose(env.task.handle_position(env) - home, np.tile([0, -0.1, 0], (5, 1)), atol=1e-12)
    np.testing.assert_allclose(env.task.handle_home, home)  # h stays the reset point


def test_lever_success_reset_and_timeout():
    env = make(LeverTask, 2, reset_noise=False)
    a = -np.ones((2, 20))
    s = env.task.slide_q
    env.sim.qpos[0, s] = 0.16
    env.sim.forward()
    _, _, terminated, truncated, info = env.step(a)
    assert info["success"].tolist() == [True, False] and info["reward_terms"]["success"][0] == 5.0
    assert not terminated.any() and not truncated.any()
    env.sim.qpos[0, s] = 0.18  # past the reset position
    env.sim.forward()
    _, _, terminated, truncated, info = env.step(a)
    assert terminated.tolist() == [True, False] and not truncated.any()
    assert info["episode"]["success"][0] and info["episode"]["progress_max"][0] > 0.17
    assert env.task.slider_position(env)[0] == 0.0
    # fingers far from the handle (d_f >= 1.5): moved h far away instead of the hand
    env.task.handle_home[1] += [0.0, 0.0, 5.0]
    _, _, terminated, truncated, info = env.step(a)
    assert terminated.tolist() == [False, True] and info["reward_terms"]["up"][1] == 0.0
    env.task.handle_home[1] -= [0.0, 0.0, 5.0]
    env.progress_buf[:] = env.episode_length - 1
    _, _, terminated, truncated, info = env.step(a)
    assert truncated.all() and not terminated.any() and env.episode_length == 250


def test_lever_reward_terms_match_hand_computation():
    env = make(LeverTask, 5)
    for _ in range(5):
        env.step(np.zeros((5, 20)))
    s, ds = env.task.slide_q, env.task.slide_d
    pos, vel = np.array([0.05, 0.1, 0.0, 0.12, 0.02]), np.array([0.2, -0.1, 0.0, 0.3, -0.05])
    env.sim.qpos[:, s] = pos
    env.sim.qvel[:, ds] = vel
    env.sim.forward()
    env.success_buf[:] = [False, False, False, False, True]
    terms = env.reward_terms()
    tips = hand_names("rh/")["tip_sites"]
    for i in range(5):
        m = env.object_models[env.object_index[i]]
        home = mujoco.MjData(m)
        mujoco.mj_forward(m, home)
        h = home.geom("slider_grip").xpos.copy()  # the grip's centre at s = 0
        _, _, d = site_pos(env, i, "handle")
        d_f = sum(np.linalg.norm(h - d.site(t).xpos) for t in tips)
        palm = d.body("rh/robot0:palm")
        p = palm.xpos + palm.xmat.reshape(3, 3) @ np.array([0.0, -0.02, 0.08])
        d_p = np.linalg.norm(h - p)
        assert terms["up"][i] == pytest.approx(pos[i] + 2 * vel[i], rel=1e-6)
        assert terms["fingers"][i] == pytest.approx(math.exp(-10 * d_f), rel=1e-6)
        assert terms["palm"][i] == pytest.approx(math.exp(-10 * d_p), rel=1e-6)
    np.testing.assert_allclose(terms["success"], [0, 0, 0, 0, 5.0])
    assert set(terms) == {"up", "fingers", "palm", "success"}
    np.testing.assert_allclose(up_term(np.array([0.1, 0.1]), np.array([0.5, 0.5]), np.array([1.0, 1.5])), [1.1, 0.0])
    np.testing.assert_allclose(proximity_term(np.array([0.0, 0.1])), [1.0, math.exp(-1.0)])
    tip_pts = np.zeros((1, 5, 3))
    tip_pts[0, :, 0] = [1, 2, 3, 4, 5]
    assert fingertip_distance(tip_pts, np.zeros((1, 3)))[0] == pytest.approx(15.0)


def test_lever_pads_touch_the_slider():
    env = make(LeverTask, 5, reset_noise=False)  # one env per seen mechanism
    obs = press(env, "MF", -0.2, -0.2)
    on = env.task.pads_on_slider(env)
    middle = [PAD_NAMES.index(n) for n in ("distal_middle", "middle_middle")]
    assert on[:, middle].any(axis=1).all()
    assert (obs["tactile_force"][on] > 0).all() and (obs["tactile"][on] == 1.0).all()
    assert obs["privileged"][:, 2].tolist() == [1.0] * 5


# -- user objects --------------------------------------------------------------------------------------
def _write_box_obj(path, half=(0.02, 0.02, 0.012)):
    hx, hy, hz = half
    verts = [(x, y, z) for x in (-hx, hx) for y in (-hy, hy) for z in (-hz, hz)]
    faces = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1),
             (2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)]
    with open(path, "w") as fh:
        fh.writelines(f"v {x} {y} {z}\n" for x, y, z in verts)
        fh.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces)
    return str(path)


@pytest.mark.parametrize("name", list(TASKS))
def test_user_mesh_object_runs(name, tmp_path):
    path = _write_box_obj(tmp_path / "block.obj")
    env = make(TASKS[name], 2, objects=(path,))
    assert env.objects[0].name == "block.obj"
    rng = np.random.default_rng(0)
    for _ in range(30):
        obs, reward, *_ = env.step(rng.uniform(-1, 1, (2, 20)))
    assert np.isfinite(reward).all() and env.unstable_resets == 0
    body = "handle" if name == "faucet" else "slider"
    mass = SEEN_FAUCETS[0].handle_mass if name == "faucet" else 1.0
    assert env.model.body_subtreemass[env.model.body(body).id] == pytest.approx(mass)
    point = env.task.grip_position(env) if name == "faucet" else env.task.handle_home
    assert point[0, 2] > scene.TABLE_HEIGHT
