"""`vtdex export`: one file with normalisation, frozen encoder and actor; onnxruntime / TorchScript parity."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

import vtdexmanip.rl.train as tr
from vtdexmanip.cli import main
from vtdexmanip.rl.env_factory import build_run_env
from vtdexmanip.rl.train import RunConfig, load_checkpoint, load_policy
from vtdexmanip.sim2real.export import ExportedPolicy, build_deployable, export_run


def _tiny_run(root, method="t", iterations=1, **kw):
    old = tr.PRESETS["quick"]
    tr.PRESETS["quick"] = dataclasses.replace(old, num_steps_per_env=4, hidden_dims=(32, 32), save_interval=1)
    try:
        trainer = tr.train(RunConfig(task="bottle_cap", method=method, num_envs=2, iterations=iterations, nthread=1,
                                     torch_threads=1, out=str(root), **kw), quiet=True)
    finally:
        tr.PRESETS["quick"] = old
    return trainer


@pytest.fixture(scope="module")
def tiny_t(tmp_path_factory):
    root = tmp_path_factory.mktemp("export") / "t"
    _tiny_run(root)
    return str(root)


def _recorded(run_dir, steps=12):
    """Raw sensor values and the torch actor's actions along a rollout of the run's policy."""
    old = tr.PRESETS["quick"]
    tr.PRESETS["quick"] = dataclasses.replace(old, hidden_dims=(32, 32))
    try:
        _, _, trainer = build_deployable(run_dir)
        cfg = tr.run_config_from_dir(run_dir)
        env, vec, _ = build_run_env(cfg, 3, 7, dr=False)
    finally:
        tr.PRESETS["quick"] = old
    policy = trainer.alg.get_policy()
    obs, rec = vec.get_observations(), []
    with torch.inference_mode():
        for _ in range(steps):
            a = policy(obs)
            rec.append({"joint_pos": env.sim.qpos[:, env.hand_qadr].copy(),
                        "joint_vel": env.sim.qvel[:, env.hand_dadr].copy(),
                        "tactile": obs["tactile"].numpy().copy(), "actions": a.numpy().copy(),
                        "ctrl": env.ctrl_lo + 0.5 * (np.clip(a.numpy(), -1, 1) + 1) * (env.ctrl_hi - env.ctrl_lo)})
            obs, *_ = vec.step(a)
    return rec


@pytest.mark.parametrize("fmt,suffix", [("onnx", "onnx"), ("torchscript", "pt")])
def test_exported_policy_matches_the_torch_actor(tiny_t, tmp_path, fmt, suffix, monkeypatch):
    monkeypatch.setitem(tr.PRESETS, "quick", dataclasses.replace(tr.PRESETS["quick"], hidden_dims=(32, 32)))
    path = export_run(tiny_t, fmt, out=str(tmp_path / f"policy.{suffix}"))
    policy = ExportedPolicy(path)
    assert policy.kind == fmt and policy.input_names == ["joint_pos", "joint_vel", "tactile"]
    meta = policy.meta
    assert meta["task"] == "bottle_cap" and meta["method"] == "t" and len(meta["joint_names"]) == 24
    worst = 0.0
    for r in _recorded(tiny_t):
        actions, targets = policy(joint_pos=r["joint_pos"], joint_vel=r["joint_vel"], tactile=r["tactile"])
        worst = max(worst, float(np.abs(actions - r["actions"]).max()))
        np.testing.assert_allclose(targets, r["ctrl"], atol=1e-4)
    assert worst < 1e-4
    with pytest.raises(ValueError, match="joint_vel"):
        policy(joint_pos=np.zeros((1, 24)), joint_vel=np.zeros((1, 23)), tactile=np.zeros((1, 20)))


@pytest.mark.slow
def test_export_includes_a_frozen_encoder(tmp_path, monkeypatch):
    # T-Pretrain: a frozen tactile transformer (random weights here) in front of the actor
    monkeypatch.setitem(tr.PRESETS, "quick", dataclasses.replace(tr.PRESETS["quick"], num_steps_per_env=4,
                                                                 hidden_dims=(32, 32), save_interval=1))
    trainer = tr.train(RunConfig(task="bottle_cap", method="t_pretrain", num_envs=2, iterations=1, nthread=1,
                                 torch_threads=1, random_weights=True, out=str(tmp_path / "tp")), quiet=True)
    path = export_run(str(tmp_path / "tp"), "onnx")
    assert path.endswith("export/policy.onnx")
    env, vec = trainer.env, trainer.vec
    obs = vec.get_observations()
    policy = trainer.alg.get_policy().eval()
    with torch.inference_mode():
        want = policy(obs).numpy()
    got, _ = ExportedPolicy(path)(joint_pos=env.sim.qpos[:, env.hand_qadr], joint_vel=env.sim.qvel[:, env.hand_dadr],
                                  tactile=env._obs["tactile"])
    assert np.abs(got - want).max() < 1e-4
    import onnx

    ops = {n.op_type for n in onnx.load(path).graph.node}
    assert "Softmax" in ops  # the transformer's attention is inside the file


def test_export_without_checkpoint_or_of_a_non_export_file_names_the_fix(tmp_path, capsys):
    _tiny_run(tmp_path / "empty", iterations=0)
    assert main(["export", str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err
    assert "has no checkpoint" in err and "vtdex train --resume" in err
    bogus = tmp_path / "x.onnx"
    import onnx
    from onnx import TensorProto, helper

    g = helper.make_graph([helper.make_node("Identity", ["a"], ["b"])], "g",
                          [helper.make_tensor_value_info("a", TensorProto.FLOAT, [1])],
                          [helper.make_tensor_value_info("b", TensorProto.FLOAT, [1])])
    onnx.save(helper.make_model(g, ir_version=8, opset_imports=[helper.make_opsetid("", 17)]), str(bogus))
    with pytest.raises(ValueError, match="not a vtdexmanip policy export"):
        ExportedPolicy(str(bogus))


def test_parity_rollout_feeds_the_runs_own_rollout_to_the_file(tiny_t, tmp_path, monkeypatch):
    from vtdexmanip.sim2real.export import parity_rollout

    monkeypatch.setitem(tr.PRESETS, "quick", dataclasses.replace(tr.PRESETS["quick"], hidden_dims=(32, 32)))
    path = export_run(tiny_t, "onnx", out=str(tmp_path / "policy.onnx"))
    res = parity_rollout(tiny_t, path, steps=3, num_envs=2)
    assert res["torch"].shape == res["exported_actions"].shape == (6, 20) and res["kind"] == "onnx"
    assert res["max_abs_diff"] < 1e-4 and np.abs(res["torch"]).max() > 0
