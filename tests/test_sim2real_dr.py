"""Domain randomization (`vtdex train --dr`): per-env physics, noise schedule, reproducibility, resume."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vtdexmanip.rl.env_factory import make_env
from vtdexmanip.rl.train import RunConfig, Trainer
from vtdexmanip.tasks.randomization import DRConfig, RandomizedEnv


def _env(num_envs=4, seed=0, objects=None, **dr):
    return make_env("bottle_cap", num_envs, seed, nthread=1, objects=objects, dr=DRConfig(**dr).to_dict())


def _first_bottle():
    from vtdexmanip.tasks.registry import make_task

    return (make_task("bottle_cap").object_names("seen")[0],)


def test_physical_parameters_differ_per_env_and_reach_the_simulation():
    env = _env(num_envs=4, objects=_first_bottle(), actuator_gain=(0.3, 3.0), schedule_steps=0)
    env.reset(seed=3)
    assert isinstance(env, RandomizedEnv)
    gains = env.factors["actuator_gain"]
    assert len(set(np.round(gains, 6))) == 4 and gains.min() >= 0.3 and gains.max() <= 3.0
    a = env.act_ids[2]
    for i in range(4):  # each env's own model holds its factor
        base = env.object_models[env.object_index[i]]
        assert env.env_models[i].actuator_gainprm[a, 0] == pytest.approx(base.actuator_gainprm[a, 0] * gains[i])
        assert env.env_models[i].actuator_biasprm[a, 1] == pytest.approx(base.actuator_biasprm[a, 1] * gains[i])
    # the batch simulates with them: same start state and actions, different gains -> different motion
    plain = make_env("bottle_cap", 4, 0, nthread=1, objects=_first_bottle())
    plain.reset(seed=3)
    for e in (env, plain):
        e.sim.qpos[:] = plain.sim.qpos[0]
        e.sim.qvel[:] = 0.0
        e.sim.mocap_pos[:] = plain.sim.mocap_pos[0]
        e.sim.ctrl[:] = plain.sim.ctrl[0]
        e.sim.forward()
    env.dr.action_noise = env.dr.action_correlated = 0.0
    act = np.full((4, env.num_actions), 0.8, np.float32)
    for _ in range(5):
        env.step(act)
        plain.step(act)
    qe, qp = env.sim.qpos[:, env.hand_qadr], plain.sim.qpos[:, plain.hand_qadr]
    assert np.allclose(qp[0], qp[1])  # without DR identical envs move identically
    assert not np.allclose(qe[0], qe[1], atol=1e-6)
    assert not np.allclose(qe[0], qp[0], atol=1e-6)


def test_noise_ramps_linearly_and_correlated_offsets_are_redrawn_at_reset():
    env = _env(num_envs=2, schedule_steps=10, object_mass=None, friction=None, joint_damping=None,
               actuator_gain=None)
    env.reset(seed=0)
    assert env.noise_scale == 0.0 and env.dr.tactile_noise == 0.1 and env.tactile_model.config.noise_std == 0.1
    off = env.proprio_offset.copy()
    assert off.std() == pytest.approx(0.001, rel=0.3)
    zeros = np.zeros((2, env.num_actions), np.float32)
    for k in range(5):
        env.step(zeros)
    assert env.noise_scale == pytest.approx(0.5)
    for _ in range(10):
        env.step(zeros)
    assert env.noise_scale == 1.0
    env._reset_envs(np.array([1]))
    assert np.array_equal(env.proprio_offset[0], off[0]) and not np.array_equal(env.proprio_offset[1], off[1])
    log = env.dr_log()
    assert log["dr/noise_scale"] == 1.0 and "dr/object_mass_mean" not in log


def test_proprio_noise_has_the_configured_size():
    env = _env(num_envs=64, schedule_steps=0, proprio_correlated=0.0, object_mass=None, friction=None,
               joint_damping=None, actuator_gain=None)
    env.reset(seed=1)
    clean = VTDexProprio(env)
    noisy = env._observe()["proprio"]
    diff = (noisy - clean)[np.abs(clean) < 4.9]
    assert diff.std() == pytest.approx(0.002, rel=0.1) and abs(diff.mean()) < 2e-4


def VTDexProprio(env):
    from vtdexmanip.tasks.base import VTDexEnv

    return VTDexEnv._observe(env)["proprio"]


def test_same_seed_same_draws_other_seed_other_draws():
    a, b, c = _env(seed=5), _env(seed=5), _env(seed=6)
    for e in (a, b, c):
        e.reset(seed=e.cfg.seed)
    assert np.array_equal(a.factors["object_mass"], b.factors["object_mass"])
    assert np.array_equal(a.proprio_offset, b.proprio_offset)
    assert not np.array_equal(a.factors["object_mass"], c.factors["object_mass"])


def test_bad_ranges_are_refused_with_the_option_name():
    with pytest.raises(ValueError, match="object_mass"):
        DRConfig(object_mass=(1.5, 0.5)).validate()
    with pytest.raises(ValueError, match="unknown domain randomization option"):
        DRConfig.from_dict({"mass": (1, 2)})


def test_dr_run_stores_its_config_logs_and_resumes_bit_identically(tmp_path, monkeypatch):
    import torch

    import vtdexmanip.rl.train as tr

    monkeypatch.setitem(tr.PRESETS, "quick", tr.dataclasses.replace(tr.PRESETS["quick"], num_steps_per_env=8,
                                                                     save_interval=1, hidden_dims=(32, 32)))
    dr = DRConfig(schedule_steps=20).to_dict()
    base = dict(task="bottle_cap", method="t", num_envs=2, nthread=1, torch_threads=1, dr=dr)
    full = tr.train(RunConfig(**base, iterations=3, out=str(tmp_path / "full")), quiet=True)
    tr.train(RunConfig(**base, iterations=2, out=str(tmp_path / "part")), quiet=True)
    resumed = tr.train(RunConfig(iterations=3), resume=str(tmp_path / "part"), quiet=True)
    assert isinstance(resumed.env, RandomizedEnv) and resumed.env.dr_steps == full.env.dr_steps == 24
    assert np.array_equal(resumed.env.factors["friction"], full.env.factors["friction"])
    assert np.array_equal(resumed.env.sim.qpos, full.env.sim.qpos)
    a, b = full.alg.actor.state_dict(), resumed.alg.actor.state_dict()
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)
    cfg = json.loads((tmp_path / "part" / "config.json").read_text())
    assert cfg["run"]["dr"]["schedule_steps"] == 20 and cfg["run"]["dr"]["object_mass"] == [0.8, 1.2]
    rows = [json.loads(x) for x in (tmp_path / "part" / "history.jsonl").read_text().splitlines()]
    assert [r["dr/noise_scale"] for r in rows] == pytest.approx([8 / 20, 16 / 20, 1.0])
    assert 0.8 <= rows[-1]["dr/object_mass_min"] <= rows[-1]["dr/object_mass_max"] <= 1.2


def test_cli_dr_options_are_checked_before_anything_runs(tmp_path, capsys):
    from vtdexmanip.cli import _dr_dict, build_parser, main

    args = build_parser().parse_args(["train", "--dr", "--dr-set", "object_mass=0.5,1.5", "--dr-set", "friction=none",
                                      "--dr-set", "schedule_steps=100"])
    d = _dr_dict(args)
    assert d["object_mass"] == (0.5, 1.5) and d["friction"] is None and d["schedule_steps"] == 100
    assert main(["train", "--dr-set", "friction=none", "--out", str(tmp_path / "r")]) == 2
    assert "give --dr as well" in capsys.readouterr().err
    assert main(["train", "--dr", "--dr-set", "mass=2", "--out", str(tmp_path / "r")]) == 2
    assert "unknown domain randomization option" in capsys.readouterr().err
    assert main(["train", "--resume", str(tmp_path / "r"), "--dr"]) == 2
    assert "cannot change a resumed run" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
