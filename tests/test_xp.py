"""The array-namespace layer (vtdexmanip.xp) and the functions ported to it: numpy arrays and torch tensors
give the same values, tensors stay tensors on their own device (meta tensors, which hold no data, prove
that nothing is read back to the host)."""

import numpy as np
import pytest
import torch
from array_api_compat import torch as compat_torch

from vtdexmanip import tactile
from vtdexmanip.sim import quat
from vtdexmanip.tactile import TactileConfig, TactileModel
from vtdexmanip.tasks import base, bottle_cap, common, faucet, handover, inhand_reorient, lever, table_reorient
from vtdexmanip.xp import asarray_like, float_array, namespace

N = 64


def _unit_quats(rng, n=N):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _cases():
    """(name, function, numpy arguments builder): every function ported to the namespace layer."""
    return [
        ("quat_mul", quat.quat_mul, lambda r: (_unit_quats(r), _unit_quats(r))),
        ("quat_conj", quat.quat_conj, lambda r: (_unit_quats(r),)),
        ("quat_rotate", quat.quat_rotate, lambda r: (_unit_quats(r), r.normal(size=(N, 3)))),
        ("quat_rotate_inverse", quat.quat_rotate_inverse, lambda r: (_unit_quats(r), r.normal(size=(N, 3)))),
        ("yaw_quat", quat.yaw_quat, lambda r: (r.uniform(-4, 4, size=N),)),
        ("rotation_distance", quat.rotation_distance, lambda r: (_unit_quats(r), _unit_quats(r))),
        ("tilt_cos", quat.tilt_cos, lambda r: (_unit_quats(r),)),
        ("world_angular_velocity", common.world_angular_velocity, lambda r: (_unit_quats(r), r.normal(size=(N, 3)))),
        ("force_to_voltage", tactile.force_to_voltage, lambda r: (r.normal(0.5, 1.0, size=(N, 20)),)),
        ("voltage_to_force", tactile.voltage_to_force,
         lambda r: (np.where(r.random((N, 20)) < 0.05, np.nan, r.uniform(0.0, 2.0, size=(N, 20))),)),
        ("angle_term", lambda th: common.angle_term(th, 7.0), lambda r: (r.uniform(-2, 9, size=N),)),
        ("tip_height_term", common.tip_height_term,
         lambda r: (r.uniform(0.3, 0.6, size=(N, 5)), r.uniform(0.3, 0.6, N))),
        ("distance_term", common.distance_term, lambda r: (r.uniform(0, 1, size=N),)),
        ("spin_term", lambda w: common.spin_term(w, 10.0), lambda r: (r.normal(0, 12, size=N),)),
        ("action_term", base.action_term, lambda r: (r.uniform(-1, 1, size=(N, 20)),)),
        ("success_term", base.success_term, lambda r: (r.random(N) > 0.5,)),
        ("rotation_term", lambda rot: table_reorient.rotation_term(rot, 0.1), lambda r: (r.uniform(-3, 3, size=N),)),
        ("bottle_cap.velocity_term", lambda v, pads: bottle_cap.velocity_term(v, pads, 10.0, True),
         lambda r: (r.normal(0, 8, size=N), r.random((N, 20)) > 0.97)),
        ("faucet.velocity_term", lambda v: faucet.velocity_term(v, 10.0), lambda r: (r.normal(0, 12, size=N),)),
        ("fingertip_distance", lever.fingertip_distance, lambda r: (r.normal(size=(N, 5, 3)), r.normal(size=(N, 3)))),
        ("up_term", lambda s, ds, d: lever.up_term(s, ds, d, 1.5, 2.0),
         lambda r: (r.uniform(0, 0.2, N), r.normal(0, 0.1, N), r.uniform(0.5, 2.5, N))),
        ("proximity_term", lambda d: lever.proximity_term(d, 10.0), lambda r: (r.uniform(0, 1, N),)),
        ("twist_angle", inhand_reorient.twist_angle, lambda r: (_unit_quats(r),)),
        ("wrap_angle", inhand_reorient.wrap_angle, lambda r: (r.uniform(-12, 12, N),)),
        ("yaw_term.signed", lambda p: inhand_reorient.yaw_term(p, "signed"), lambda r: (r.uniform(-6, 6, N),)),
        ("yaw_term.abs", lambda p: inhand_reorient.yaw_term(p, "abs"), lambda r: (r.uniform(-6, 6, N),)),
        ("goal_distance", handover.goal_distance, lambda r: (r.normal(size=(N, 3)), r.normal(size=(N, 3)))),
        ("goal_reward", handover.goal_reward, lambda r: (r.uniform(0, 1, N), r.uniform(0, 3.2, N))),
    ]


CASES = _cases()
IDS = [c[0] for c in CASES]


@pytest.mark.parametrize("name,fn,make", CASES, ids=IDS)
def test_numpy_and_torch_agree_and_torch_stays_torch(name, fn, make):
    args = make(np.random.default_rng(sum(map(ord, name))))
    expected = fn(*args)
    assert isinstance(expected, np.ndarray) and expected.dtype == np.float64
    with torch.no_grad():
        out = fn(*(torch.from_numpy(a) for a in args))
    assert isinstance(out, torch.Tensor) and out.device.type == "cpu"
    assert out.dtype == torch.float64 and tuple(out.shape) == expected.shape
    np.testing.assert_allclose(out.numpy(), expected, rtol=0, atol=1e-12, equal_nan=True)
    assert np.isnan(expected).any() == (name == "voltage_to_force")  # the NaN case is exercised


@pytest.mark.parametrize("name,fn,make", CASES, ids=IDS)
def test_torch_path_reads_nothing_back_to_the_host(name, fn, make):
    """Meta tensors have shapes and dtypes but no data: any conversion to numpy or Python values fails."""
    args = [torch.empty(a.shape, dtype=torch.from_numpy(a).dtype, device="meta")
            for a in make(np.random.default_rng(0))]
    with torch.no_grad():
        out = fn(*args)
    assert isinstance(out, torch.Tensor) and out.device.type == "meta"


def test_float32_tensors_keep_their_dtype():
    q = torch.from_numpy(_unit_quats(np.random.default_rng(1))).float()
    assert quat.quat_mul(q, q).dtype == torch.float32
    assert quat.rotation_distance(q, q).dtype == torch.float32
    assert base.action_term(q).dtype == torch.float32
    assert tactile.force_to_voltage(q).dtype == torch.float32
    # numpy keeps the CPU path's rule: float64 whatever comes in
    assert quat.quat_mul(q.numpy(), q.numpy()).dtype == np.float64


def test_namespace_dispatch():
    a, t = np.zeros(3), torch.zeros(3)
    assert namespace(a) is np and namespace([1.0, 2.0], 3.0) is np and namespace() is np
    assert namespace(t) is compat_torch and namespace(t, 2.0) is compat_torch
    with pytest.raises(TypeError, match="mix torch tensors and numpy arrays"):
        namespace(t, a)
    with pytest.raises(TypeError, match="mix"):  # a numpy per-env constant beside tensor state
        common.tip_height_term(torch.zeros(4, 5), np.zeros(4))


def test_float_array_and_asarray_like():
    assert float_array([1, 2], np).dtype == np.float64
    x = np.arange(3.0)
    assert float_array(x, np) is x
    t = torch.arange(3, dtype=torch.float32)
    assert float_array(t, compat_torch) is t
    assert float_array(torch.arange(3), compat_torch).dtype == torch.float64
    ids = asarray_like(np.array([0, 2]), torch.zeros(4, device="meta"))
    assert isinstance(ids, torch.Tensor) and ids.device.type == "meta" and ids.dtype == torch.int64
    assert asarray_like(t, torch.zeros(1)) is t
    assert isinstance(asarray_like([1, 2], np.zeros(1)), np.ndarray)


def _force_sequence(steps=6, seed=5):
    rng = np.random.default_rng(seed)
    return [np.abs(rng.normal(0.02, 0.03, size=(8, 20))) for _ in range(steps)]


@pytest.mark.parametrize("cfg", [TactileConfig(), TactileConfig(hysteresis=(0.01, 0.04)),
                                 TactileConfig(hysteresis=(0.01, 0.04), mask="tac")], ids=["threshold", "hyst", "mask"])
def test_tactile_model_torch_matches_numpy_over_time(cfg):
    m_np, m_t = TactileModel(8, 20, cfg), TactileModel(8, 20, cfg)
    for k, f in enumerate(_force_sequence()):
        if k == 3:
            m_np.reset([1, 6])
            m_t.reset(torch.tensor([1, 6]))
        with torch.no_grad():
            out = m_t.bits(torch.from_numpy(f))
        ref = m_np.bits(f)
        assert isinstance(out, torch.Tensor) and out.dtype == torch.float32
        np.testing.assert_array_equal(out.numpy(), ref)
        assert isinstance(m_t.state, torch.Tensor)
        np.testing.assert_array_equal(m_t.state.numpy(), m_np.state)
    # rows given by ids: only theirs advance
    f = _force_sequence(1, seed=9)[0]
    ids = np.array([0, 3, 7])
    np.testing.assert_array_equal(m_t.bits(torch.from_numpy(f[ids]), ids=torch.from_numpy(ids)).numpy(),
                                  m_np.bits(f[ids], ids=ids))
    np.testing.assert_array_equal(m_t.state.numpy(), m_np.state)


def test_tactile_noise_sources_for_tensors():
    cfg = TactileConfig(noise_std=0.02, hysteresis=(0.01, 0.03))
    forces = _force_sequence()
    # a callable drawing the numpy Generator's standard normals reproduces the numpy model's draws
    draws = np.random.default_rng(11)
    m_np = TactileModel(8, 20, cfg, rng=np.random.default_rng(11))
    m_c = TactileModel(8, 20, cfg, rng=lambda shape: torch.from_numpy(draws.standard_normal(shape)))
    for f in forces:
        np.testing.assert_array_equal(m_c.bits(torch.from_numpy(f)).numpy(), m_np.bits(f))
    # a torch.Generator: reproducible by seed, and the noise does change bits near the threshold
    runs = []
    for seed in (0, 0, 1):
        m = TactileModel(8, 20, cfg, rng=torch.Generator().manual_seed(seed))
        runs.append(torch.stack([m.bits(torch.from_numpy(f)) for f in forces]))
    quiet = TactileModel(8, 20, TactileConfig(hysteresis=(0.01, 0.03)))
    clean = torch.stack([quiet.bits(torch.from_numpy(f)) for f in forces])
    assert torch.equal(runs[0], runs[1]) and not torch.equal(runs[0], runs[2])
    assert not torch.equal(runs[0], clean)
    # a numpy Generator cannot serve tensors (it would draw on the host)
    with pytest.raises(TypeError, match="torch.Generator"):
        TactileModel(8, 20, cfg).bits(torch.from_numpy(forces[0]))


def test_tactile_model_on_meta_tensors():
    cfg = TactileConfig(noise_std=0.01, hysteresis=(0.01, 0.03))
    m = TactileModel(8, 20, cfg, rng=lambda shape: torch.empty(shape, dtype=torch.float64, device="meta"))
    with torch.no_grad():
        out = m.bits(torch.empty(8, 20, dtype=torch.float64, device="meta"))
        out_ids = m.bits(torch.empty(2, 20, dtype=torch.float64, device="meta"),
                         ids=torch.tensor([1, 5], device="meta"))
    assert out.device.type == "meta" and out_ids.shape == (2, 20) and m.state.device.type == "meta"
    m.reset([1])
    assert m.state.device.type == "meta"
