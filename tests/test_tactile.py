import numpy as np
import pytest

from vtdexmanip.tactile import TactileConfig, TactileModel, force_to_voltage, voltage_to_force


def test_threshold_binarizes_strictly_above():
    tm = TactileModel(2, 3, TactileConfig(threshold=0.5))
    bits = tm.bits(np.array([[0.5, 0.51, 0.0], [2.0, 0.49, 0.6]]))
    np.testing.assert_array_equal(bits, [[0, 1, 0], [1, 0, 1]])
    assert bits.dtype == np.float32


def test_zero_noise_is_identity_and_noise_flips_near_threshold():
    f = np.random.default_rng(0).uniform(0, 0.02, size=(64, 20))
    clean = TactileModel(64, 20, TactileConfig(threshold=0.01)).bits(f)
    same = TactileModel(64, 20, TactileConfig(threshold=0.01, noise_std=0.0)).bits(f)
    np.testing.assert_array_equal(clean, same)
    noisy = TactileModel(64, 20, TactileConfig(threshold=0.01, noise_std=0.1), rng=np.random.default_rng(1)).bits(f)
    assert 0.2 < (noisy != clean).mean() < 0.8


def test_hysteresis_holds_between_thresholds_over_time_and_resets():
    tm = TactileModel(2, 1, TactileConfig(hysteresis=(0.01, 0.5)))
    seq = [0.2, 0.6, 0.2, 0.3, 0.005, 0.2]
    expected = [0, 1, 1, 1, 0, 0]
    out = [tm.bits(np.array([[v], [0.0]]))[0, 0] for v in seq]
    assert out == expected
    tm.bits(np.array([[0.6], [0.6]]))
    tm.reset([0])
    np.testing.assert_array_equal(tm.bits(np.array([[0.2], [0.2]]))[:, 0], [0, 1])  # env 1 kept its state


def test_mask_tac_zeroes_bits():
    tm = TactileModel(1, 20, TactileConfig(mask="tac"))
    assert tm.bits(np.ones((1, 20))).sum() == 0


def test_calibration_and_inverse():
    f = np.array([0.0, 0.01, 0.5, 1.0, 10.0])
    u = force_to_voltage(f)
    np.testing.assert_allclose(u[3], 0.7216 + 0.0398)
    np.testing.assert_allclose(voltage_to_force(u), f, atol=1e-12)
    assert voltage_to_force(0.0) == 0.0


@pytest.mark.parametrize("cfg", [dict(threshold=-1), dict(noise_std=-0.1), dict(hysteresis=(0.5, 0.1)),
                                 dict(mask="audio")])
def test_bad_config_is_rejected(cfg):
    with pytest.raises(ValueError):
        TactileConfig(**cfg).validate()
