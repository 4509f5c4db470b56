"""Camera observations of the device-resident env (``EnvConfig(array_backend="torch")`` with a camera, issue 13).

In torch mode the warp renderer draws the device state and the env's ``"image"`` observation is the uint8
(n, H, W, 3) torch tensor it leaves on the Warp device (`WarpBatchRenderer.device_batch`); the host path
(`render`, which copies the frames to numpy) is not called. Both modes step the same physics (bit for bit,
tests/test_device_env.py), so the same renderer must draw the same pixels: images are compared exactly,
against a numpy-mode env from the same seed and against the torch-mode env's own host read-back of the same
state, over steps that include an autoreset (rows of the reset worlds redrawn) on BottleCap (one structure
group: the renderer's batch is the env order) and Lever (two groups: rows scattered into env order). A 1
iteration PPO run of a frozen-encoder vision method (V-ResNet, random weights, 32 px) in torch mode feeds the
encoder those device tensors and matches the numpy mode's first-iteration statistics within `PARITY_TOL`
(every run prints the measured differences). Everything runs on Warp's CPU device, 2-3 worlds, 32 px.

The renderer 'egl' error needs no kernels and runs in `make test`; the rest is marked `warp`
(`make test-gpu-parity`).
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from vtdexmanip.tasks.base import EnvConfig, VTDexEnv
from vtdexmanip.tasks.registry import make_task

SIZE = 32
EPISODE = 4
STEPS = 6
PARITY_TOL = {"rel": 1e-4, "abs": 1e-6}
"""First-iteration statistics of the vision run, numpy vs torch mode (measured: see the printed differences)."""


def test_torch_mode_refuses_the_egl_renderer():
    with pytest.raises(ValueError, match=r"renderer 'egl' draws C MuJoCo's host state.*renderer='warp' \(or 'auto'\)"):
        VTDexEnv(make_task("bottle_cap"), EnvConfig(num_envs=2, backend="warp", device="cpu", camera="ego",
                                                   image_size=SIZE, renderer="egl", array_backend="torch"))


def _env(task, mode, n=3, **kw):
    cfg = EnvConfig(num_envs=n, nthread=1, backend="warp", device="cpu", camera="ego", image_size=SIZE, seed=0,
                    array_backend=mode, **kw)
    return VTDexEnv(make_task(task, overrides={"episode_length": EPISODE}), cfg)


@pytest.mark.warp
@pytest.mark.parametrize("task", ["bottle_cap", "lever"])
def test_torch_mode_images_are_the_numpy_mode_images_on_the_device(task, monkeypatch, numpy_reset_draws):
    host, dev = _env(task, "numpy"), _env(task, "torch")
    assert dev.sim.ngroups == (1 if task == "bottle_cap" else 2)

    def no_host_path(*args, **kwargs):
        raise AssertionError("torch mode drew its images through the host path (WarpBatchRenderer.render)")

    monkeypatch.setattr(dev.renderer, "render", no_host_path)
    on, _ = host.reset(seed=0)
    ot, _ = dev.reset(seed=0)
    rng = np.random.default_rng(1)
    seen, finished = [], 0
    for step in range(STEPS + 1):
        img = ot["image"]
        assert isinstance(img, torch.Tensor) and img.dtype == torch.uint8 and img.device == dev.sim.qpos.device
        assert tuple(img.shape) == on["image"].shape == (3, SIZE, SIZE, 3)
        np.testing.assert_array_equal(img.numpy(), on["image"], err_msg=f"{task} step {step}")
        seen.append(on["image"].astype(np.int64))
        if step == STEPS:
            break
        a = rng.uniform(-1.0, 1.0, (3, host.num_actions)).astype(np.float32)
        on, _, _, _, info_n = host.step(a)
        ot, _, _, _, info_t = dev.step(torch.as_tensor(a))
        if "final_obs" in info_n:  # the autoreset path: final frames kept, the reset rows redrawn
            finished += 1
            np.testing.assert_array_equal(info_t["final_obs"]["image"].numpy(), info_n["final_obs"]["image"])
    assert finished >= 1
    assert max(np.abs(b - a).mean() for a, b in zip(seen, seen[1:])) > 0.5  # the hand moved in the images

    # the same state read back through the host path of the same renderer
    monkeypatch.undo()
    np.testing.assert_array_equal(dev.images().numpy(), dev.renderer.render())
    ids = np.array([2, 0])
    batch_host_ids = dev.renderer.device_batch(ids)
    batch_dev_ids = dev.renderer.device_batch(torch.as_tensor(ids))
    np.testing.assert_array_equal(batch_host_ids.numpy(), on["image"][ids])
    np.testing.assert_array_equal(batch_dev_ids.numpy(), on["image"][ids])
    assert tuple(dev.renderer.device_batch(np.array([], dtype=np.int64)).shape) == (0, SIZE, SIZE, 3)
    host.close()
    dev.close()


@pytest.mark.warp
def test_masked_vision_gives_zero_images_on_the_device():
    from vtdexmanip.tactile import TactileConfig

    env = _env("bottle_cap", "torch", n=2, tactile=TactileConfig(mask="vis"))
    obs, _ = env.reset(seed=0)
    assert env.renderer is None
    img = obs["image"]
    assert isinstance(img, torch.Tensor) and img.dtype == torch.uint8 and tuple(img.shape) == (2, SIZE, SIZE, 3)
    assert int(img.count_nonzero()) == 0
    env.close()


@pytest.fixture
def tiny(monkeypatch):
    import vtdexmanip.rl.train as tr

    monkeypatch.setitem(tr.PRESETS, "quick", dataclasses.replace(
        tr.PRESETS["quick"], num_steps_per_env=6, num_mini_batches=2, num_learning_epochs=1, save_interval=1,
        hidden_dims=(32,)))


@pytest.mark.warp
@pytest.mark.filterwarnings("ignore:.*RANDOM weights.*")
def test_vision_ppo_in_torch_mode_matches_numpy_mode(tmp_path, tiny, monkeypatch, numpy_reset_draws):
    import vtdexmanip.models.encoders as enc
    from vtdexmanip.rl.train import RunConfig, train

    rows, seen = {}, {"numpy": [], "torch": []}
    mode = None
    original = enc.FeaturePipeline.__init__

    def init(self, *args, **kwargs):  # record what the frozen encoder is given, step by step
        original(self, *args, **kwargs)
        inputs = seen[mode]
        self.register_forward_pre_hook(lambda module, a: inputs.append(a[0]["image"]))

    monkeypatch.setattr(enc.FeaturePipeline, "__init__", init)
    for mode in ("numpy", "torch"):
        cfg = RunConfig(method="v_resnet", num_envs=2, iterations=1, nthread=1, torch_threads=1, backend="warp",
                        device="cpu", array_backend=mode, image_size=SIZE, random_weights=True,
                        task_set={"episode_length": str(EPISODE)}, out=str(tmp_path / mode))
        trainer = train(cfg, quiet=True)
        obs = trainer.vec.get_observations()
        assert "vis_feat" in obs.keys() and "image" not in obs.keys()  # the buffer holds features
        assert len(seen[mode]) > 6
        rows[mode] = [json.loads(line) for line in open(tmp_path / mode / "history.jsonl")][0]
        trainer.env.close()
    # torch mode: the frozen encoder got the env's uint8 device tensors; numpy mode: tensors made from host arrays
    assert all(isinstance(x, torch.Tensor) and x.dtype == torch.uint8 and x.shape == (2, SIZE, SIZE, 3)
               for x in seen["torch"])
    assert len(seen["numpy"]) == len(seen["torch"])
    for a, b in zip(seen["numpy"], seen["torch"]):
        torch.testing.assert_close(a, b, rtol=0, atol=0)  # the same pixels, step for step
    keys = [k for k, v in rows["numpy"].items() if isinstance(v, float) and not k.endswith("_s")]
    assert {"mean_reward", "loss/value", "mean_return"} <= set(keys)
    assert rows["numpy"]["episodes_this_iteration"] == rows["torch"]["episodes_this_iteration"] > 0
    diffs = {k: abs(rows["numpy"][k] - rows["torch"][k]) / max(abs(rows["numpy"][k]), 1e-12) for k in keys}
    print("\nvision (v_resnet) first iteration numpy vs torch mode, relative differences:",
          json.dumps({k: float(f"{v:.2e}") for k, v in diffs.items()}))
    for k in keys:
        assert rows["torch"][k] == pytest.approx(rows["numpy"][k], **PARITY_TOL), k
