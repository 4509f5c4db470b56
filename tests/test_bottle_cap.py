import mujoco
import numpy as np
import pytest

from vtdexmanip.sim.hand import PAD_NAMES
from vtdexmanip.tasks.base import EnvConfig, VTDexEnv
from vtdexmanip.tasks.bottle_cap import BottleCapTask, tip_height_term, velocity_term


def make(n=4, **kw):
    # the pad and gate physics below flex fingers onto the cap from the mount that follows the bottle
    env = VTDexEnv(BottleCapTask(BottleCapTask.default_config().__class__(placement="object")),
                   EnvConfig(num_envs=n, nthread=1, **kw))
    env.reset(seed=0)
    return env


def press_index_onto_cap(env, steps=90):
    """Curl the index finger down onto the cap, keep the others straight and the thumb away."""
    a = -np.ones((env.num_envs, env.num_actions))
    names = [env.model.actuator(int(i)).name.split(":")[-1] for i in env.act_ids]
    a[:, names.index("A_WRJ1")] = 0.0
    a[:, names.index("A_WRJ0")] = 0.0
    a[:, names.index("A_FFJ3")] = 0.0
    a[:, names.index("A_FFJ2")] = 0.6
    a[:, names.index("A_FFJ1")] = 0.2
    for _ in range(steps):
        obs, *_ = env.step(a)
    return obs


def test_scene_compiles_for_every_bottle():
    task = BottleCapTask()
    for split in ("seen", "unseen"):
        env = VTDexEnv(task, EnvConfig(num_envs=len(task.objects(split)), split=split, nthread=1))
        shapes = {(m.geom("cap").size[0], m.geom("cap").size[1], m.geom("bottle_body").size[0],
                   m.geom("bottle_body").size[1]) for m in env.object_models}
        assert len(shapes) == len(env.object_models)
        assert env.model.geom("cap").rgba.tolist() != env.model.geom("bottle_body").rgba.tolist()
    assert (len(task.objects("seen")), len(task.objects("unseen"))) == (10, 5)


def test_pads_fire_only_where_touching():
    env = make(2, reset_noise=False, objects=("water_500ml",))
    obs = press_index_onto_cap(env)
    on_cap = env.task.pads_on_cap(env)
    force = obs["tactile_force"]
    index_pads = [PAD_NAMES.index(n) for n in ("distal_index", "middle_index", "proximal_index")]
    assert on_cap[:, index_pads].any(axis=1).all()
    assert (force[on_cap] > 0).all()
    # a pad reads a force exactly when a contact point lies inside its sensing volume
    d = env.sim.get_data(0)
    m = env.object_models[0]
    mujoco.mj_forward(m, d)
    inside = set()
    for c in d.contact[: d.ncon]:
        for name in PAD_NAMES:
            site = m.site("rh/robot0:touch_" + name)
            local = d.site_xmat[site.id].reshape(3, 3).T @ (c.pos - d.site_xpos[site.id])
            if np.all(np.abs(local) <= site.size):
                inside.add(name)
    fired = {PAD_NAMES[i] for i in np.flatnonzero(obs["tactile"][0] > 0)}
    assert fired and fired == inside
    silent = [i for i, n in enumerate(PAD_NAMES) if n not in inside]
    assert np.all(obs["tactile_force"][0, silent] == 0.0)
    assert {"distal_little", "distal_ring", "middle_little"}.isdisjoint(fired)


def test_cap_turns_under_torque_and_success_latches():
    env = make(2, reset_noise=False)
    cap_d = env.task.cap_d
    qfrc = env.sim.batch.bind("qfrc_applied")
    a = -np.ones((2, 20))  # fingers straight: nothing touches the cap
    qfrc[:, cap_d] = 0.5 * env.task.config.cap_damping  # N m: steady speed torque / damping = 0.5 rad/s
    for _ in range(60):
        env.step(a)
    theta = env.task.cap_angle(env)
    assert np.all(theta > 0.3) and np.all(theta < 0.7)
    qfrc[:, cap_d] = 0.0
    env.sim.qpos[0, env.task.cap_q] = 6.05
    env.sim.forward()
    _, reward, terminated, truncated, info = env.step(a)
    assert info["success"][0] and not info["success"][1]
    assert info["reward_terms"]["success"][0] == 5.0 and not terminated[0]
    env.sim.qpos[0, env.task.cap_q] = 6.2
    env.sim.forward()
    _, _, terminated, truncated, info = env.step(a)
    assert terminated[0] and not truncated[0] and info["episode"]["success"][0]
    assert env.task.cap_angle(env)[0] == 0.0  # reset in the same step


def test_reward_terms_match_hand_computation():
    env = make(3)
    for _ in range(5):
        env.step(np.zeros((3, 20)))
    env.sim.qpos[:, env.task.cap_q] = [0.5, 7.5, 2.0]
    env.sim.qvel[:, env.task.cap_d] = [1.0, -20.0, 3.0]
    env.sim.forward()
    terms = env.reward_terms()
    np.testing.assert_allclose(terms["angle"], 0.5 * np.array([0.5, 7.0, 2.0]))
    touching = env.task.pads_on_cap(env).any(axis=1)
    np.testing.assert_allclose(terms["velocity"], [1.0 if touching[0] else 0.0, -10.0, 3.0 if touching[2] else 0.0])
    tip_z = env.tip_positions()[:, :, 2]
    expect = 0.5 * np.exp(-10 * np.abs(env.task.cap_center_z[:, None] - tip_z).sum(axis=1))
    np.testing.assert_allclose(terms["tip_height"], expect)
    assert velocity_term(np.array([2.0]), np.zeros((1, 20), bool))[0] == 0.0
    assert velocity_term(np.array([-2.0]), np.zeros((1, 20), bool))[0] == -2.0  # negative values are not gated
    assert velocity_term(np.array([2.0]), np.eye(1, 20, 3, dtype=bool))[0] == 2.0
    np.testing.assert_allclose(tip_height_term(np.full((1, 5), 0.7), np.array([0.7])), [1.0])


def test_touch_gate_sees_pad_cap_contact():
    env = make(1, reset_noise=False, objects=("water_500ml",))
    press_index_onto_cap(env)
    assert env.task.pads_on_cap(env).any()


def test_same_seed_same_observations():
    runs = []
    for _ in range(2):
        env = make(4, tactile=__import__("vtdexmanip.tactile", fromlist=["x"]).TactileConfig(noise_std=0.05))
        rng = np.random.default_rng(3)
        seq = []
        for _ in range(50):
            obs, r, *_ = env.step(rng.uniform(-1, 1, (4, 20)))
            seq.append(np.concatenate([obs["proprio"], obs["tactile"], r[:, None]], axis=1))
        runs.append(np.stack(seq))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_bad_actions_give_clear_errors():
    env = make(2)
    with pytest.raises(ValueError, match=r"shape \(2, 20\)"):
        env.step(np.zeros((2, 19)))
    a = np.zeros((2, 20))
    a[1, 3] = np.nan
    with pytest.raises(ValueError, match=r"NaN or inf in env\(s\) \[1\]"):
        env.step(a)


def test_unstable_simulation_is_reset_and_counted():
    env = make(3)
    env.step(np.zeros((3, 20)))
    env.sim.qvel[1, :] = 1e9
    with pytest.warns(RuntimeWarning, match="unstable"):
        obs, reward, terminated, truncated, info = env.step(np.zeros((3, 20)))
    assert info["unstable"].tolist() == [False, True, False]
    assert truncated[1] and not terminated[1] and env.unstable_resets == 1
    assert np.isfinite(obs["proprio"]).all() and env.progress_buf[1] == 0


def test_timeout_is_truncation():
    env = make(2)
    env.progress_buf[:] = env.episode_length - 1
    _, _, terminated, truncated, info = env.step(np.zeros((2, 20)))
    assert truncated.all() and not terminated.any() and "final_obs" in info


def test_touch_gate_counts_pad_pushes_and_ignores_untouched_ones():
    # env 0: the index pads press on the cap; env 1: fingers straight, nothing touches the cap
    env = make(2, reset_noise=False, objects=("water_500ml",))
    a = -np.ones((2, env.num_actions))
    names = [env.model.actuator(int(i)).name.split(":")[-1] for i in env.act_ids]
    for k, v in (("A_WRJ1", 0.0), ("A_WRJ0", 0.0), ("A_FFJ3", 0.0), ("A_FFJ2", 0.6), ("A_FFJ1", 0.2)):
        a[0, names.index(k)] = v
    for _ in range(90):
        env.step(a)
    pads = env.task.pads_on_cap(env)
    assert pads[0].any() and not pads[1].any()
    for speed in (2.0, -2.0):
        env.sim.qvel[:, env.task.cap_d] = speed
        terms = env.reward_terms()
        v = terms["velocity"] / env.task.config.reward_scales["velocity"]
        if speed > 0:  # a forward turn counts only while a pad touches the cap
            assert v[0] == pytest.approx(speed) and v[1] == 0.0
        else:  # turning back is always penalised (the benchmark's rule)
            np.testing.assert_allclose(v, [speed, speed])


def test_action_ema_smooths_joint_targets():
    env = make(1, reset_noise=False, action_ema=0.25)
    prev = env.sim.ctrl[0, env.act_ids].copy()
    a = np.ones((1, env.num_actions))
    env.step(a)
    np.testing.assert_allclose(env.sim.ctrl[0, env.act_ids], 0.25 * env.ctrl_hi + 0.75 * prev, rtol=1e-6)
    with pytest.raises(ValueError, match="action_ema"):
        make(1, action_ema=0.0)
