"""`vtdex train --init-from RUN`: a new run that starts from another run's policy (fine-tuning, e.g. a
feasibility specialist on one object)."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch

import vtdexmanip.rl.train as tr
from vtdexmanip.cli import main
from vtdexmanip.rl.checkpointing import load_checkpoint


@pytest.fixture
def tiny(monkeypatch):
    monkeypatch.setitem(tr.PRESETS, "quick", dataclasses.replace(tr.PRESETS["quick"], num_steps_per_env=4,
                                                                 hidden_dims=(16,), save_interval=50))


def _train(*args):
    return main(["train", "--task", "bottle_cap", "--num-envs", "2", "--threads", "1", "--quiet", *args])


def test_a_new_run_starts_from_the_source_policy_on_its_own_objects(tmp_path, tiny):
    src, dst = tmp_path / "src", tmp_path / "dst"
    assert _train("--iterations", "2", "--out", str(src)) == 0
    source = load_checkpoint(str(src))["alg"]["actor_state_dict"]
    assert _train("--iterations", "0", "--init-from", str(src), "--object", "juice_1l", "--out", str(dst)) == 0
    cfg = json.loads((dst / "config.json").read_text())["run"]
    assert cfg["init_from"] == str(src) and cfg["objects"] == ["juice_1l"]
    assert _train("--iterations", "1", "--init-from", str(src), "--object", "juice_1l", "--out",
                  str(tmp_path / "one")) == 0
    state = load_checkpoint(str(tmp_path / "one"))
    assert state["iteration"] == 1  # its own count, not the source's 2
    moved = [k for k, v in state["alg"]["actor_state_dict"].items()
             if v.dtype.is_floating_point and not torch.equal(v, source[k])]
    assert moved  # one PPO update on top of the source
    # a fresh run from scratch (another seed: another init) differs from the source by far more than one update does
    assert _train("--iterations", "1", "--seed", "1", "--object", "juice_1l", "--out", str(tmp_path / "fresh")) == 0
    fresh = load_checkpoint(str(tmp_path / "fresh"))["alg"]["actor_state_dict"]
    key = next(k for k in source if k.endswith("weight"))
    assert (state["alg"]["actor_state_dict"][key] - source[key]).abs().max() < (fresh[key] - source[key]).abs().max()


def test_bad_sources_are_refused_with_the_fix(tmp_path, tiny, capsys):
    src = tmp_path / "src"
    assert _train("--iterations", "1", "--out", str(src)) == 0
    assert main(["train", "--task", "lever", "--num-envs", "2", "--iterations", "1", "--threads", "1", "--quiet",
                 "--init-from", str(src), "--out", str(tmp_path / "lever")]) == 2
    assert "is a checkpoint of task 'bottle_cap'" in capsys.readouterr().err
    assert _train("--iterations", "1", "--actor-privileged", "--init-from", str(src),
                  "--out", str(tmp_path / "priv")) == 2
    assert "does not fit this policy architecture" in capsys.readouterr().err
    assert _train("--iterations", "1", "--init-from", str(tmp_path / "nowhere"), "--out", str(tmp_path / "x")) == 2
    assert "no checkpoint at" in capsys.readouterr().err and not (tmp_path / "x").exists()
    assert main(["train", "--resume", str(src), "--init-from", str(src), "--iterations", "2", "--quiet"]) == 2
    assert "give one of --resume and --init-from" in capsys.readouterr().err
