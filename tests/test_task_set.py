"""`vtdex train --task-set KEY=VALUE`: task config overrides for calibration studies, stored in the run and
rebuilt by everything that loads it."""

from __future__ import annotations

import dataclasses
import json

import pytest

import vtdexmanip.rl.train as tr
from vtdexmanip.cli import main
from vtdexmanip.rl.run_config import run_config_from_dir
from vtdexmanip.rl.env_factory import build_run_env
from vtdexmanip.rl.train import RunConfig
from vtdexmanip.tasks.registry import make_task, task_config_with


def test_overrides_are_typed_like_the_defaults_and_typos_name_the_fields():
    cfg = task_config_with("table_reorient", {"spin_clip": "2", "episode_length": "300"})
    assert cfg.spin_clip == 2.0 and isinstance(cfg.spin_clip, float) and cfg.episode_length == 300
    assert make_task("bottle_cap", overrides={"touch_gate": "false"}).config.touch_gate is False
    with pytest.raises(ValueError, match="no config field 'spin_clp' \\(did you mean 'spin_clip'\\?\\)"):
        task_config_with("table_reorient", {"spin_clp": 2})
    with pytest.raises(ValueError, match="spin_clip='fast' is not a float"):
        task_config_with("table_reorient", {"spin_clip": "fast"})


def test_one_reward_scale_is_set_and_the_others_kept():
    cfg = task_config_with("table_reorient", {"reward_scales.distance": "50", "spin_clip": "2"})
    default = task_config_with("table_reorient", {})
    assert cfg.reward_scales["distance"] == 50.0 and default.reward_scales["distance"] == 10.0
    assert {k: v for k, v in cfg.reward_scales.items() if k != "distance"} == \
        {k: v for k, v in default.reward_scales.items() if k != "distance"}
    task = make_task("table_reorient", overrides={"reward_scales.distance": "50"})
    assert task.config.reward_scales["distance"] == 50.0
    with pytest.raises(ValueError, match="reward_scales has no entry 'distanse'; its entries: distance, rotation"):
        task_config_with("table_reorient", {"reward_scales.distanse": "50"})
    with pytest.raises(ValueError, match="'spin_clip.x' names an entry of 'spin_clip', which is not a dict field"):
        task_config_with("table_reorient", {"spin_clip.x": "1"})
    with pytest.raises(ValueError, match="reward_scales.success='lots' is not a number"):
        task_config_with("table_reorient", {"reward_scales.success": "lots"})
    with pytest.raises(ValueError, match="must be finite"):
        task_config_with("table_reorient", {"reward_scales.success": "nan"})


def test_a_run_keeps_its_overrides_and_eval_rebuilds_them(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(tr.PRESETS, "quick", dataclasses.replace(tr.PRESETS["quick"], num_steps_per_env=4,
                                                                 hidden_dims=(16,), save_interval=50))
    run = tmp_path / "run"
    assert main(["train", "--task", "table_reorient", "--num-envs", "2", "--iterations", "1", "--threads", "1",
                 "--task-set", "spin_clip=2", "--out", str(run), "--quiet"]) == 0
    data = json.loads((run / "config.json").read_text())
    assert data["run"]["task_set"] == {"spin_clip": "2"} and data["task_config"]["spin_clip"] == 2.0
    env, _, _ = build_run_env(run_config_from_dir(str(run)), 1, 0)
    assert env.task.config.spin_clip == 2.0
    env.close()
    default, _, _ = build_run_env(RunConfig(task="table_reorient"), 1, 0)
    assert default.task.config.spin_clip == 10.0
    default.close()
    assert main(["train", "--resume", str(run), "--task-set", "spin_clip=3"]) == 2
    assert "--task-set cannot change a resumed run" in capsys.readouterr().err
    assert main(["train", "--task", "lever", "--task-set", "spin_clip=2", "--out", str(tmp_path / "x")]) == 2
    assert "task 'lever' has no config field 'spin_clip'" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    from vtdexmanip.calibrate import add_feasibility_policy  # a changed task proves nothing about the card's

    data["run"]["task_set"] = {"spin_clip": "2", "episode_length": "300"}  # spin_clip alone: reward-only, allowed
    (run / "config.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match="trained on a changed task .*: episode_length change more than its reward"):
        add_feasibility_policy({"task": "table_reorient"}, str(run))



@pytest.mark.parametrize("task, fields, overrides", [
    ("table_reorient", {"reward_scales", "spin_clip", "rotation_eps"},
     {"reward_scales.distance": "50", "spin_clip": "2", "rotation_eps": "0.3"}),
    ("handover", {"reward_scales", "dist_scale", "rot_scale", "temperature"},
     {"reward_scales.success": "1", "rot_scale": "0", "dist_scale": "20", "temperature": "0.5"}),
])
def test_reward_only_fields_change_the_reward_and_nothing_else(task, fields, overrides):
    """A feasibility controller trained with reward-only overrides (calibrate accepts it) sees the same
    physics, observations, success and termination as the benchmark's task."""
    import numpy as np

    from vtdexmanip.tasks.base import EnvConfig, VTDexEnv
    from vtdexmanip.tasks.registry import get_task_class

    cls = get_task_class(task)
    assert set(cls.reward_only_fields) == fields
    envs = [VTDexEnv(make_task(task, overrides=o), EnvConfig(num_envs=2, seed=3, nthread=1))
            for o in ({}, overrides)]
    for e in envs:
        e.reset()
    rng = np.random.default_rng(0)
    rewards = []
    for _ in range(15):
        a = rng.uniform(-1, 1, (2, envs[0].num_actions))
        out = [e.step(a) for e in envs]
        for k in range(len(out[0]) - 1):  # obs, reward, terminated, truncated (info last)
            if k == 1:
                rewards.append((np.asarray(out[0][1]), np.asarray(out[1][1])))
                continue
            a0, a1 = out[0][k], out[1][k]
            if isinstance(a0, dict):
                assert a0.keys() == a1.keys() and all(np.array_equal(a0[g], a1[g]) for g in a0)
            else:
                assert np.array_equal(a0, a1)
    assert any(not np.allclose(r0, r1) for r0, r1 in rewards)
    for e in envs:
        e.close()
