"""User objects end to end: a run records absolute paths and sha256, resumes from elsewhere, and
eval / view use the run's own objects (split "train_objects") unless told otherwise."""

import json
import os

import numpy as np
import pytest

from vtdexmanip.cli import build_parser, _train_objects
from vtdexmanip.rl.evaluate import evaluate
from vtdexmanip.rl.train import RunConfig, train
from vtdexmanip.view import run_view_setup


def write_sphere_obj(path, radius, n_lat=8, n_lon=12):
    """A closed UV sphere (poles + rings) as an OBJ."""
    verts = [(0.0, 0.0, radius)]
    for i in range(1, n_lat):
        th = np.pi * i / n_lat
        verts += [(radius * np.sin(th) * np.cos(2 * np.pi * k / n_lon), radius * np.sin(th) * np.sin(2 * np.pi * k / n_lon),
                   radius * np.cos(th)) for k in range(n_lon)]
    verts.append((0.0, 0.0, -radius))
    south = len(verts)
    faces = []
    ring = lambda i, k: 2 + (i - 1) * n_lon + k % n_lon  # noqa: E731  (1-based OBJ indices)
    for k in range(n_lon):
        faces.append((1, ring(1, k), ring(1, k + 1)))
        faces.append((south, ring(n_lat - 1, k + 1), ring(n_lat - 1, k)))
        for i in range(1, n_lat - 1):
            faces += [(ring(i, k), ring(i + 1, k), ring(i + 1, k + 1)), (ring(i, k), ring(i + 1, k + 1), ring(i, k + 1))]
    with open(path, "w") as fh:
        fh.writelines(f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in verts)
        fh.writelines(f"f {a} {b} {c}\n" for a, b, c in faces)
    return str(path)


def test_run_on_a_user_mesh_end_to_end(tmp_path, monkeypatch):
    objs = tmp_path / "objs"
    objs.mkdir()
    mesh = write_sphere_obj(objs / "plum_cm.obj", 2.5)  # a 5 cm plum, written in cm
    run = str(tmp_path / "run")
    monkeypatch.chdir(objs)
    cfg = RunConfig(task="table_reorient", num_envs=2, iterations=1, nthread=1, out=run,
                    objects=("plum_cm.obj@0.01",))
    train(cfg, quiet=True)
    saved = json.load(open(os.path.join(run, "config.json")))
    assert saved["run"]["objects"] == [f"{mesh}@0.01"]  # absolute, the scale kept
    assert list(saved["run"]["object_files"]) == [mesh] and len(saved["run"]["object_files"][mesh]) == 64
    assert saved["env"]["objects"] == ["plum_cm"]

    monkeypatch.chdir(tmp_path)  # elsewhere: the relative path would no longer resolve
    resumed = train(RunConfig(iterations=2), resume=run, quiet=True)
    assert resumed.iteration == 2

    result = evaluate(run, episodes=1, num_envs=1)
    assert list(result["splits"]) == ["train_objects"]
    res = result["splits"]["train_objects"]
    assert list(res["objects"]) == ["plum_cm"] and res["episodes"] == 1 and res["specs"] == [f"{mesh}@0.01"]
    assert result["file"] == os.path.join(run, "eval.json")
    assert list(evaluate(run, split="unseen", episodes=1, num_envs=5)["splits"]) == ["unseen"]  # built-in split
    assert run_view_setup(run, None, None)[1:] == ("table_reorient", f"{mesh}@0.01")

    # the file changes: resume, eval and view say which file; --object picks another one
    with open(mesh, "a") as fh:
        fh.write("# touched\n")
    for call in (lambda: train(RunConfig(iterations=3), resume=run, quiet=True), lambda: evaluate(run, episodes=1),
                 lambda: run_view_setup(run, None, None)):
        with pytest.raises(ValueError, match=r"plum_cm\.obj changed since training"):
            call()
    other = write_sphere_obj(objs / "ball.obj", 0.03)
    result = evaluate(run, episodes=1, num_envs=1, objects=[other])
    assert list(result["splits"]) == ["objects"] and list(result["splits"]["objects"]["objects"]) == ["ball"]
    assert os.path.basename(result["file"]) == "eval_objects=ball.json"
    assert run_view_setup(run, None, other)[2] == other


def test_object_scale_option():
    args = build_parser().parse_args(["train", "--object", "a.obj", "--object", "b.urdf@2", "--object",
                                      "water_500ml", "--object-scale", "0.01"])
    assert _train_objects(args) == ("a.obj@0.01", "b.urdf@2", "water_500ml")
    with pytest.raises(ValueError, match="--object-scale scales user object files"):
        _train_objects(build_parser().parse_args(["train", "--object-scale", "0.01"]))
    args = build_parser().parse_args(["eval", "RUN", "--object", "x.obj@0.04"])
    assert args.split is None and args.object == ["x.obj@0.04"]
