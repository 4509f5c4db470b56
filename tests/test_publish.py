"""`vtdex publish`: a run copied to a small folder evaluates like the run; a resumable one continues it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

import vtdexmanip.rl.train as tr
from vtdexmanip.cli import main
from vtdexmanip.rl.checkpointing import load_checkpoint
from vtdexmanip.rl.evaluate import evaluate
from vtdexmanip.rl.publish import publish_run
from vtdexmanip.rl.train import RunConfig, train


@pytest.fixture
def run(tmp_path, monkeypatch) -> Path:
    monkeypatch.setitem(tr.PRESETS, "quick", tr.dataclasses.replace(tr.PRESETS["quick"], num_steps_per_env=4,
                                                                     hidden_dims=(16,), save_interval=50))
    out = tmp_path / "run"
    train(RunConfig(method="base", num_envs=2, iterations=2, nthread=1, out=str(out)), quiet=True)
    return out


def test_policy_only_publish_evaluates_like_the_run(tmp_path, run, capsys):
    pub = tmp_path / "pub"
    assert main(["publish", str(run), "--out", str(pub)]) == 0
    assert "at iteration 2" in capsys.readouterr().out
    manifest = json.loads((pub / "published.json").read_text())
    assert manifest["iteration"] == 2 and not manifest["resumable"]
    assert set(manifest["files"]) == {"config.json", "history.jsonl", "checkpoints/latest.pt"}
    state = load_checkpoint(str(pub))
    assert state["policy_only"] and "optimizer_state_dict" not in state["alg"]
    full = load_checkpoint(str(run))
    for k, v in full["alg"]["actor_state_dict"].items():
        assert torch.equal(state["alg"]["actor_state_dict"][k], v), k
    a = evaluate(str(run), "seen", episodes=1, num_envs=2, seed=3)
    b = evaluate(str(pub), "seen", episodes=1, num_envs=2, seed=3)
    assert a["splits"]["seen"]["objects"] == b["splits"]["seen"]["objects"]  # same actions, same episodes
    # evaluations travel by name (not hashed): an eval of the published folder adds one, the hashed files stay valid
    again = publish_run(str(run), str(tmp_path / "pub2"))
    assert again["evaluations"] == ["eval.json"] and "eval.json" not in again["files"]
    assert (tmp_path / "pub2" / "eval.json").is_file()
    # an existing folder is kept unless asked; a policy-only folder cannot be published as resumable
    assert main(["publish", str(run), "--out", str(pub)]) == 2
    assert "--overwrite" in capsys.readouterr().err
    with pytest.raises(ValueError, match="policy-only checkpoint"):
        publish_run(str(pub), str(tmp_path / "again"), resumable=True)
    with pytest.raises(ValueError, match="inside the run"):
        publish_run(str(run), str(run / "pub"))
    with pytest.raises(FileNotFoundError, match="no config.json"):
        publish_run(str(tmp_path / "nothing"), str(tmp_path / "x"))


def test_resumable_publish_continues_the_run(tmp_path, run):
    pub = tmp_path / "pub"
    publish_run(str(run), str(pub), resumable=True)
    train(RunConfig(method="base", num_envs=2, iterations=3, nthread=1), resume=str(pub), quiet=True)
    rows = [json.loads(line) for line in (pub / "history.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2, 3]
    assert load_checkpoint(str(pub))["iteration"] == 3


def test_an_earlier_checkpoint_is_published_with_the_history_up_to_it(tmp_path, monkeypatch):
    monkeypatch.setitem(tr.PRESETS, "quick", tr.dataclasses.replace(tr.PRESETS["quick"], num_steps_per_env=4,
                                                                     hidden_dims=(16,), save_interval=2))
    run = tmp_path / "run"
    train(RunConfig(method="base", num_envs=2, iterations=4, nthread=1, out=str(run)), quiet=True)
    with open(run / "history.jsonl", "a") as fh:
        fh.write('{"iteration": 5, "env_st')  # a killed run's half-written line
    pub = tmp_path / "pub"
    manifest = publish_run(str(run), str(pub), checkpoint=str(run / "checkpoints" / "model_2.pt"), resumable=True)
    assert manifest["iteration"] == 2
    rows = [json.loads(line) for line in (pub / "history.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2]
    train(RunConfig(method="base", num_envs=2, iterations=3, nthread=1), resume=str(pub), quiet=True)
    rows = [json.loads(line) for line in (pub / "history.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2, 3]
    # the run's own latest publishes all its complete rows
    publish_run(str(run), str(tmp_path / "pub_last"))
    rows = [json.loads(line) for line in (tmp_path / "pub_last" / "history.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2, 3, 4]
    full = [json.loads(line) for line in (run / "history.jsonl").read_text().splitlines()[:4]]
    assert rows[0].keys() == full[0].keys()
    for a, b in zip(rows, full):  # floats to 6 significant digits, the rest as it was
        for k, v in b.items():
            assert a[k] == pytest.approx(v, rel=1e-5, abs=1e-12) if isinstance(v, float) else a[k] == v, k


def _eval(folder, capsys, *extra):
    assert main(["eval", str(folder), "--split", "seen", "--episodes", "1", "--num-envs", "5", "--threads", "1",
                 "--mean-only", *extra]) == 0
    return capsys.readouterr().out


def test_eval_never_replaces_a_published_evaluation(tmp_path, monkeypatch, capsys):
    import re
    import shutil
    import subprocess

    monkeypatch.setitem(tr.PRESETS, "quick", tr.dataclasses.replace(tr.PRESETS["quick"], num_steps_per_env=4,
                                                                     hidden_dims=(16,), save_interval=50))
    run = tmp_path / "run"  # 10-step episodes: quick evaluations
    train(RunConfig(method="base", num_envs=2, iterations=1, nthread=1, out=str(run),
                    task_set={"episode_length": "10"}), quiet=True)
    evaluate(str(run), "seen", episodes=2, num_envs=5, seed=3)
    pub = tmp_path / "pub"
    publish_run(str(run), str(pub))
    recorded = (pub / "eval.json").read_bytes()
    out = _eval(pub, capsys)
    (new,) = [p for p in pub.glob("eval_*.json")]
    assert re.fullmatch(r"eval_\d{8}-\d{6}\.json", new.name)
    assert f"vtdex eval: {pub / 'eval.json'} is a published evaluation and stays as it is; this one is {new}" in out
    assert f"written: {new}" in out
    assert (pub / "eval.json").read_bytes() == recorded and json.loads(new.read_text())["episodes_per_object"] == 1
    assert _eval(pub, capsys) and len(list(pub.glob("eval_*.json"))) == 2  # the next one goes beside too
    # --out puts it elsewhere; the published folder stays as it is
    elsewhere = tmp_path / "mine"
    assert f"written: {elsewhere / 'eval.json'}" in _eval(pub, capsys, "--out", str(elsewhere))
    assert (pub / "eval.json").read_bytes() == recorded and len(list(pub.glob("eval_*.json"))) == 2
    # a folder without published.json whose eval.json git tracks (docs/results/reference): the same
    repo = tmp_path / "repo"
    ref = repo / "docs" / "results" / "reference" / "run"
    shutil.copytree(run, ref)
    subprocess.run(["git", "init", "-q", str(repo)], check=True)
    subprocess.run(["git", "-C", str(repo), "add", "docs/results/reference/run/eval.json"], check=True)
    tracked = (ref / "eval.json").read_bytes()
    assert "is a published evaluation and stays as it is" in _eval(ref, capsys)
    assert (ref / "eval.json").read_bytes() == tracked and len(list(ref.glob("eval_*.json"))) == 1
    # the user's own run (nothing published, nothing tracked) keeps its eval.json up to date
    mine = (run / "eval.json").read_bytes()
    assert f"written: {run / 'eval.json'}" in _eval(run, capsys)
    assert (run / "eval.json").read_bytes() != mine and not list(run.glob("eval_*.json"))


def test_the_published_reference_evaluation_counts_as_recorded():
    import subprocess

    from vtdexmanip.rl.evaluate import recorded_evaluation

    root = Path(__file__).resolve().parents[1]
    ref = root / "docs" / "results" / "reference" / "bottle_cap_t" / "eval.json"
    in_git = subprocess.run(["git", "-C", str(root), "ls-files", "--error-unmatch", str(ref)],
                            capture_output=True).returncode == 0
    if not in_git:
        pytest.skip("not a git checkout of the repository")
    assert recorded_evaluation(str(ref))  # tracked, no published.json
    assert recorded_evaluation(str(root / "docs" / "results" / "feasibility" / "bottle_cap" / "eval.json"))
