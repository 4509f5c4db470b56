import numpy as np
import pytest

from vtdexmanip.tactile import TactileConfig
from vtdexmanip.tasks.base import EnvConfig, VTDexEnv
from vtdexmanip.tasks.registry import available_tasks, make_task


def make(task="bottle_cap", n=2, **kw):
    env = VTDexEnv(make_task(task), EnvConfig(num_envs=n, nthread=1, **kw))
    env.reset(seed=0)
    return env


def test_image_group_shape_dtype_and_absent_for_state_methods():
    env = make(camera="ego", image_size=64)
    obs, *_ = env.step(np.zeros((2, 20)))
    assert obs["image"].shape == (2, 64, 64, 3) and obs["image"].dtype == np.uint8
    assert env.single_observation_space["image"].shape == (64, 64, 3)
    assert env.observation_space.contains(obs)
    plain = make()
    assert "image" not in plain.step(np.zeros((2, 20)))[0] and plain.renderer is None


def test_image_changes_when_hand_moves_and_is_identical_for_identical_states():
    env = make(n=2, camera="ego", image_size=96, reset_noise=False, objects=("water_500ml",))
    img0 = env.images()
    np.testing.assert_array_equal(img0[0], img0[1])  # same object, same state
    a = np.zeros((2, 20))
    a[0] = 1.0  # only env 0 moves
    for _ in range(10):
        obs, *_ = env.step(a)
    assert np.abs(obs["image"][0].astype(int) - img0[0]).mean() > 1.0
    # image after the step shows the state after the step: rendering it again gives the same picture
    np.testing.assert_array_equal(obs["image"], env.images())


def test_viewpoints_differ_and_object_is_visible_from_ego():
    imgs = {c: make(n=1, camera=c, image_size=64).images()[0] for c in ("ego", "arm", "third")}
    assert np.abs(imgs["ego"].astype(int) - imgs["third"]).mean() > 5
    assert np.abs(imgs["ego"].astype(int) - imgs["arm"]).mean() > 5
    for name in available_tasks():
        env = make(name, n=1, camera="ego", image_size=96)
        seg = env.segmentation(0)
        assert (seg == 2).sum() > 20, f"{name}: object not visible from ego"
        assert (seg == 1).sum() > 20, f"{name}: hand not visible from ego"


def test_masking_vision_gives_zeros_without_rendering():
    env = make(camera="ego", image_size=32, tactile=TactileConfig(mask="vis"))
    assert env.renderer is None
    obs, *_ = env.step(np.zeros((2, 20)))
    assert obs["image"].shape == (2, 32, 32, 3) and obs["image"].max() == 0
    env = make(tactile=TactileConfig(mask="tac"))
    assert env.step(np.ones((2, 20)))[0]["tactile"].max() == 0.0


def test_unknown_camera_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown camera 'ceiling'"):
        make(camera="ceiling")


def test_view_writes_png_and_rollout_video(tmp_path):
    import imageio.v2 as imageio

    from vtdexmanip.cli import main

    assert main(["view", "--task", "bottle_cap", "--camera", "third", "--size", "64", "--out",
                 str(tmp_path / "a.png")]) == 0
    assert (tmp_path / "a.png").stat().st_size > 1000
    assert main(["view", "--task", "bottle_cap", "--steps", "6", "--size", "64", "--out",
                 str(tmp_path / "a.gif")]) == 0
    frames = imageio.mimread(tmp_path / "a.gif")
    assert len(frames) == 3 and frames[0].shape[:2] == (64, 64)
    assert main(["view", "--task", "bottle_cap", "--steps", "4", "--size", "64", "--out",
                 str(tmp_path / "a.mp4")]) == 0
    assert (tmp_path / "a.mp4").stat().st_size > 500
    assert main(["view", "--task", "bottle_cap", "--steps", "4", "--out", str(tmp_path / "a.avi")]) == 2
