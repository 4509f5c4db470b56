"""The feasibility motions stored in the calibration cards still solve their objects in today's physics."""

import json
import os

import numpy as np
import pytest

from vtdexmanip.calibrate import Motion, replay_motion

CARDS = os.path.join(os.path.dirname(__file__), "..", "docs", "calibration")


def stored_motion(task: str, split: str, name: str) -> Motion:
    with open(os.path.join(CARDS, f"{task}.json")) as fh:
        card = json.load(fh)
    m = card["feasibility"][split]["objects"][name]["motion"]
    return Motion(np.array(m["offset"]), np.array(m["amplitude"]), np.array(m["phase"]), m["period_steps"])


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
    res = replay_motion(task, split, name, stored_motion(task, split, name), episodes=8, seed=99, nthread=1)
    assert res.success[0] >= 0.25, f"{task}/{name}: the stored motion succeeded in {res.success[0]:.0%} of 8 resets"
