"""The feasibility motions stored in the calibration cards still solve their objects in today's physics."""

import json
import os

import numpy as np
import pytest

from vtdexmanip.calibrate import Motion, motion_from_dict, replay_motion

CARDS = os.path.join(os.path.dirname(__file__), "..", "docs", "calibration")


def stored_motion(task: str, split: str, name: str):
    with open(os.path.join(CARDS, f"{task}.json")) as fh:
        card = json.load(fh)
    return motion_from_dict(card["feasibility"][split]["objects"][name]["motion"])


@pytest.mark.parametrize("task,split,name", [("bottle_cap", "seen", "vitamin_jar"),
                                             ("bottle_cap", "unseen", "olive_oil"),
                                             ("faucet", "seen", "vintage_cross"),
                                             ("faucet", "unseen", "bathroom_cross_s0.9"),
                                             ("lever", "seen", "telescoping_slide"),
                                             ("lever", "unseen", "deadbolt_s1.1"),
                                             ("inhand_reorient", "seen", "apple"),
                                             ("inhand_reorient", "unseen", "orange")])
def test_stored_open_loop_motion_succeeds_from_fresh_resets(task, split, name):
    """The open-loop motion found by `vtdex calibrate --feasibility` for this object solves it from fresh noisy
    resets (the card's replay: 50-100 % of 16); a random policy never does (the card: <= 3 %)."""
    # the cards' motions were searched in the task layout of protocol 1 runs (the mount that follows the object)
    from vtdexmanip.rl.run_config import PROTOCOL1_TASK_SET

    task_set = PROTOCOL1_TASK_SET.get(task)
    res = replay_motion(task, split, name, stored_motion(task, split, name), episodes=8, seed=99, nthread=1,
                        task_set=task_set)
    assert res.success[0] >= 0.25, f"{task}/{name}: the stored motion succeeded in {res.success[0]:.0%} of 8 resets"


def test_keyframe_motion_interpolates_between_its_keys_and_round_trips():
    from vtdexmanip.calibrate import KeyframeMotion, motion_to_dict, search_motion

    keys = np.array([[-1.0, 0.0], [1.0, 0.5], [0.0, 2.0]])  # 3 keys at steps 0, 5, 10 (the last clipped to 1)
    m = KeyframeMotion(keys, horizon=11)
    assert np.allclose(m.actions(0), [-1.0, 0.0]) and np.allclose(m.actions(5), [1.0, 0.5])
    assert np.allclose(m.actions(2), [-1.0 + 2.0 * 0.4, 0.2]), "linear between the keys of steps 0 and 5"
    assert np.allclose(m.actions(10), [0.0, 1.0]) and np.allclose(m.actions(40), [0.0, 1.0]), "held after the end"
    batch = m.actions(np.array([[0], [5], [40]]))  # one step per env, as replay_motion calls it
    assert batch.shape == (3, 2) and np.allclose(batch[1], [1.0, 0.5]) and batch.dtype == np.float32
    again = motion_from_dict(motion_to_dict(m))
    assert isinstance(again, KeyframeMotion) and np.array_equal(again.keys, keys) and again.horizon == 11
    periodic = Motion(np.zeros(2), np.ones(2), np.zeros(2), 20.0)
    assert isinstance(motion_from_dict(motion_to_dict(periodic)), Motion)
    with pytest.raises(ValueError, match="motion family"):
        search_motion("handover", "apple", family="spline")
    with pytest.raises(ValueError, match="at least 2 keyframes"):
        search_motion("handover", "apple", family="keyframe", keyframes=1)
