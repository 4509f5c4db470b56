"""`vtdex distill`: DAgger with rsl_rl's Distillation, student runs that eval/export read, exact resume."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch

import vtdexmanip.rl.train as tr
from vtdexmanip.cli import main
from vtdexmanip.rl.train import RunConfig, load_checkpoint
from vtdexmanip.sim2real.distill import distill


@pytest.fixture()
def tiny(monkeypatch):
    monkeypatch.setitem(tr.PRESETS, "quick", dataclasses.replace(tr.PRESETS["quick"], num_steps_per_env=4,
                                                                 hidden_dims=(32, 32), save_interval=1))


@pytest.fixture()
def teacher(tmp_path, tiny):
    tr.train(RunConfig(task="bottle_cap", method="t", num_envs=2, iterations=1, nthread=1, torch_threads=1,
                       out=str(tmp_path / "teacher"), dr={"schedule_steps": 10}), quiet=True)
    return str(tmp_path / "teacher")


def _student(teacher, out, iterations, **kw):
    return distill(teacher, "v_t", out=str(out), quiet=True, iterations=iterations, num_envs=2, image_size=32,
                   torch_threads=1, num_steps_per_env=4, gradient_length=2, **kw)


def test_student_learns_from_the_teacher_and_is_a_run_eval_reads(teacher, tmp_path, monkeypatch):
    full = _student(teacher, tmp_path / "full", 1)
    # the teacher's weights are the teacher run's, frozen
    t_state = load_checkpoint(teacher)["alg"]["actor_state_dict"]
    for k, v in full.alg.teacher.state_dict().items():
        torch.testing.assert_close(v, t_state[k], rtol=0, atol=0)
    assert full.env.dr.object_colors and full.env.dr.schedule_steps == 10  # the teacher's DR + colours
    cfg = json.loads((tmp_path / "full" / "config.json").read_text())
    assert cfg["run"]["method"] == "v_t" and cfg["distill"]["teacher"].endswith("teacher")
    rows = [json.loads(x) for x in (tmp_path / "full" / "history.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1] and rows[-1]["loss/behavior"] > 0
    assert rows[-1]["action_mse_to_teacher"] > 0
    # eval reads a student run like any other (nominal simulator, no augmentation); a 3-step episode here
    from vtdexmanip.rl.evaluate import evaluate
    from vtdexmanip.tasks.bottle_cap import BottleCapTask

    monkeypatch.setattr(BottleCapTask, "episode_length", 3)
    res = evaluate(str(tmp_path / "full"), episodes=1, num_envs=1, objects=["water_500ml"])
    assert res["method"] == "v_t" and res["splits"]["objects"]["episodes"] == 1 and res["iteration"] == 1
    # a PPO resume of a student run names the right command
    assert main(["train", "--resume", str(tmp_path / "full")]) == 2


@pytest.mark.slow
def test_distillation_resumes_bit_identically(teacher, tmp_path):
    full = _student(teacher, tmp_path / "full", 2)
    _student(teacher, tmp_path / "part", 1)
    resumed = distill(None, None, resume=str(tmp_path / "part"), quiet=True, iterations=2)
    assert resumed.iteration == 2
    a, b = full.alg.get_policy().state_dict(), resumed.alg.get_policy().state_dict()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0)
    rows = [json.loads(x) for x in (tmp_path / "part" / "history.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2]


def test_bad_teachers_and_students_are_refused(teacher, tmp_path, capsys):
    assert main(["distill", "--teacher", teacher, "--method", "v_t", "--task", "faucet", "--out",
                 str(tmp_path / "s")]) == 2
    assert "trained on task 'bottle_cap', not 'faucet'" in capsys.readouterr().err
    assert main(["distill", "--teacher", teacher, "--method", "t", "--out", str(tmp_path / "s")]) == 2
    assert "sees no images" in capsys.readouterr().err
    assert main(["distill", "--teacher", str(tmp_path / "nothing"), "--method", "v_t"]) == 2
    assert "not a run folder" in capsys.readouterr().err
    assert main(["distill", "--resume", teacher]) == 2
    assert "is a PPO run" in capsys.readouterr().err


def test_sigterm_finishes_the_iteration_saves_and_resumes(teacher, tmp_path, monkeypatch):
    import os
    import signal

    from vtdexmanip.sim2real import distill as dmod

    before = signal.getsignal(signal.SIGTERM)
    calls = {"n": 0}
    step = dmod.RslRlVecEnv.step

    def step_then_signal(self, actions):
        calls["n"] += 1
        if calls["n"] == 6:  # inside iteration 2 (4 steps per iteration)
            os.kill(os.getpid(), signal.SIGTERM)
        return step(self, actions)

    monkeypatch.setattr(dmod.RslRlVecEnv, "step", step_then_signal)
    d = _student(teacher, tmp_path / "s", 5, save_interval=100)  # no periodic save before the signal's
    assert d.interrupted == "SIGTERM" and d.iteration == 2
    assert load_checkpoint(str(tmp_path / "s"))["iteration"] == 2
    assert signal.getsignal(signal.SIGTERM) == before
    monkeypatch.setattr(dmod.RslRlVecEnv, "step", step)
    resumed = distill(None, None, resume=str(tmp_path / "s"), quiet=True, iterations=3)
    assert resumed.iteration == 3 and resumed.interrupted is None
    rows = [json.loads(x) for x in (tmp_path / "s" / "history.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2, 3]
