"""PPO on the device-resident env (``RunConfig(array_backend="torch")``, ``vtdex train --array-backend torch``).

Method t (tactile + proprio) on BottleCap, warp back end on Warp's CPU device, 8 worlds, 8 steps per env and
episodes cut to 5 steps (``task_set``) so that episodes finish inside every iteration: a torch-mode run trains,
writes history and checkpoints, resumes bit for bit (the torch mode's resets draw from a generator on the device,
which the checkpoint restores), and `evaluate` reads it; the same seed in numpy mode gives the same first
iteration within float32 round-off when the torch mode's resets are fed the numpy mode's draws (its own device
generator draws other numbers; tactile noise is off by default, so both draw nothing from their different noise
sources; the numpy mode computes observations and rewards in float64, the torch mode in float32). Every run
prints the measured differences.

The option's error (torch with the cpu back end) needs no kernels and runs in `make test`; the rest is marked
`warp` (`make test-gpu-parity`).
"""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch

from vtdexmanip.cli import main
from vtdexmanip.rl.train import RunConfig, load_checkpoint, train

EPISODE = {"episode_length": "5"}
PARITY_TOL = {"rel": 1e-4, "abs": 1e-6}
"""First-iteration statistics numpy vs torch mode (measured: about 1e-7 relative)."""


def test_torch_array_backend_needs_warp(capsys):
    with pytest.raises(ValueError, match="--backend warp --array-backend torch"):
        RunConfig(method="t", array_backend="torch")
    with pytest.raises(ValueError, match="'numpy' or 'torch'"):
        RunConfig(method="t", backend="warp", array_backend="jax")
    assert main(["train", "--method", "t", "--array-backend", "torch", "--iterations", "0",
                 "--out", "/nonexistent/never-written"]) == 2
    assert "--backend warp --array-backend torch" in capsys.readouterr().err


@pytest.fixture
def tiny(monkeypatch):
    import vtdexmanip.rl.train as tr

    monkeypatch.setitem(tr.PRESETS, "quick", dataclasses.replace(tr.PRESETS["quick"], num_steps_per_env=8,
                                                                     save_interval=1, hidden_dims=(32, 32)))


def _cfg(out, array_backend, iterations):
    return RunConfig(method="t", num_envs=8, iterations=iterations, nthread=1, backend="warp", device="cpu",
                     array_backend=array_backend, task_set=dict(EPISODE), out=str(out))


def _rows(run):
    return [json.loads(line) for line in open(run / "history.jsonl")]


@pytest.mark.warp
def test_torch_mode_run_trains_resumes_and_evaluates(tmp_path, tiny):
    from vtdexmanip.rl.evaluate import evaluate

    part = tmp_path / "part"
    trainer = train(_cfg(part, "torch", 2), quiet=True)
    assert trainer.vec.device == "cpu" and next(trainer.alg.actor.parameters()).device.type == "cpu"
    # the adapter hands rsl_rl the env's tensors and the log's reward terms as device tensors (no host floats)
    obs, reward, dones, extras = trainer.vec.step(torch.zeros(8, trainer.env.num_actions))
    assert all(isinstance(v, torch.Tensor) for v in (reward, dones, extras["time_outs"], obs["tactile"]))
    assert all(isinstance(v, torch.Tensor) and v.ndim == 0
               for k, v in extras["log"].items() if k.startswith("/reward_terms/"))
    rows = _rows(part)
    assert [r["iteration"] for r in rows] == [1, 2]
    assert all(r["episodes_this_iteration"] > 0 and 0.0 <= r["success_rate"] <= 1.0 for r in rows)
    assert all(r["mean_return"] is not None and "reward_terms/velocity" in r for r in rows)
    state = load_checkpoint(str(part))
    assert state["iteration"] == 2 and len(state["finished"]["success"]) == sum(r["episodes_this_iteration"]
                                                                               for r in rows)
    assert json.load(open(part / "config.json"))["run"]["array_backend"] == "torch"

    resumed = train(RunConfig(iterations=3), resume=str(part), quiet=True)
    full = train(_cfg(tmp_path / "full", "torch", 3), quiet=True)
    assert resumed.iteration == 3 and [r["iteration"] for r in _rows(part)] == [1, 2, 3]
    a, b = full.alg.actor.state_dict(), resumed.alg.actor.state_dict()
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)
    assert _rows(part)[-1]["mean_reward"] == _rows(tmp_path / "full")[-1]["mean_reward"]

    result = evaluate(str(part), split="seen", episodes=1, num_envs=None)
    host = evaluate(str(part), split="seen", episodes=1, array_backend="numpy")
    seen = result["splits"]["seen"]
    print(f"\neval torch mode: success {seen['success_rate']:.3f} over {seen['episodes']} episodes; "
          f"numpy mode: {host['splits']['seen']['success_rate']:.3f}")
    assert seen["episodes"] == host["splits"]["seen"]["episodes"] > 0
    for name, obj in seen["objects"].items():
        assert obj["episodes"] == 1
        assert obj["mean_progress_max"] == pytest.approx(host["splits"]["seen"]["objects"][name]["mean_progress_max"],
                                                         rel=1e-3, abs=1e-4)


@pytest.mark.warp
def test_numpy_and_torch_mode_agree_on_the_first_iteration(tmp_path, tiny, numpy_reset_draws):
    rows = {}
    for mode in ("numpy", "torch"):
        train(_cfg(tmp_path / mode, mode, 1), quiet=True)
        rows[mode] = _rows(tmp_path / mode)[0]
    keys = [k for k, v in rows["numpy"].items() if isinstance(v, float) and not k.endswith("_s")]
    assert {"mean_reward", "mean_return", "success_rate", "loss/value", "reward_terms/velocity"} <= set(keys)
    assert rows["numpy"]["episodes_this_iteration"] == rows["torch"]["episodes_this_iteration"] > 0
    diffs = {k: abs(rows["numpy"][k] - rows["torch"][k]) / max(abs(rows["numpy"][k]), 1e-12) for k in keys}
    print("\nfirst iteration numpy vs torch mode, relative differences:",
          json.dumps({k: float(f"{v:.2e}") for k, v in diffs.items()}))
    for k in keys:
        assert rows["torch"][k] == pytest.approx(rows["numpy"][k], **PARITY_TOL), k
