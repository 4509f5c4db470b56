"""Runs loaded the short way: `load_policy(run_dir)` without a trainer, one set of encoders for all evaluation
splits, public env / adapter accessors, one `TactileConfig` from the command line to the env, old config.json."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch

import vtdexmanip.rl.train as tr
from vtdexmanip.cli import build_parser, main
from vtdexmanip.rl.checkpointing import RunPolicy, load_policy
from vtdexmanip.rl.run_config import run_config_from_dir
from vtdexmanip.rl.env_factory import build_run_env
from vtdexmanip.rl.train import RunConfig, Trainer, load_checkpoint, train
from vtdexmanip.tactile import TactileConfig

REFERENCE = Path(__file__).resolve().parents[1] / "docs" / "results" / "reference" / "bottle_cap_t"


@pytest.fixture
def tiny(monkeypatch):
    monkeypatch.setitem(tr.PRESETS, "quick", tr.dataclasses.replace(tr.PRESETS["quick"], num_steps_per_env=4,
                                                                     hidden_dims=(16,), save_interval=50))


def _cfg(out: Path, iterations: int, **kw) -> RunConfig:
    return RunConfig(method="t", num_envs=2, iterations=iterations, nthread=1, out=str(out), **kw)


def test_load_policy_acts_like_the_trainers_policy(tmp_path, tiny):
    run = tmp_path / "run"
    train(_cfg(run, 2), quiet=True)
    trainer = Trainer(run_config_from_dir(str(run)), quiet=True)
    tr.load_policy(trainer.alg, load_checkpoint(str(run)))  # the earlier form still loads into an algorithm
    obs = trainer.vec.get_observations()
    expected = trainer.alg.get_policy()(obs)
    policy = load_policy(str(run))  # builds its own one-env env only to learn the shapes
    assert isinstance(policy, RunPolicy) and policy.iteration == 2 and not policy.actor.training
    with torch.inference_mode():
        torch.testing.assert_close(policy(obs), expected, rtol=0, atol=0)
    with torch.inference_mode():  # sampled actions: around the mean, from torch's RNG
        torch.manual_seed(0)
        a = policy(obs, stochastic=True)
        torch.manual_seed(0)
        torch.testing.assert_close(policy(obs, stochastic=True), a, rtol=0, atol=0)
        assert (a - expected).abs().max() > 1e-3
    policy2 = load_policy(run, obs=obs, num_actions=trainer.env.num_actions)
    with torch.inference_mode():
        torch.testing.assert_close(policy2(obs), expected, rtol=0, atol=0)


def test_eval_both_splits_builds_no_trainer_and_encoders_once(tmp_path, tiny, monkeypatch, capsys):
    run = tmp_path / "run"
    train(_cfg(run, 1), quiet=True)
    from rsl_rl.algorithms import PPO

    from vtdexmanip.models import encoders
    from vtdexmanip.tasks import bottle_cap

    def refuse(*a, **k):
        raise AssertionError("evaluation must not build a trainer / PPO")

    monkeypatch.setattr(Trainer, "__init__", refuse)
    monkeypatch.setattr(PPO, "construct_algorithm", staticmethod(refuse))
    built = []
    init = encoders.FeaturePipeline.__init__
    monkeypatch.setattr(encoders.FeaturePipeline, "__init__", lambda self, *a, **k: (built.append(1), init(self, *a, **k))[1])
    monkeypatch.setattr(bottle_cap.BottleCapTask, "default_config",
                        classmethod(lambda cls: bottle_cap.BottleCapConfig(episode_length=10)))
    assert main(["eval", str(run), "--split", "both", "--episodes", "1", "--mean-only", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)  # stdout holds the JSON only
    assert set(result["splits"]) == {"seen", "unseen"} and len(built) == 1
    assert result["tactile"] == TactileConfig().to_dict()


def test_public_accessors(tmp_path):
    env, vec, _ = build_run_env(RunConfig(method="t"), 2, 0)
    assert env.last_episode is None
    obs = env.observations
    obs["proprio"][:] = 99.0  # a copy: the env's own observation is untouched
    assert (env.observations["proprio"] != 99.0).all()
    env.progress_buf[:] = env.episode_length - 1
    vec.step(torch.zeros(2, env.num_actions))
    assert env.last_episode is not None and env.last_episode["length"].tolist() == [env.episode_length] * 2
    state = env.get_state()
    before = vec.get_observations().clone()
    vec.step(torch.ones(2, env.num_actions))
    env.set_state(state)
    torch.testing.assert_close(vec.sync_observations(), before)


def test_reference_run_config_loads(tmp_path):
    cfg = run_config_from_dir(str(REFERENCE))
    assert isinstance(cfg.tactile, TactileConfig) and cfg.tactile == TactileConfig()
    assert cfg.out == str(REFERENCE) and cfg.checkpoint_minutes == 2.0  # not in that old config.json
    data = json.loads((REFERENCE / "config.json").read_text())
    data["run"]["tactile"] = {"threshold": 0.02, "hysteresis": [0.1, 0.3]}
    data["run"]["option_of_a_later_version"] = 1
    (tmp_path / "config.json").write_text(json.dumps(data))
    with pytest.warns(RuntimeWarning, match="option_of_a_later_version"):
        cfg = run_config_from_dir(str(tmp_path))
    assert cfg.tactile == TactileConfig(threshold=0.02, hysteresis=(0.1, 0.3))
    assert RunConfig(tactile={"mask": "tac"}).tactile == TactileConfig(mask="tac")  # dicts are still accepted
    with pytest.raises(ValueError, match="unknown tactile option"):
        TactileConfig.from_dict({"thresold": 0.1})
    tc = TactileConfig(noise_std=0.1)  # still readable like the dict it used to be
    assert dict(tc) == tc.to_dict() and tc["noise_std"] == 0.1 and tc.get("mask") is None and tc.get("x", 1) == 1
    with pytest.raises(KeyError):
        tc["x"]


def test_tactile_options_from_the_command_line(tmp_path, tiny, capsys):
    parser = build_parser()
    from vtdexmanip.cli import _tactile_config

    args = parser.parse_args(["train", "--tac-noise", "0.05", "--tac-hysteresis", "0.1", "0.2"])
    assert _tactile_config(args) == TactileConfig(noise_std=0.05, hysteresis=(0.1, 0.2))
    args = parser.parse_args(["train"])
    assert _tactile_config(args) == TactileConfig()
    run = tmp_path / "run"
    assert main(["train", "--out", str(run), "--method", "t", "--num-envs", "2", "--threads", "1", "--quiet",
                 "--iterations", "1", "--tac-threshold", "0.02"]) == 0
    saved = json.loads((run / "config.json").read_text())["run"]["tactile"]
    assert saved == {"threshold": 0.02, "noise_std": 0.0, "hysteresis": None, "mask": None}
    capsys.readouterr()
    assert main(["eval", str(run), "--split", "unseen", "--episodes", "1", "--num-envs", "5", "--tac-noise",
                 "0.05", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["file"].endswith("eval_noise_std=0.05_threshold=0.02.json")
    assert result["tactile"] == {"threshold": 0.02, "noise_std": 0.05, "hysteresis": None, "mask": None}


def test_reference_run_evaluates_without_a_trainer(tmp_path, monkeypatch):
    run = tmp_path / "ref"
    shutil.copytree(REFERENCE, run)
    from vtdexmanip.rl.evaluate import evaluate
    from vtdexmanip.tasks import bottle_cap

    monkeypatch.setattr(Trainer, "__init__", lambda *a, **k: (_ for _ in ()).throw(AssertionError("no trainer")))
    monkeypatch.setattr(bottle_cap.BottleCapTask, "default_config",
                        classmethod(lambda cls: bottle_cap.BottleCapConfig(episode_length=5)))
    result = evaluate(str(run), split="unseen", episodes=1, num_envs=5)
    assert result["iteration"] == 300 and result["splits"]["unseen"]["episodes"] == 5


def test_view_rolls_out_a_run_without_a_trainer(tmp_path, monkeypatch):
    import imageio.v2 as imageio

    monkeypatch.setattr(Trainer, "__init__", lambda *a, **k: (_ for _ in ()).throw(AssertionError("no trainer")))
    assert main(["view", "--run", str(REFERENCE), "--steps", "4", "--size", "48", "--out",
                 str(tmp_path / "r.gif")]) == 0
    assert len(imageio.mimread(tmp_path / "r.gif")) == 2


def test_bench_evaluation_conditions_override_the_runs_tactile_config(tmp_path, monkeypatch):
    from vtdexmanip.bench.grid import EvalCondition, RunSpec
    from vtdexmanip.bench.job import check_resumable, evaluate_run
    from vtdexmanip.tasks import bottle_cap

    run = tmp_path / "ref"
    shutil.copytree(REFERENCE, run)
    monkeypatch.setattr(bottle_cap.BottleCapTask, "default_config",
                        classmethod(lambda cls: bottle_cap.BottleCapConfig(episode_length=5)))
    spec = RunSpec(grid="g", task="bottle_cap", method="t", seed=0, variant="default", run_dir=str(run),
                   train={}, evals=[EvalCondition(), EvalCondition("noisy", tac_noise=0.1, tac_hysteresis=(0.1, 0.2))],
                   episodes=5, splits=["unseen"], eval_num_envs=5, eval_seed=1, cpus=1, gpus=0, custom={},
                   max_retries=0, est_steps_per_s=1.0, est_eval_steps_per_s=1.0, startup_s=0.0)
    out = evaluate_run(spec)
    assert out["conditions"]["default"]["tactile"] is None
    assert out["conditions"]["noisy"]["tactile"] == {"threshold": 0.01, "noise_std": 0.1, "hysteresis": (0.1, 0.2),
                                                     "mask": None}
    assert (run / "eval_hysteresis=(0.1,0.2)_noise_std=0.1_threshold=0.01.json").exists()
    with pytest.raises(ValueError, match="protocol: the run has 1, the grid asks 2"):
        check_resumable(spec)  # a grid of today's protocol never adopts a protocol 1 run
    cfg = json.loads((run / "config.json").read_text())
    cfg["run"].update(protocol=2, asymmetric=False)
    (run / "config.json").write_text(json.dumps(cfg))
    check_resumable(spec)  # the run's TactileConfig is compared field by field: no complaint
