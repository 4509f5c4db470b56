"""The physics back-end interface and the warp back end's per-world object mapping (no kernels run)."""

from __future__ import annotations

import numpy as np
import pytest

from vtdexmanip.sim.backend import BACKENDS, make_sim
from vtdexmanip.tasks.base import EnvConfig
from vtdexmanip.tasks.registry import make_task


def _models(task_name: str, names=None):
    task = make_task(task_name)
    objs = [o for o in task.objects("seen") if names is None or o.name in names]
    return [task.build_spec(o, EnvConfig()).compile() for o in objs]


def test_backend_names_and_errors():
    assert BACKENDS == ("cpu", "warp")
    models = _models("bottle_cap")[:2]
    with pytest.raises(ValueError, match="unknown physics back end 'gpu'"):
        make_sim("gpu", models)
    with pytest.raises(ValueError, match="runs on the CPU only"):
        make_sim("cpu", models, device="cuda:0")
    sim = make_sim("cpu", models, nthread=1)
    assert sim.qpos.shape == (2, models[0].nq)


def test_structure_groups_per_task():
    pytest.importorskip("mujoco_warp")
    import mujoco_warp

    from vtdexmanip.sim.warp_sim import _batchable_fields, structure_groups

    batchable = _batchable_fields(mujoco_warp)
    assert {"geom_size", "geom_pos", "body_mass", "qpos0"} <= batchable and "geom_type" not in batchable
    # bottles differ only in sizes, positions, masses, colours: one group, per-world fields
    models = _models("bottle_cap")
    groups, per_world, structural = structure_groups(models, batchable)
    assert len(groups) == 1 and structural == []
    assert {"geom_size", "geom_pos", "body_mass", "geom_rbound"} <= set(per_world)
    # free objects of different primitives: one group per geom-type signature, each world exactly once
    models = _models("table_reorient")
    groups, per_world, structural = structure_groups(models, batchable)
    assert "geom_type" in structural and 1 < len(groups) <= len(models)
    assert sorted(np.concatenate(groups).tolist()) == list(range(len(models)))
    for ids in groups:
        types = {models[i].geom_type.tobytes() for i in ids}
        assert len(types) == 1


def test_cli_backend_options():
    from vtdexmanip.cli import build_parser

    args = build_parser().parse_args(["train", "--backend", "warp", "--device", "cpu"])
    assert (args.backend, args.device) == ("warp", "cpu")
    # train: None when not given (a resumed run keeps its own back end), a new run's default is cpu
    assert build_parser().parse_args(["train"]).backend is None and "cpu (C MuJoCo, default)" in \
        next(a for a in build_parser()._actions if a.dest == "command").choices["train"].format_help()
    assert build_parser().parse_args(["eval", "runs/x"]).backend is None  # eval: the run's own back end
    with pytest.raises(SystemExit):
        build_parser().parse_args(["train", "--backend", "gpu"])
    for argv in (["view", "--out", "x.gif", "--steps", "2"], ["bench", "grids/smoke.yaml"]):
        assert build_parser().parse_args(argv).backend is None  # view: the run's (else cpu); bench: the grid's
        args = build_parser().parse_args(argv + ["--backend", "warp", "--device", "cuda:0"])
        assert (args.backend, args.device) == ("warp", "cuda:0")


@pytest.mark.warp
def test_view_rolls_out_on_the_warp_backend(tmp_path, monkeypatch):
    """`vtdex view --backend warp`: the same frames as the C back end up to float32 round-off."""
    pytest.importorskip("mujoco_warp")
    import imageio.v2 as imageio

    from vtdexmanip.sim import warp_sim
    from vtdexmanip.view import render_rollout

    built = []
    init = warp_sim.WarpSim.__init__
    monkeypatch.setattr(warp_sim.WarpSim, "__init__", lambda self, *a, **k: built.append(k.get("device"))
                        or init(self, *a, **k))

    frames = {}
    for backend in ("cpu", "warp"):
        out = render_rollout("lever", str(tmp_path / f"{backend}.gif"), 4, size=64, backend=backend,
                             device="cpu" if backend == "warp" else None)
        frames[backend] = np.stack(imageio.mimread(out)).astype(float)
    assert built == ["cpu"]  # one WarpSim, on the Warp CPU device, for the warp rollout only
    assert frames["cpu"].shape == frames["warp"].shape and frames["cpu"].shape[0] == 2
    assert np.abs(frames["cpu"] - frames["warp"]).mean() < 2.0  # grey levels out of 255


@pytest.mark.warp
def test_warp_sim_interface():
    """WarpSim's state, reset, snapshot and device views (Warp CPU device; kernels as the parity test's)."""
    pytest.importorskip("mujoco_warp")
    import mujoco

    from vtdexmanip.sim.warp_sim import WarpSim

    models = _models("bottle_cap")[:2]
    with pytest.raises(NotImplementedError, match="no mujoco_warp Data counterpart"):
        WarpSim(models, outputs=("not_a_field",), device="cpu")
    sim = WarpSim(models, outputs=("site_xpos",), device="cpu")
    assert sim.qpos.shape == (2, models[0].nq) and sim["site_xpos"].shape == (2, models[0].nsite, 3)
    np.testing.assert_allclose(sim.qpos, np.stack([m.qpos0 for m in models]))
    sim.qpos[1, 0] = 0.1
    sim.forward()
    state = sim.get_state()
    sim.step(2)
    assert not np.allclose(sim.get_state()["qpos"], state["qpos"])
    sim.set_state(state)  # back to the saved state, derived fields recomputed
    np.testing.assert_allclose(sim.qpos, state["qpos"])
    data = sim.get_data(1)  # a C MuJoCo snapshot of world 1 at that state
    assert data.qpos[0] == pytest.approx(0.1)
    ref = mujoco.MjData(models[1])
    ref.qpos[:] = state["qpos"][1]
    mujoco.mj_kinematics(models[1], ref)
    np.testing.assert_allclose(sim["site_xpos"][1], ref.site_xpos, atol=1e-5)
    views = sim.torch_views("qpos")  # zero-copy: the device array's memory
    assert len(views) == 1 and tuple(views[0].shape) == sim.qpos.shape
    np.testing.assert_allclose(views[0].numpy(), sim.qpos, atol=1e-6)
    sim.reset([1])
    np.testing.assert_allclose(sim.qpos[1], models[1].qpos0)


def test_renderer_option_is_checked():
    from vtdexmanip.tasks.base import EnvConfig, VTDexEnv
    from vtdexmanip.tasks.registry import make_task

    with pytest.raises(ValueError, match="renderer 'warp' draws the warp back end's device state"):
        VTDexEnv(make_task("lever"), EnvConfig(num_envs=1, nthread=1, camera="ego", image_size=32, renderer="warp"))
    with pytest.raises(ValueError, match="renderer must be auto, egl or warp"):
        VTDexEnv(make_task("lever"), EnvConfig(num_envs=1, nthread=1, camera="ego", image_size=32, renderer="gl"))


@pytest.mark.warp
def test_warp_batch_renderer_draws_what_egl_draws():
    """The warp back end renders with MuJoCo Warp's ray tracer: the same camera, size and content as EGL."""
    pytest.importorskip("mujoco_warp")
    from vtdexmanip.sim.warp_render import WarpBatchRenderer
    from vtdexmanip.tasks.base import EnvConfig, VTDexEnv
    from vtdexmanip.tasks.registry import make_task

    envs = {}
    for backend in ("cpu", "warp"):
        envs[backend] = VTDexEnv(make_task("bottle_cap"), EnvConfig(
            num_envs=2, nthread=1, camera="ego", image_size=64, backend=backend, seed=0,
            device="cpu" if backend == "warp" else None))
        envs[backend].reset(seed=0)
    warp = envs["warp"]
    assert isinstance(warp.renderer, WarpBatchRenderer)
    a, b = (envs[k].observations["image"].astype(float) for k in ("cpu", "warp"))
    assert a.shape == b.shape == (2, 64, 64, 3)
    diff, corr = np.abs(a - b).mean(), np.corrcoef(a.ravel(), b.ravel())[0, 1]
    print(f"\nwarp vs EGL frames after reset: mean |diff| {diff:.2f} grey levels, correlation {corr:.3f}")
    assert diff < 12 and corr > 0.9  # lighting differs (ray tracing vs OpenGL), the scene does not
    before = b.copy()
    rng = np.random.default_rng(0)
    for _ in range(6):
        warp.step(rng.uniform(-1, 1, (2, warp.num_actions)))
    after = warp.observations["image"].astype(float)
    assert np.abs(after - before).mean() > 0.5  # the fingers moved in the image
    frames = warp.renderer.device_images()  # torch views on the Warp device (here its CPU)
    for g, f in zip(warp.sim.groups, frames):
        np.testing.assert_array_equal(f.numpy(), warp.renderer.render()[g.ids])
    with pytest.raises(NotImplementedError, match="object_colors"):
        warp.renderer.env_geom_rgba = (np.array([0]), np.zeros((2, 1, 4)))
    with pytest.raises(NotImplementedError, match="backend cpu"):
        warp.segmentation(0)
