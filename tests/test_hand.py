import mujoco
import numpy as np

from vtdexmanip.sim import hand


def _compile(n_hands=1):
    spec = mujoco.MjSpec()
    for i in range(n_hands):
        hand.attach_hand(spec, f"h{i}/", [0, -i, 0.5], [1, 0, 0, 0])
    return spec.compile()


def test_hand_structure_and_orders():
    m = _compile()
    assert m.njnt == 24 and m.nu == 20
    assert [m.joint(i).name for i in range(24)] == ["h0/robot0:" + j for j in hand.JOINT_NAMES]
    assert [m.actuator(i).name for i in range(20)] == ["h0/robot0:" + a for a in hand.ACTUATOR_NAMES]
    for t in hand.COUPLING_TENDONS:  # the 4 distal couplings J0 ~ 1.142 J1
        tid = m.tendon("h0/robot0:" + t).id
        assert m.tendon_limited[tid]
        np.testing.assert_allclose(m.tendon_range[tid], [-0.001, 0.001])
    touch = [m.sensor(i) for i in range(m.nsensor) if m.sensor_type[i] == mujoco.mjtSensor.mjSENS_TOUCH]
    assert [s.name for s in touch] == ["h0/robot0:touch_" + n for n in hand.PAD_NAMES]
    assert hand.PAD_NAMES[:5] == ("distal_little", "distal_ring", "distal_middle", "distal_index", "distal_thumb")
    assert hand.PAD_NAMES[15:] == ("knuckle_little", "knuckle_ring", "knuckle_middle", "knuckle_index", "palm")


def test_pads_are_palmar_collision_geoms():
    m = _compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    for pad in hand.PADS:
        g = m.geom("h0/robot0:pad_" + pad.name)
        assert g.contype[0] == 1 and g.conaffinity[0] == 0
        body = m.body("h0/robot0:" + pad.body).id
        assert g.bodyid[0] == body
        # palmar side: local -y for fingers and the palm, local -x for the thumb
        local = np.asarray(pad.pos)
        assert (local[0] < 0) if pad.body.startswith("th") and pad.name != "proximal_thumb" else (local[1] < 0)


def test_distal_coupling_holds_under_control():
    m = _compile()
    d = mujoco.MjData(m)
    d.ctrl[m.actuator("h0/robot0:A_FFJ1").id] = 1.2
    for _ in range(1500):
        mujoco.mj_step(m, d)
    j1 = d.qpos[m.joint("h0/robot0:FFJ1").qposadr[0]]
    j0 = d.qpos[m.joint("h0/robot0:FFJ0").qposadr[0]]
    assert j1 > 0.5
    assert abs(0.00705 * j0 - 0.00805 * j1) < 0.0015


def test_two_hands_in_one_scene():
    m = _compile(2)
    assert m.njnt == 48 and m.nu == 40 and m.nmocap == 2
    assert m.sensor("h1/robot0:touch_palm").id > m.sensor("h0/robot0:touch_palm").id
