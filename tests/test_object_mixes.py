"""Several user objects in one run: meshes and bottles whose models differ in MjData's layout run in one env
(one `mujoco.batch.Batch` per layout group), train, resume and evaluate; same-stem files get distinct names;
an off-axis bottle cap is refused by name."""

import json
import os

import numpy as np
import pytest
from test_user_bottles import BENCHMARK_URDF, write_bottle
from test_user_objects import write_cylinder_obj

import vtdexmanip.rl.train as tr
from vtdexmanip.cli import main
from vtdexmanip.sim.user_bottles import load_user_bottle
from vtdexmanip.sim.user_objects import distinct_names, load_user_object
from vtdexmanip.tasks.base import EnvConfig, VTDexEnv
from vtdexmanip.tasks.registry import make_task


def write_exported_obj(path, n_lat, n_lon, radius=0.5):
    """A closed UV sphere as a modelling tool exports it: a header, mtllib / usemtl / s lines, texture
    coordinates and normals, quads between the rings (v/vt/vn), triangles at the poles; unit size (scale it)."""
    verts = [(0.0, 0.0, radius)]
    for i in range(1, n_lat):
        th = np.pi * i / n_lat
        verts += [(radius * np.sin(th) * np.cos(2 * np.pi * k / n_lon), radius * np.sin(th) * np.sin(2 * np.pi * k / n_lon),
                   radius * np.cos(th)) for k in range(n_lon)]
    verts.append((0.0, 0.0, -radius))
    south = len(verts)
    ring = lambda i, k: 2 + (i - 1) * n_lon + k % n_lon  # noqa: E731  (1-based)
    faces = []
    for k in range(n_lon):
        faces.append((1, ring(1, k), ring(1, k + 1)))
        faces.append((south, ring(n_lat - 1, k + 1), ring(n_lat - 1, k)))
        faces += [(ring(i, k), ring(i + 1, k), ring(i + 1, k + 1), ring(i, k + 1)) for i in range(1, n_lat - 1)]
    with open(path, "w") as fh:
        fh.write("# Blender 4.1 exported\n# www.blender.org\nmtllib model.mtl\no Sphere\n")
        fh.writelines(f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in verts)
        fh.writelines(f"vn {x / radius:.4f} {y / radius:.4f} {z / radius:.4f}\n" for x, y, z in verts)
        fh.writelines(f"vt {0.5 + x:.4f} {0.5 + y:.4f}\n" for x, y, _ in verts)
        fh.write("s 0\nusemtl Material\n")
        fh.writelines("f " + " ".join(f"{v}/{v}/{v}" for v in face) + "\n" for face in faces)
    return str(path)


@pytest.fixture
def tiny(monkeypatch):
    monkeypatch.setitem(tr.PRESETS, "quick", tr.dataclasses.replace(tr.PRESETS["quick"], num_steps_per_env=8,
                                                                     hidden_dims=(16,), save_interval=50))


def two_meshes(tmp_path):
    return (write_exported_obj(tmp_path / "pear.obj", 8, 12) + "@0.04",
            write_exported_obj(tmp_path / "melon.obj", 12, 20) + "@0.059")


def two_bottles(tmp_path):
    (tmp_path / "bottle_a").mkdir()
    (tmp_path / "bottle_b").mkdir()
    a, b = write_bottle(tmp_path / "bottle_a"), write_bottle(tmp_path / "bottle_b")
    write_cylinder_obj(tmp_path / "bottle_b" / "body.obj", 3.5, 15.0, n=40)  # wider, taller, more faces
    return a, b


def test_meshes_of_other_layouts_step_as_in_envs_of_their_own(tmp_path):
    specs = two_meshes(tmp_path)
    task = make_task("table_reorient")
    cfg = dict(nthread=1, reset_noise=False)
    mixed = VTDexEnv(task, EnvConfig(num_envs=4, objects=specs, **cfg))
    assert [m.nbvh for m in mixed.object_models][0] != mixed.object_models[1].nbvh  # MjData layouts differ
    assert [g.tolist() for g in mixed.sim.groups] == [[0, 2], [1, 3]] and mixed.sim.batch is None
    alone = [VTDexEnv(make_task("table_reorient"), EnvConfig(num_envs=1, objects=(s,), **cfg)) for s in specs]
    assert all(len(e.sim.groups) == 1 and e.sim.batch is not None for e in alone)
    rng = np.random.default_rng(0)
    for env in [mixed, *alone]:
        env.reset(seed=0)
    for _ in range(15):
        a = rng.uniform(-1, 1, (2, mixed.num_actions))
        obs, *_ = mixed.step(a[[0, 1, 0, 1]])
        for k, env in enumerate(alone):
            ref, *_ = env.step(a[k:k + 1])
            for row in (k, k + 2):  # bit-identical to the object's own env
                np.testing.assert_array_equal(mixed.sim.qpos[row], env.sim.qpos[0])
                np.testing.assert_array_equal(mixed.sim["sensordata"][row], env.sim["sensordata"][0])
                np.testing.assert_array_equal(obs["proprio"][row], ref["proprio"][0])
    state = mixed.get_state()
    before = mixed.step(np.zeros((4, mixed.num_actions)))[0]
    mixed.set_state(state)
    np.testing.assert_array_equal(mixed.step(np.zeros((4, mixed.num_actions)))[0]["proprio"], before["proprio"])
    assert mixed.sim.get_data(1).qpos.tolist() == mixed.sim.qpos[1].tolist()


@pytest.mark.parametrize("task", ["table_reorient", "inhand_reorient", "bottle_cap"])
def test_two_user_objects_train_resume_and_evaluate(tmp_path, tiny, capsys, task):
    specs = two_bottles(tmp_path) if task == "bottle_cap" else two_meshes(tmp_path)
    run = tmp_path / "run"
    argv = ["train", "--task", task, "--out", str(run), "--num-envs", "2", "--threads", "1", "--quiet"]
    for s in specs:
        argv += ["--object", s]
    assert main(argv + ["--iterations", "1"]) == 0, capsys.readouterr().err
    assert main(["train", "--resume", str(run), "--iterations", "2", "--quiet"]) == 0
    names = json.loads((run / "config.json").read_text())["env"]["objects"]
    assert names == (["bottle_a/bottle", "bottle_b/bottle"] if task == "bottle_cap" else ["pear", "melon"])
    assert [json.loads(line)["iteration"] for line in (run / "history.jsonl").read_text().splitlines()] == [1, 2]
    capsys.readouterr()
    assert main(["eval", str(run), "--episodes", "1", "--num-envs", "2", "--threads", "1", "--mean-only", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    split = result["splits"]["train_objects"]
    assert result["iteration"] == 2 and list(split["objects"]) == names and split["episodes"] == 2
    assert result["file"] == str(run / "eval.json")


def test_same_stem_files_get_distinct_names(tmp_path):
    paths = []
    for box in ("003_cracker_box", "004_sugar_box"):
        (tmp_path / "ycb" / box / "google_16k").mkdir(parents=True)
        paths.append(write_exported_obj(tmp_path / "ycb" / box / "google_16k" / "decomposed.obj", 6, 8))
    objs = [load_user_object(p + "@0.1") for p in paths]
    assert [o.name for o in objs] == ["decomposed", "decomposed"]
    assert [o.name for o in distinct_names(objs)] == ["003_cracker_box/google_16k/decomposed",
                                                      "004_sugar_box/google_16k/decomposed"]
    one = paths[0]
    again = distinct_names([load_user_object(one + "@0.1"), load_user_object(one + "@0.12")])
    assert [o.name for o in again] == ["google_16k/decomposed@0.1", "google_16k/decomposed@0.12"]
    twice = distinct_names([load_user_object(one + "@0.1")] * 2)
    assert [o.name for o in twice] == ["google_16k/decomposed#1", "google_16k/decomposed#2"]
    # an env names them apart, and a built-in object keeps its own name beside them
    env = VTDexEnv(make_task("table_reorient"), EnvConfig(num_envs=2, nthread=1, objects=tuple(p + "@0.1" for p in paths)))
    assert [o.name for o in env.objects] == ["003_cracker_box/google_16k/decomposed", "004_sugar_box/google_16k/decomposed"]
    builtin = make_task("table_reorient").object_names("seen")[0]
    (tmp_path / "mine").mkdir()
    mine = write_exported_obj(tmp_path / "mine" / f"{builtin}.obj", 6, 8)
    named = distinct_names([make_task("table_reorient").objects("seen")[0], load_user_object(mine + "@0.1")])
    assert [o.name for o in named] == [builtin, f"mine/{builtin}"]


def test_off_axis_bottle_cap_is_refused_with_the_offset(tmp_path, capsys):
    # the cap's geometry 2.5 cm beside the joint axis (the joint at the bottle's centre line)
    off = BENCHMARK_URDF.replace('<visual><origin xyz="0 0 0.002"', '<visual><origin xyz="0.025 0 0.002"').replace(
        '<collision><origin xyz="0 0 0.002"', '<collision><origin xyz="0.025 0 0.002"')
    path = write_bottle(tmp_path, off)
    message = (f"user bottle {path}: the cap (link 'bottle_cap') is centred 25.0 mm from the axis of joint "
               "'bottle_cap_joint' (at most 3.2 mm: 20 % of the cap's radius, at least 3 mm); the cap would swing "
               "round the axis instead of turning in place: put the joint's origin on the cap's centre line")
    with pytest.raises(ValueError) as err:
        load_user_bottle(path)
    assert str(err.value) == message
    run = tmp_path / "run"
    assert main(["train", "--task", "bottle_cap", "--object", path, "--out", str(run), "--quiet"]) == 2
    assert capsys.readouterr().err.strip() == f"vtdex train: error: {message}"
    assert not run.exists()
    # 2 mm off (modelling slack) loads
    slack = BENCHMARK_URDF.replace('<visual><origin xyz="0 0 0.002"', '<visual><origin xyz="0.002 0 0.002"').replace(
        '<collision><origin xyz="0 0 0.002"', '<collision><origin xyz="0.002 0 0.002"')
    assert load_user_bottle(write_bottle(tmp_path, slack, name="slack.urdf")).cap_radius == pytest.approx(0.018, abs=1e-4)
