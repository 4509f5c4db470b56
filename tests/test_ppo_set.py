"""`vtdex train --ppo-set KEY=VALUE`: PPO preset overrides, typed, checked before anything runs, stored in the
run and kept on resume."""

from __future__ import annotations

import dataclasses
import json

import pytest

import vtdexmanip.rl.train as tr
from vtdexmanip.cli import main
from vtdexmanip.rl.env_factory import rsl_train_cfg
from vtdexmanip.rl.run_config import PRESETS, RunConfig, preset_with, run_config_from_dir


def test_values_take_the_fields_types_and_the_rest_is_kept():
    p = preset_with(PRESETS["quick"], {"desired_kl": "0.008", "num_mini_batches": "8", "hidden_dims": "512,256"})
    assert p.desired_kl == 0.008 and p.num_mini_batches == 8 and isinstance(p.num_mini_batches, int)
    assert p.hidden_dims == (512, 256)
    assert p.learning_rate == PRESETS["quick"].learning_rate and p.num_envs == PRESETS["quick"].num_envs
    assert PRESETS["quick"].desired_kl == 0.016  # the preset itself is untouched
    assert preset_with(PRESETS["quick"], {"entropy_coef": "-0.005"}).entropy_coef == -0.005  # narrows the std
    cfg = RunConfig(task="handover", num_envs=32, ppo_set={"learning_rate": "1e-4"})
    assert cfg.resolved_preset().learning_rate == 1e-4 and cfg.resolved_preset().num_envs == 32


@pytest.mark.parametrize("overrides, message", [
    ({"desired_k": "0.01"}, r"no field 'desired_k' \(did you mean 'desired_kl'\?\); its fields: num_steps_per_env"),
    ({"num_envs": "512"}, r"--ppo-set num_envs: use --num-envs for it"),
    ({"iterations": "10"}, r"--ppo-set iterations: use --iterations for it"),
    ({"learning_rate": "fast"}, r"learning_rate='fast': expected a finite number >= 0 \(default 0.0003\)"),
    ({"learning_rate": "nan"}, r"expected a finite number"),
    ({"value_loss_coef": "-1"}, r"value_loss_coef='-1': expected a finite number >= 0"),
    ({"entropy_coef": "inf"}, r"entropy_coef='inf': expected a finite number \(default 0.0\)"),
    ({"num_mini_batches": "0"}, r"num_mini_batches='0': expected a positive integer \(default 4\)"),
    ({"hidden_dims": "256,x"}, r"hidden_dims='256,x': expected positive integers separated by commas"),
])
def test_bad_overrides_name_the_field_and_the_fix(overrides, message):
    with pytest.raises(ValueError, match=message):
        preset_with(PRESETS["quick"], overrides)


def test_a_run_records_its_ppo_settings_and_resume_keeps_them(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(tr.PRESETS, "quick", dataclasses.replace(tr.PRESETS["quick"], num_steps_per_env=4,
                                                                 hidden_dims=(16,), save_interval=50))
    run = tmp_path / "run"
    assert main(["train", "--task", "lever", "--num-envs", "2", "--iterations", "1", "--threads", "1",
                 "--ppo-set", "desired_kl=0.008", "--ppo-set", "hidden_dims=8,8", "--out", str(run), "--quiet"]) == 0
    data = json.loads((run / "config.json").read_text())
    assert data["run"]["ppo_set"] == {"desired_kl": "0.008", "hidden_dims": "8,8"}
    assert data["preset"]["desired_kl"] == 0.008 and data["preset"]["hidden_dims"] == [8, 8]
    assert run_config_from_dir(str(run)).resolved_preset().hidden_dims == (8, 8)
    cfg = rsl_train_cfg(run_config_from_dir(str(run)).resolved_preset(), "base")
    assert cfg["algorithm"]["desired_kl"] == 0.008 and cfg["actor"]["hidden_dims"] == [8, 8]
    # resume: the saved settings, one more iteration, and the saved policy (8, 8) loads into them
    assert main(["train", "--resume", str(run), "--iterations", "2", "--threads", "1", "--quiet"]) == 0
    assert len((run / "history.jsonl").read_text().splitlines()) == 2
    capsys.readouterr()
    assert main(["train", "--resume", str(run), "--ppo-set", "desired_kl=0.02"]) == 2
    assert "--ppo-set cannot change a resumed run" in capsys.readouterr().err
    assert main(["train", "--task", "lever", "--ppo-set", "desird_kl=0.02", "--out", str(tmp_path / "x")]) == 2
    assert "did you mean 'desired_kl'" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
