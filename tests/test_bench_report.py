"""Grid files (validation, expansion, dry run) and `vtdex report` (mean ± std by hand, versions and configs
never mixed in one cell, missing cells, old run folders without a bench.json, Figure 3)."""

from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path

import pytest
import yaml

from vtdexmanip.bench.grid import GridError, load_grid
from vtdexmanip.bench.records import config_hash
from vtdexmanip.bench.report import write_report
from vtdexmanip.bench.runner import dry_run
from vtdexmanip.cli import main

GRIDS = Path(__file__).resolve().parents[1] / "grids"


def _grid(tmp_path, **over) -> str:
    g = {"name": "g", "out": str(tmp_path / "runs"), "tasks": ["bottle_cap"], "methods": ["base", "t"],
         "seeds": [0, 1, 2], "train": {"num_envs": 8, "iterations": 3}}
    g.update(over)
    path = tmp_path / "g.yaml"
    path.write_text(yaml.safe_dump(g))
    return str(path)


def test_grid_expands_task_method_seed_variant(tmp_path):
    grid = load_grid(_grid(tmp_path, variants=[{"name": "default"}, {"name": "thr0.5", "methods": ["t"],
                                                                     "train": {"tac_threshold": 0.5}}]))
    assert len(grid.specs) == 2 * 3 + 3
    names = [s.name for s in grid.specs]
    assert "bottle_cap/t/thr0.5/seed2" in names and "bottle_cap/base/seed0" in names
    spec = next(s for s in grid.specs if s.variant == "thr0.5")
    argv = spec.train_argv(resume=False)
    assert argv[argv.index("--tac-threshold") + 1] == "0.5" and argv[argv.index("--threads") + 1] == "1"
    assert spec.run_dir.endswith(os.path.join("runs", "bottle_cap", "t", "thr0.5", "seed0"))
    assert "--resume" in spec.train_argv(resume=True)
    # the fingerprint follows what the results depend on, not checkpoint cadence
    a = load_grid(_grid(tmp_path, train={"num_envs": 8, "iterations": 3, "checkpoint_minutes": 5})).specs[0]
    b = load_grid(_grid(tmp_path, train={"num_envs": 8, "iterations": 3})).specs[0]
    c = load_grid(_grid(tmp_path, train={"num_envs": 8, "iterations": 4})).specs[0]
    assert a.fingerprint() == b.fingerprint() != c.fingerprint()


def test_backend_and_device_reach_every_run_and_only_the_backend_is_identity(tmp_path):
    path = _grid(tmp_path)
    cpu = load_grid(path).specs[0]
    warp = load_grid(path, train={"backend": "warp", "device": "cuda:0"}).specs[0]
    argv = warp.train_argv(resume=False)
    assert argv[argv.index("--backend") + 1] == "warp" and argv[argv.index("--device") + 1] == "cuda:0"
    other_device = load_grid(path, train={"backend": "warp", "device": "cpu"}).specs[0]
    assert warp.fingerprint() == other_device.fingerprint() != cpu.fingerprint()
    assert "--backend" not in cpu.train_argv(resume=False)
    priv = load_grid(_grid(tmp_path, train={"actor_privileged": True, "dr": True})).specs[0]
    assert {"--actor-privileged", "--dr"} <= set(priv.train_argv(resume=False))
    with pytest.raises(GridError, match="the command line.backend must be one of cpu, warp, got 'gpu'"):
        load_grid(path, train={"backend": "gpu"})


@pytest.mark.parametrize("over, words", [
    ({"tasks": ["bottlecap"]}, ["unknown task 'bottlecap'", "bottle_cap", "vtdex tasks"]),
    ({"methods": ["T-Pretrain"]}, ["unknown method 'T-Pretrain'", "t_pretrain", "vtdex methods"]),
    ({"train": {"iteration": 3}}, ["unknown key 'iteration'", "did you mean 'iterations'", "train"]),
    ({"sedes": [0]}, ["unknown key 'sedes'", "did you mean 'seeds'"]),
    ({"train": {"num_envs": "many"}}, ["train.num_envs must be an integer", "'many'"]),
    ({"variants": [{"name": "x", "methods": ["v"]}]}, ["variants[0] (x) names method 'v'", "not in methods"]),
    ({"evals": [{"name": "n", "tac_noise": "high"}]}, ["evals[0].tac_noise must be a number"]),
    ({"eval": {"episodes": -1}}, ["eval.episodes must be an integer >= 0"]),
])
def test_bad_grid_files_name_the_problem_and_the_fix(tmp_path, over, words):
    with pytest.raises(GridError) as err:
        load_grid(_grid(tmp_path, **over))
    for w in words:
        assert w in str(err.value), str(err.value)


def test_cli_reports_a_bad_grid_without_a_traceback(tmp_path, capsys):
    assert main(["bench", _grid(tmp_path, tasks=["nope"]), "--dry-run"]) == 2
    assert "unknown task 'nope'" in capsys.readouterr().err
    assert main(["bench", str(tmp_path / "missing.yaml")]) == 2
    assert main(["bench", _grid(tmp_path), "--address", "127.0.0.1:1"]) == 2  # nobody listens there
    assert "no Ray cluster answers at 127.0.0.1:1" in capsys.readouterr().err


def test_cli_names_a_binary_grid_file(tmp_path, capsys):
    png = tmp_path / "figure.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)))
    assert main(["bench", str(png), "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert f"vtdex bench: error: {png}: not a text file (byte 0x89 at offset 0 is not UTF-8); a grid file is a " \
           "YAML text file" in err
    assert "codec" not in err and len(err.strip().splitlines()) == 1


def test_dry_run_lists_runs_and_cost(tmp_path):
    lines: list[str] = []
    info = dry_run(load_grid(_grid(tmp_path)), None, 2, log=lines.append)
    assert info["runs"] == 6 and len([x for x in lines if "bottle_cap/" in x]) == 6
    assert all(st == "new" for st in info["statuses"].values())
    # 3 iterations x 8 envs x 32 steps at 2000 steps/s + 2 x 100 episodes x 500 steps + 10 s start, per run
    per_run = 3 * 8 * 32 / 2000 + 2 * 100 * 500 / 2000 + 10
    assert math.isclose(info["total_seconds"], 6 * per_run, rel_tol=1e-6)
    assert "estimated cost" in lines[-1]


def test_shipped_grids_load_and_cpu_table2_fits_a_night():
    for path in sorted(GRIDS.glob("*.yaml")):
        grid = load_grid(str(path))
        assert grid.specs, path
    grid = load_grid(str(GRIDS / "cpu_table2.yaml"))
    tasks = {s.task for s in grid.specs}
    assert "bottle_cap" in tasks and len(tasks) >= 3 and len({s.seed for s in grid.specs}) >= 3
    assert {s.method for s in grid.specs} <= {"base", "t"}
    info = dry_run(grid, None, 2, log=lambda *_: None)
    assert info["parallel"] == 2 and info["total_seconds"] / 2 < 12 * 3600  # overnight on 2 cores


# -- the report ---------------------------------------------------------------------------------------------------------
def _config(task="bottle_cap", method="base", seed=0, **run):
    return {"run": {"task": task, "method": method, "seed": seed, "preset": "quick", "num_envs": 8,
                    "iterations": 3, "tactile": {"threshold": 0.01, "noise_std": 0.0, "mask": None},
                    "camera": "ego", "action_ema": 1.0, "protocol": 2, **run},
            "preset": {"num_envs": 8, "num_steps_per_env": 32, "iterations": 3}, "task_config": {"x": 1},
            "env": {"timestep": 1 / 120, "substeps": 2}}


def _run(root: Path, name: str, seen: float, unseen: float, version: str | None = "0.1.0", episodes=(100, 100),
         history=True, conditions=None, **cfg) -> Path:
    d = root / name
    d.mkdir(parents=True)
    config = _config(**cfg)
    (d / "config.json").write_text(json.dumps(config))
    splits = {"seen": {"success_rate": seen, "episodes": episodes[0]},
              "unseen": {"success_rate": unseen, "episodes": episodes[1]}}
    if version is None:  # a plain `vtdex eval` folder of before `vtdex bench`
        (d / "eval.json").write_text(json.dumps({"iteration": 3, "splits": splits}))
    else:
        (d / "bench.json").write_text(json.dumps({
            "version": version, "variant": "default", "iteration": 3, "config_hash": config_hash(config),
            "eval": {"conditions": {"default": {"overrides": {}, "splits": splits}, **{
                cname: {"overrides": over, "splits": {sp: {"success_rate": rate, "episodes": 100} for sp in splits}}
                for cname, (over, rate) in (conditions or {}).items()}}}}))
    if history:
        with open(d / "history.jsonl", "w") as fh:
            for it in range(1, 4):
                fh.write(json.dumps({"iteration": it, "env_steps": it * 256,
                                     "success_rate": seen * it / 3}) + "\n")
    return d


def test_report_mean_std_equals_a_hand_computation(tmp_path):
    root = tmp_path / "runs"
    rates = [(0.50, 0.40), (0.60, 0.45), (0.80, 0.20)]
    for k, (s, u) in enumerate(rates):
        _run(root, f"bc_base_{k}", s, u, seed=k)
    out = tmp_path / "rep"
    written = write_report(str(root), str(out))
    assert {os.path.basename(p) for p in written} >= {"tables.md", "table2.csv", "table7.csv", "cells.csv",
                                                      "figure3.png"}
    seen = [100 * s for s, _ in rates]
    unseen = [100 * u for _, u in rates]
    mean = lambda v: sum(v) / len(v)  # noqa: E731
    std = lambda v: math.sqrt(sum((x - mean(v)) ** 2 for x in v) / (len(v) - 1))  # noqa: E731
    row = next(r for r in csv.DictReader(open(out / "table2.csv")) if r["task"] == "bottle_cap"
               and r["method"] == "base")
    assert math.isclose(float(row["seen_mean"]), mean(seen), abs_tol=1e-3)  # 63.333
    assert math.isclose(float(row["seen_std"]), std(seen), abs_tol=1e-3)  # 15.275
    assert math.isclose(float(row["unseen_mean"]), mean(unseen), abs_tol=1e-3)
    assert math.isclose(float(row["unseen_std"]), std(unseen), abs_tol=1e-3)
    assert row["n_seeds"] == "3" and row["seeds"] == "0 1 2" and row["episodes_seen"] == "100"
    assert (row["paper_seen_mean"], row["paper_seen_std"]) == ("55.9", "5.6")
    md = (out / "tables.md").read_text()
    assert f"| BottleCap Turning / Base | {mean(seen):.1f} ± {std(seen):.1f} | 55.9 ± 5.6 |" in md
    assert "| BottleCap Turning / T-Pretrain | missing | 75.4 ± 2.9 |" in md  # a cell we did not run
    # the task mean over the one task we ran, against the paper's six-task mean
    tm = next(r for r in csv.DictReader(open(out / "table2.csv")) if r["row"].startswith("Task Mean / Base"))
    assert math.isclose(float(tm["seen_mean"]), mean(seen), abs_tol=1e-3) and tm["paper_seen_mean"] == "34.8"
    assert "1 of 6 tasks" in tm["row"]


def test_report_never_mixes_versions_or_configs_in_one_cell(tmp_path):
    root = tmp_path / "runs"
    _run(root, "a0", 0.5, 0.5, seed=0)
    _run(root, "a1", 0.7, 0.5, seed=1)
    _run(root, "b0", 0.1, 0.1, seed=0, version="0.2.0")  # another code version
    _run(root, "c0", 0.9, 0.9, seed=0, action_ema=0.3)  # another config
    _run(root, "old", 0.3, 0.3, seed=2, version=None, method="t")  # no bench.json: version unknown
    out = tmp_path / "rep"
    write_report(str(root), str(out))
    cells = list(csv.DictReader(open(out / "cells.csv")))
    base = [c for c in cells if c["method"] == "base"]
    assert len(base) == 3
    by_runs = {tuple(sorted(os.path.basename(p) for p in c["runs"].split())): c for c in base}
    assert set(by_runs) == {("a0", "a1"), ("b0",), ("c0",)}
    assert math.isclose(float(by_runs[("a0", "a1")]["seen_mean"]), 60.0) and by_runs[("b0",)]["version"] == "0.2.0"
    assert "action_ema=0.3" in by_runs[("c0",)]["label"]
    old = next(c for c in cells if c["method"] == "t")
    assert old["version"] == "unknown"
    md = (out / "tables.md").read_text()
    assert "not averaged together" in md and "version is 'unknown'" in md


def test_report_of_folders_without_runs_says_so(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no run folders"):
        write_report(str(tmp_path / "empty"), str(tmp_path / "rep"))
    with pytest.raises(FileNotFoundError, match="not a folder"):
        write_report(str(tmp_path / "nope"), str(tmp_path / "rep"))


def test_report_matches_study_rows_by_run_properties(tmp_path):
    root = tmp_path / "runs"
    for k in range(2):
        _run(root, f"t50_{k}", 0.6, 0.5, seed=k, method="t_pretrain",
             tactile={"threshold": 0.5, "noise_std": 0.0, "mask": None})
        _run(root, f"maskv_{k}", 0.7, 0.6, seed=k, method="vt_joint_pretrain",
             tactile={"threshold": 0.01, "noise_std": 0.0, "mask": "vis"})
    out = tmp_path / "rep"
    write_report(str(root), str(out))
    t4 = {r["row"]: r for r in csv.DictReader(open(out / "table4.csv"))}
    assert t4["T-50 (0.5 N)"]["n_seeds"] == "2" and math.isclose(float(t4["T-50 (0.5 N)"]["seen_mean"]), 60.0)
    assert t4["T-1 (T-Pretrain, 0.01 N)"]["n_seeds"] == "0"  # the 0.5 N runs are not the 0.01 N cell
    t7 = {r["row"]: r for r in csv.DictReader(open(out / "table7.csv"))}
    assert t7["VT-JointPretrain-MaskV"]["n_seeds"] == "2" and t7["VT-JointPretrain"]["n_seeds"] == "0"
    t2 = list(csv.DictReader(open(out / "table2.csv")))
    assert not any(r["method"] == "t_pretrain" and r["n_seeds"] not in ("0", "") for r in t2)


def test_resuming_a_folder_trained_with_other_options_is_refused(tmp_path):
    from vtdexmanip.bench.job import check_resumable

    grid = load_grid(_grid(tmp_path, methods=["t"], seeds=[0],
                           variants=[{"name": "thr0.5", "train": {"tac_threshold": 0.5}}]))
    spec = grid.specs[0]
    os.makedirs(spec.run_dir)
    with open(os.path.join(spec.run_dir, "config.json"), "w") as fh:
        json.dump(_config(method="t"), fh)  # trained at 0.01 N
    with pytest.raises(ValueError, match=r"tactile.threshold: the run has 0.01, the grid asks 0.5"):
        check_resumable(spec)
    spec.train["tac_threshold"] = 0.01
    check_resumable(spec)  # the same options: fine


def test_report_places_evaluation_conditions_in_the_noise_table(tmp_path):
    root = tmp_path / "runs"
    conds = {"noise0.1": ({"tac_noise": 0.1}, 0.3),
             "hyst-noise0.1": ({"tac_noise": 0.1, "tac_hysteresis": [0.01, 0.5]}, 0.6)}
    for k in range(2):
        _run(root, f"vt_{k}", 0.8, 0.7, seed=k, method="vt_joint_pretrain", conditions=conds)
        _run(root, f"vtn_{k}", 0.8, 0.7, seed=k, method="vt_joint_pretrain", conditions=conds,
             tactile={"threshold": 0.01, "noise_std": 0.1, "mask": None})
    out = tmp_path / "rep"
    write_report(str(root), str(out))
    t6 = {r["row"]: r for r in csv.DictReader(open(out / "table6.csv"))}
    assert math.isclose(float(t6["v1 sigma=0.1 N"]["seen_mean"]), 30.0)  # trained clean, noisy deployment
    assert math.isclose(float(t6["v2 sigma=0.1 N"]["seen_mean"]), 60.0)  # + hysteresis
    assert t6["v3 sigma=0.1 N"]["n_seeds"] == "2" and t6["v1 sigma=1.0 N"]["n_seeds"] == "0"
    assert t6["v1 sigma=0.1 N"]["seeds"] == "0 1"
    t2 = {r["row"]: r for r in csv.DictReader(open(out / "table2.csv"))}
    assert math.isclose(float(t2["BottleCap Turning / VT-JointPretrain"]["seen_mean"]), 80.0)  # the clean cell
