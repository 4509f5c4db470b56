import json

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from vtdexmanip.cli import main
from vtdexmanip.envs import VTDexSingleEnv, register_all
from vtdexmanip.rl.adapter import RslRlVecEnv
from vtdexmanip.rl.train import RunConfig, Trainer, load_checkpoint, train
from vtdexmanip.tasks.base import EnvConfig, VTDexEnv
from vtdexmanip.tasks.bottle_cap import BottleCapTask


def test_gymnasium_checker_passes():
    env = VTDexSingleEnv("bottle_cap")
    check_env(env, skip_render_check=True)
    register_all()
    single = gym.make("VTDex-BottleCap-v0")
    obs, _ = single.reset(seed=1)
    assert obs["proprio"].shape == (48,)
    vec = gym.make_vec("VTDex-BottleCap-v0", num_envs=3, vectorization_mode="vector_entry_point")
    obs, _ = vec.reset(seed=0)
    assert obs["tactile"].shape == (3, 20)
    assert vec.observation_space.contains(obs)


def test_rsl_rl_adapter_groups_and_timeouts():
    env = VTDexEnv(BottleCapTask(), EnvConfig(num_envs=2, nthread=1))
    vec = RslRlVecEnv(env, groups=("proprio", "tactile"))
    td = vec.get_observations()
    assert set(td.keys()) == {"proprio", "tactile"} and td["proprio"].shape == (2, 48)
    env.progress_buf[:] = env.episode_length - 1
    _, rew, dones, extras = vec.step(torch.zeros(2, 20))
    assert dones.tolist() == [1, 1] and extras["time_outs"].tolist() == [True, True]
    assert "/reward_terms/velocity" in extras["log"]


def _small(out, iterations):
    return RunConfig(method="t", num_envs=4, iterations=iterations, nthread=1, out=str(out))


def test_resume_continues_exactly(tmp_path, monkeypatch):
    import vtdexmanip.rl.train as tr

    monkeypatch.setitem(tr.PRESETS, "quick", tr.dataclasses.replace(tr.PRESETS["quick"], num_steps_per_env=8,
                                                                     save_interval=1, hidden_dims=(32, 32)))
    full = train(_small(tmp_path / "full", 3), quiet=True)
    train(_small(tmp_path / "part", 2), quiet=True)
    resumed = train(RunConfig(iterations=3), resume=str(tmp_path / "part"), quiet=True)
    assert resumed.iteration == 3
    a = full.alg.actor.state_dict()
    b = resumed.alg.actor.state_dict()
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)
    rows = [json.loads(line) for line in open(tmp_path / "part" / "history.jsonl")]
    assert [r["iteration"] for r in rows] == [1, 2, 3]
    state = load_checkpoint(str(tmp_path / "part"))
    assert state["iteration"] == 3


def test_checkpoint_errors(tmp_path, monkeypatch):
    import vtdexmanip.rl.train as tr

    monkeypatch.setitem(tr.PRESETS, "quick", tr.dataclasses.replace(tr.PRESETS["quick"], num_steps_per_env=4,
                                                                     hidden_dims=(16,)))
    train(_small(tmp_path / "r", 1), quiet=True)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="unreadable"):
        load_checkpoint(str(bad))
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        load_checkpoint(str(tmp_path / "nowhere"))
    other = Trainer(RunConfig(method="t", num_envs=4, nthread=1, out=str(tmp_path / "o")), quiet=True)
    monkeypatch.setitem(tr.PRESETS, "quick", tr.dataclasses.replace(tr.PRESETS["quick"], hidden_dims=(64, 64)))
    other = Trainer(RunConfig(method="t", num_envs=4, nthread=1, out=str(tmp_path / "o")), quiet=True)
    with pytest.raises(ValueError, match="does not fit this policy architecture"):
        other.load(str(tmp_path / "r"))


def test_cli_tasks_json_and_errors(capsys):
    assert main(["tasks", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    bottle = [r for r in rows if r["task"] == "bottle_cap"][0]
    assert (len(bottle["seen"]), len(bottle["unseen"]), bottle["episode_length"]) == (10, 5, 500)
    assert main(["train", "--task", "bottle"]) == 2
    assert "Did you mean 'bottle_cap'" in capsys.readouterr().err
    assert main(["train", "--method", "nope"]) == 2
    assert "unknown method" in capsys.readouterr().err


def test_eval_writes_json(tmp_path, monkeypatch):
    import vtdexmanip.rl.train as tr

    monkeypatch.setitem(tr.PRESETS, "quick", tr.dataclasses.replace(tr.PRESETS["quick"], num_steps_per_env=4,
                                                                     hidden_dims=(16,)))
    train(_small(tmp_path / "r", 1), quiet=True)
    from vtdexmanip.tasks import bottle_cap

    monkeypatch.setattr(bottle_cap.BottleCapTask, "default_config",
                        classmethod(lambda cls: bottle_cap.BottleCapConfig(episode_length=20)))
    assert main(["eval", str(tmp_path / "r"), "--episodes", "2", "--json"]) == 0
    result = json.loads((tmp_path / "r" / "eval.json").read_text())
    assert set(result["splits"]) == {"seen", "unseen"}
    assert len(result["splits"]["unseen"]["objects"]) == 5
    assert all(o["episodes"] == 2 for o in result["splits"]["seen"]["objects"].values())
    assert 0.0 <= result["splits"]["seen"]["success_rate"] <= 1.0
