"""Run folders: never clobbered, resume checks, wall-time and signal checkpoints, logs without a terminal."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import vtdexmanip.rl.train as tr
from vtdexmanip.cli import main
from vtdexmanip.rl.train import RunConfig, Trainer, load_checkpoint, train


@pytest.fixture
def tiny(monkeypatch):
    monkeypatch.setitem(tr.PRESETS, "quick", tr.dataclasses.replace(tr.PRESETS["quick"], num_steps_per_env=4,
                                                                     hidden_dims=(16,), save_interval=50))


def _cfg(out: Path, iterations: int, **kw) -> RunConfig:
    return RunConfig(method="base", num_envs=2, iterations=iterations, nthread=1, out=str(out), **kw)


def _history(run: Path) -> list[dict]:
    rows = []
    for line in (run / "history.jsonl").read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except ValueError:  # a line cut short by kill -9
            pass
    return rows


def _train_args(run: Path, *extra: str) -> list[str]:
    return ["train", "--out", str(run), "--method", "base", "--num-envs", "2", "--threads", "1", "--quiet", *extra]


def test_existing_run_folder_is_refused_and_overwrite_keeps_it(tmp_path, tiny, capsys):
    run = tmp_path / "run"
    train(_cfg(run, 1), quiet=True)
    before = (run / "history.jsonl").read_text()
    with pytest.raises(ValueError, match=r"already holds a run .*--resume .*--overwrite"):
        train(_cfg(run, 1), quiet=True)
    assert main(_train_args(run, "--iterations", "1")) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert (run / "history.jsonl").read_text() == before, "a refused run must not touch the folder"

    assert main(_train_args(run, "--iterations", "2", "--overwrite")) == 0
    (old,) = tmp_path.glob("run.old-*")
    assert re.fullmatch(r"run\.old-\d{8}-\d{6}(-\d+)?", old.name)
    assert (old / "history.jsonl").read_text() == before and (old / "checkpoints" / "latest.pt").exists()
    assert [r["iteration"] for r in _history(run)] == [1, 2]
    assert f"moved the previous run {run} to {old}" in capsys.readouterr().err
    # a folder without a run in it (no config, history or checkpoint) is used as it is
    empty = tmp_path / "empty"
    (empty / "checkpoints").mkdir(parents=True)
    train(_cfg(empty, 1), quiet=True)
    assert not list(tmp_path.glob("empty.old-*"))


def test_resume_refuses_contradicting_options(tmp_path, tiny, capsys):
    run = tmp_path / "run"
    train(_cfg(run, 1, seed=4), quiet=True)
    cases = [(["--task", "lever"], "--task lever contradicts the run's task 'bottle_cap'"),
             (["--method", "t"], "--method t contradicts the run's method 'base'"),
             (["--seed", "0"], "--seed 0 contradicts the run's seed 4"),
             (["--num-envs", "8"], "--num-envs 8 contradicts the run's num_envs 2"),
             (["--array-backend", "torch"], "array_backend 'torch' keeps the env's tensors on the warp back end's device"),
             (["--out", str(tmp_path / "elsewhere")], f"--out {tmp_path / 'elsewhere'} is not the resumed run folder"),
             (["--overwrite"], "give only one of them")]
    for extra, message in cases:
        assert main(["train", "--resume", str(run), "--iterations", "2", "--quiet", *extra]) == 2, extra
        assert message in capsys.readouterr().err, extra
    assert [r["iteration"] for r in _history(run)] == [1]
    # the same values given explicitly are fine
    assert main(["train", "--resume", str(run), "--iterations", "2", "--quiet", "--seed", "4", "--method", "base",
                 "--out", str(run), "--array-backend", "numpy"]) == 0
    assert [r["iteration"] for r in _history(run)] == [1, 2]


def test_zero_iterations_writes_config_and_resume_without_checkpoint_starts_over(tmp_path, tiny, capsys):
    run = tmp_path / "run"
    assert main(_train_args(run, "--iterations", "-1")) == 2
    assert "--iterations must be >= 0" in capsys.readouterr().err
    assert main(_train_args(run, "--iterations", "0")) == 0
    out = capsys.readouterr().out
    assert "0 iterations" in out and (run / "config.json").exists() and not (run / "history.jsonl").exists()
    # a run that stopped before its first checkpoint (here with a stray history line) restarts at 0
    (run / "history.jsonl").write_text(json.dumps({"iteration": 1}) + "\n" + '{"iterat')
    assert main(["train", "--resume", str(run), "--iterations", "2", "--quiet"]) == 0
    assert "has no checkpoint yet" in capsys.readouterr().err
    assert [r["iteration"] for r in _history(run)] == [1, 2]
    assert load_checkpoint(str(run))["iteration"] == 2


def test_eval_num_envs_and_checkpoint_option(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(tr.PRESETS, "quick", tr.dataclasses.replace(tr.PRESETS["quick"], num_steps_per_env=4,
                                                                     hidden_dims=(16,), save_interval=1))
    run = tmp_path / "run"
    train(_cfg(run, 2), quiet=True)
    for n in ("0", "-3"):
        assert main(["eval", str(run), "--num-envs", n]) == 2
        assert "--num-envs must be >= 1" in capsys.readouterr().err
    ckpt = run / "checkpoints" / "model_1.pt"
    assert main(["eval", str(run), "--split", "unseen", "--episodes", "1", "--checkpoint", str(ckpt), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["iteration"] == 1 and result["checkpoint"] == str(ckpt)
    # a truncated latest.pt points at --checkpoint with the earlier files of the run
    latest = run / "checkpoints" / "latest.pt"
    latest.write_bytes(latest.read_bytes()[:100])
    assert main(["eval", str(run)]) == 2
    err = capsys.readouterr().err
    assert "unreadable" in err and f"vtdex eval {run} --checkpoint {run}/checkpoints/model_<it>.pt" in err
    assert "model_1.pt, model_2.pt" in err


def test_policy_only_checkpoint_evaluates_like_the_full_one_and_refuses_resume(tmp_path, tiny, capsys):
    run = tmp_path / "run"
    train(_cfg(run, 2), quiet=True)
    slim = tmp_path / "slim.pt"
    tr.policy_only_checkpoint(str(run / "checkpoints" / "latest.pt"), str(slim))
    assert slim.stat().st_size < (run / "checkpoints" / "latest.pt").stat().st_size
    results = []
    for ckpt in (run / "checkpoints" / "latest.pt", slim):
        assert main(["eval", str(run), "--split", "seen", "--episodes", "1", "--checkpoint", str(ckpt), "--json"]) == 0
        results.append(json.loads(capsys.readouterr().out)["splits"])
    assert results[0] == results[1]
    trainer = Trainer(_cfg(tmp_path / "other", 3), quiet=True)
    with pytest.raises(ValueError, match="holds only a policy"):
        trainer.load(str(slim))


def _signal_during_collection(monkeypatch, trainer: Trainer, at_iteration: int, signals: list[int]) -> None:
    step = trainer.vec.step

    def stepping(actions):
        if trainer.iteration == at_iteration and signals:
            os.kill(os.getpid(), signals.pop(0))
        return step(actions)

    monkeypatch.setattr(trainer.vec, "step", stepping)


def test_sigterm_finishes_the_iteration_saves_and_stops(tmp_path, tiny):
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    trainer = Trainer(_cfg(tmp_path / "run", 100), quiet=True)
    monkey = pytest.MonkeyPatch()
    _signal_during_collection(monkey, trainer, 2, [signal.SIGTERM])
    rows = trainer.train()
    monkey.undo()
    assert trainer.interrupted == "SIGTERM" and trainer.iteration == 3 and len(rows) == 3
    assert load_checkpoint(str(tmp_path / "run"))["iteration"] == 3
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before


def test_second_sigint_stops_collection_and_keeps_finished_iterations(tmp_path, tiny):
    trainer = Trainer(_cfg(tmp_path / "run", 100, checkpoint_minutes=0), quiet=True)
    monkey = pytest.MonkeyPatch()
    _signal_during_collection(monkey, trainer, 2, [signal.SIGINT, signal.SIGINT])
    with pytest.raises(KeyboardInterrupt):
        trainer.train()
    monkey.undo()
    assert trainer.interrupted == "SIGINT"
    assert load_checkpoint(str(tmp_path / "run"))["iteration"] == 2  # no save_interval or timed save was due


def test_kill_9_then_resume_continues_and_logs_plain_lines(tmp_path):
    """A real `vtdex train` killed with SIGKILL keeps its timed checkpoint; --resume continues from it.

    stdout is a pipe, so progress comes as plain flushed summary lines instead of a progress bar.
    """
    run = tmp_path / "run"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    base = [sys.executable, "-m", "vtdexmanip.cli", "train", "--task", "bottle_cap", "--method", "base",
            "--num-envs", "8", "--threads", "1", "--torch-threads", "1"]
    proc = subprocess.Popen(base + ["--out", str(run), "--iterations", "1000", "--checkpoint-minutes", "0.02"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, text=True)
    latest = run / "checkpoints" / "latest.pt"
    try:
        deadline = time.time() + 90
        while time.time() < deadline and proc.poll() is None:
            # kill once a timed checkpoint exists and at least one iteration ran after it
            if latest.exists() and len(_history(run)) > load_checkpoint(str(run))["iteration"]:
                break
            time.sleep(0.05)
        assert proc.poll() is None, proc.communicate()[1][-2000:]
        assert latest.exists(), "no checkpoint within 90 s"
        proc.kill()  # SIGKILL: no handler, no final save
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    saved = load_checkpoint(str(run))["iteration"]
    before = _history(run)
    assert 1 <= saved <= len(before) and saved < 50  # a timed checkpoint (save_interval is 50) ...
    assert not list((run / "checkpoints").glob("model_*.pt"))  # ... which keeps only latest.pt
    lines = [ln for ln in out.splitlines() if " iteration " in ln]
    assert lines and "━" not in out
    assert re.fullmatch(r"bottle_cap/base iteration 1/1000 \| env steps 256 \| mean reward -?[\d.]+ \| "
                        r"success (-|[\d.]+) \| max progress (-|[\d.]+) \| \d+ steps/s", lines[0]), lines[0]

    resumed = subprocess.run(base + ["--resume", str(run), "--iterations", str(saved + 2)], capture_output=True,
                             text=True, env=env, timeout=120)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    after = _history(run)
    assert [r["iteration"] for r in after] == list(range(1, saved + 3))
    assert after[:saved] == before[:saved]  # only the iterations after the checkpoint were lost and redone
    assert f"iteration {saved + 1}/{saved + 2} | env steps {(saved + 1) * 256} |" in resumed.stdout
    assert load_checkpoint(str(run))["iteration"] == saved + 2


def test_resume_refuses_every_stored_option_that_contradicts_the_run(tmp_path, tiny, capsys):
    from test_user_runs import write_sphere_obj

    mesh = write_sphere_obj(tmp_path / "plum.obj", 0.5)
    other = write_sphere_obj(tmp_path / "fig.obj", 0.5)
    run = tmp_path / "run"
    assert main(_train_args(run, "--task", "table_reorient", "--object", mesh + "@0.04", "--iterations", "1")) == 0
    stored = f"['{mesh}@0.04']"
    cases = [
        (["--object", other], f"--object {other} contradicts the run's objects {stored}"),
        (["--object", mesh + "@0.04", "--object", other],
         f"--object {mesh}@0.04 --object {other} contradicts the run's objects {stored}"),
        (["--object", mesh, "--object-scale", "2"], f"--object {mesh}@2 contradicts the run's objects {stored}"),
        (["--object-scale", "2"], f"--object-scale cannot change a resumed run: {run} keeps the objects of its "
                                  f"config.json ({mesh}@0.04); leave --object-scale out when resuming, or start a new "
                                  "run with --object PATH --object-scale S"),
        (["--tac-noise", "0.1"], "--tac-noise 0.1 contradicts the run's tactile noise_std 0.0"),
        (["--tac-threshold", "0.5"], "--tac-threshold 0.5 contradicts the run's tactile threshold 0.01"),
        (["--tac-hysteresis", "0.01", "0.02"], "--tac-hysteresis 0.01 0.02 contradicts the run's tactile hysteresis None"),
        (["--mask", "tac"], "--mask tac contradicts the run's tactile mask None"),
        (["--camera", "third"], "--camera third contradicts the run's camera 'ego'"),
        (["--image-size", "64"], "--image-size 64 contradicts the run's image_size None"),
        (["--asymmetric"], "--asymmetric contradicts the run's asymmetric False"),
        (["--original-noise", "off"], "--original-noise off contradicts the run's original noise (on)"),
        (["--no-privileged"], "--no-privileged contradicts the run's privileged True"),
        (["--actor-privileged"], "--actor-privileged contradicts the run's actor_privileged False"),
        (["--action-ema", "0.5"], "--action-ema 0.5 contradicts the run's action_ema 1.0"),
        (["--bf16"], "--bf16 contradicts the run's bf16 False"),
        (["--random-weights"], "--random-weights contradicts the run's random_weights False"),
        (["--weights", "vt_mae=enc.pt"], "--weights vt_mae=enc.pt contradicts the run's weights {}"),
        (["--backend", "warp"], "--backend warp contradicts the run's backend 'cpu'"),
    ]
    for extra, message in cases:
        assert main(["train", "--resume", str(run), "--iterations", "2", "--quiet", *extra]) == 2, extra
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1, (extra, err)
        assert ("give them to `vtdex eval" in err) == extra[0].startswith(("--tac", "--mask")), extra
    assert [r["iteration"] for r in _history(run)] == [1] and not (run / "eval.json").exists()
    # the run's own values are fine; threads and the device are how it goes on, and they apply
    assert main(["train", "--resume", str(run), "--iterations", "2", "--quiet", "--object", mesh + "@0.04",
                 "--tac-noise", "0", "--tac-threshold", "0.01", "--camera", "ego", "--action-ema", "1",
                 "--symmetric", "--original-noise", "on",
                 "--threads", "1", "--torch-threads", "1", "--render-workers", "0", "--device", "cpu"]) == 0
    assert [r["iteration"] for r in _history(run)] == [1, 2]
    saved = json.loads((run / "config.json").read_text())["run"]
    assert (saved["nthread"], saved["torch_threads"], saved["device"]) == (1, 1, "cpu")
    trainer = train(RunConfig(iterations=3), resume=str(run), quiet=True, explicit={"nthread": 2})
    assert trainer.config.nthread == 2 and trainer.env.sim.nthread == 2 and trainer.iteration == 3


def test_a_refused_train_leaves_no_folder_behind(tmp_path, tiny, capsys):
    from test_user_bottles import BENCHMARK_URDF, write_bottle
    from test_user_objects import QUADS, write_obj

    open_mesh = write_obj(tmp_path / "open.obj", quads=QUADS[:-1])
    good = write_obj(tmp_path / "cube.obj")
    (tmp_path / "fixed").mkdir()
    fixed = write_bottle(tmp_path / "fixed", BENCHMARK_URDF.replace('type="revolute"', 'type="fixed"'))
    (tmp_path / "mine").mkdir()
    bottle = write_bottle(tmp_path / "mine")
    cases = [(["--task", "table_reorient", "--object", open_mesh], "is not closed"),
             (["--task", "table_reorient", "--object", good + "@1000"], "after scale 1000"),
             (["--task", "bottle_cap", "--object", fixed], "no revolute cap joint"),
             # refused while the env is built: a user bottle and a built-in one have other geoms
             (["--task", "bottle_cap", "--object", bottle, "--object", "water_500ml"], "different model structures")]
    for extra, message in cases:
        run = tmp_path / "new" / "deeper" / "run"
        assert main(["train", "--out", str(run), "--num-envs", "2", "--threads", "1", "--quiet", *extra]) == 2, extra
        err = capsys.readouterr().err
        assert message in err and err.startswith("vtdex train: error: "), (extra, err)
        assert not (tmp_path / "new").exists(), extra
    # a folder that was there before stays, with what it holds, and gets no checkpoints/
    mine = tmp_path / "notes"
    mine.mkdir()
    (mine / "README.txt").write_text("my notes")
    assert main(["train", "--out", str(mine), "--task", "bottle_cap", "--object", bottle, "--object", "water_500ml",
                 "--quiet"]) == 2
    assert sorted(p.name for p in mine.iterdir()) == ["README.txt"]
    # --overwrite of a run with a refused new one: the previous run stays where it was
    run = tmp_path / "run"
    train(_cfg(run, 1, task="bottle_cap"), quiet=True)
    before = (run / "history.jsonl").read_bytes()
    assert main(["train", "--out", str(run), "--overwrite", "--task", "bottle_cap", "--object", bottle, "--object",
                 "water_500ml", "--quiet"]) == 2
    assert "moved the previous run back to" in capsys.readouterr().err
    assert (run / "history.jsonl").read_bytes() == before and not list(tmp_path.glob("run.old-*"))


def test_eval_threads_option(tmp_path, tiny, monkeypatch, capsys):
    import vtdexmanip.rl.evaluate as ev

    run = tmp_path / "run"
    train(_cfg(run, 1), quiet=True)  # nthread 1

    class Built(Exception):
        pass

    def spy(config, *args, **kwargs):  # the evaluation's env: its physics threads, then stop
        env = ev.build_run_env.__wrapped__(config, *args, **kwargs)[0]
        raise Built((config.nthread, env.sim.nthread))

    spy.__wrapped__ = ev.build_run_env
    monkeypatch.setattr(ev, "build_run_env", spy)
    for extra, want in (([], (1, 1)), (["--threads", "2"], (2, 2))):
        with pytest.raises(Built) as built:
            main(["eval", str(run), "--object", "water_500ml", "--num-envs", "2", *extra])
        assert built.value.args[0] == want, extra
    assert main(["eval", str(run), "--threads", "-1"]) == 2
    assert "--threads must be >= 0 (0 = all cores), got -1" in capsys.readouterr().err
    assert "physics threads (0 = all cores" in build_parser_help("eval")


def build_parser_help(command: str) -> str:
    from vtdexmanip.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    return sub.choices[command].format_help()
