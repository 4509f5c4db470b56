"""The closed-loop feasibility controllers of the calibration cards (privileged-state PPO, `vtdex train
--actor-privileged`, published with `vtdex publish` into docs/results/feasibility/<task>/) solve a seen and
an unseen object of their task from fresh noisy resets, and the card points at the published folder."""

import json
import os
import shutil

import pytest

from vtdexmanip.rl.evaluate import evaluate

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PUBLISHED = os.path.join(ROOT, "docs", "results", "feasibility")

# task -> (a seen object, an unseen object, episodes per object, least success asked): objects at >= 90 % in
# the card where the controller has some (the table controller solves at most 60 % of any object). Tasks in SAMPLED are checked with actions sampled from the policy's Gaussian, the better of
# their card's two rows (BottleCap at 10.0M: sampled 100 % on both objects)
CONTROLLERS = {
    "bottle_cap": ("juice_1l", "pill_bottle", 4, 0.75),
    "faucet": ("bathroom_cross", "garden_knob_s1.1", 4, 0.75),
    "lever": ("deadbolt", "gas_spring_s1.1", 4, 0.75),
    "handover": ("apple", "tennis_ball", 8, 0.375),
    "inhand_reorient": ("tennis_ball", "orange", 8, 0.625),  # 100 % / 100 % in its card (10.0M, mean action)
    "table_reorient": ("apple", "orange", 8, 0.125),  # 60 % / 30 % in its card (mean): solvable, far from 90 %
}
SAMPLED = {"bottle_cap"}


@pytest.mark.parametrize("task", sorted(CONTROLLERS))
def test_published_controller_solves_a_seen_and_an_unseen_object(tmp_path, task):
    src = os.path.join(PUBLISHED, task)
    assert os.path.isfile(os.path.join(src, "published.json")), f"{src} is not a published run"
    run = tmp_path / task  # evaluate writes its eval_*.json into the run folder: a copy, not the repository's
    shutil.copytree(src, run)
    seen, unseen, episodes, least = CONTROLLERS[task]
    res = evaluate(str(run), objects=(seen, unseen), episodes=episodes, num_envs=2 * episodes, seed=7,
                   stochastic=task in SAMPLED)
    rates = {name: o["success_rate"] for name, o in res["splits"]["objects"]["objects"].items()}
    assert set(rates) == {seen, unseen}
    for name, rate in rates.items():
        assert rate >= least, f"{task} controller solved {name} in {rate:.0%} of {episodes} episodes ({rates})"


@pytest.mark.parametrize("task", sorted(CONTROLLERS))
def test_card_records_the_published_controller(task):
    with open(os.path.join(ROOT, "docs", "calibration", f"{task}.json")) as f:
        card = json.load(f)
    entry = card["feasibility_policy"]
    assert entry["run"] == os.path.join("docs", "results", "feasibility", task)
    with open(os.path.join(PUBLISHED, task, "published.json")) as f:
        published = json.load(f)
    assert published["iteration"] == entry["iteration"]
    assert entry["actor_privileged"] is True


# specialist folder -> (task, object, episodes, least success asked): fine-tuned on the objects its task's
# generalist leaves below 90 % (docs/results/feasibility/README.md, "Specialists")
SPECIALISTS = {
    "faucet_kitchen_lever_s1.1": ("faucet", "kitchen_lever_s1.1", 4, 0.75),  # 100 % in its card
    "lever_clamp_hanger_padlock": ("lever", "padlock_s1.1", 8, 0.625),  # 95 % in its card
    "lever_clamp_hanger_s0.9": ("lever", "clamp_hanger_s0.9", 8, 0.625),  # 95 % in its card
    "lever_clamp_hanger": ("lever", "clamp_hanger", 8, 0.75),  # 95 % in its card
    "lever_padlock_s0.9": ("lever", "padlock_s0.9", 8, 0.625),  # 75 % mean / 95 % sampled; 8 of seed 7's 8
    "inhand_reorient_yogurt_soup": ("inhand_reorient", "yogurt_cup", 8, 0.5),  # 90 % mean / 95 % sampled
    "inhand_reorient_soup_can": ("inhand_reorient", "soup_can", 8, 0.75),  # 80 % mean / 95 % sampled
    "inhand_reorient_rubber_duck": ("inhand_reorient", "rubber_duck", 8, 0.625),  # 90 % mean / 80 % sampled (3.69M)
    "table_reorient_orange": ("table_reorient", "orange", 8, 0.75),  # 95 % mean / 80 % sampled (gamma 0.99); 8 of seed 7's 8
    "table_reorient_soup_can": ("table_reorient", "soup_can", 8, 0.75),  # 95 % mean / 70 % sampled
    "inhand_reorient_mug": ("inhand_reorient", "mug", 8, 0.625),  # 80 % mean / 95 % sampled (3.89M); 7 of seed 7's 8
    "inhand_reorient_tuna_can": ("inhand_reorient", "tuna_can", 8, 0.75),  # 85 % mean / 95 % sampled (10.65M)
    "inhand_reorient_rubiks_cube": ("inhand_reorient", "rubiks_cube", 8, 0.75),  # 80 % mean / 95 % sampled (gamma 0.99); 8 of 8
    "table_reorient_rubiks_cube": ("table_reorient", "rubiks_cube", 8, 0.75),  # 100 % mean / 80 % sampled (29.0M)
    "table_reorient_potted_meat_can": ("table_reorient", "potted_meat_can", 8, 0.75),  # 75 / 95 % (31.7M)
    "table_reorient_mug": ("table_reorient", "mug", 8, 0.625),  # 90 % mean / 75 % sampled (24.6M); 5 of seed 7's 8
    "table_reorient_yogurt_cup": ("table_reorient", "yogurt_cup", 8, 0.75),  # 95 % mean / 85 % sampled (18.2M)
    "table_reorient_tuna_can": ("table_reorient", "tuna_can", 8, 0.75),  # 75 % mean / 95 % sampled (12.1M)
    "table_reorient_apple": ("table_reorient", "apple", 8, 0.75),  # 90 % mean / 95 % sampled (8.19M); 8 of seed 7's 8
    "table_reorient_toy_car": ("table_reorient", "toy_car", 8, 0.75),  # 85 % mean / 90 % sampled (gamma 0.99); 8 of 8
    "inhand_reorient_potted_meat_can": ("inhand_reorient", "potted_meat_can", 8, 0.625),  # 75 / 85 % (entropy_coef -0.01); 6 of 8
    "inhand_reorient_tea_box": ("inhand_reorient", "tea_box", 8, 0.625),  # 85 / 95 % (spin_clip 2); 6 of seed 7's 8
    "inhand_reorient_toy_car": ("inhand_reorient", "toy_car", 8, 0.375),  # 95 / 80 % (entropy_coef -0.01); 4 of seed 7's 8
    "inhand_reorient_toy_airplane": ("inhand_reorient", "toy_airplane", 8, 0.5),  # 90 / 85 % (spin_clip 2); 5 of seed 7's 8
    "inhand_reorient_wood_block_l": ("inhand_reorient", "wood_block_l", 16, 0.0625),  # 10 / 5 % (gamma 0.99); 2 of 16
    "table_reorient_rubber_duck": ("table_reorient", "rubber_duck", 16, 0.4375),  # 55 / 45 % (gamma 0.995, rotation_eps 0.03); 8 of 16
}
BELOW_TARGET: dict[str, float] = {"inhand_reorient_potted_meat_can": 0.85, "inhand_reorient_wood_block_l": 0.1,
                                  "table_reorient_rubber_duck": 0.55}
"""Specialists published although short of 90 % (their object's best controller): the least card rate."""


@pytest.mark.parametrize("name", sorted(SPECIALISTS))
def test_published_specialist_solves_its_object_and_its_card_counts_it(tmp_path, name):
    task, obj, episodes, least = SPECIALISTS[name]
    src = os.path.join(PUBLISHED, "specialists", name)
    run = tmp_path / name
    shutil.copytree(src, run)
    res = evaluate(str(run), objects=(obj,), episodes=episodes, num_envs=episodes, seed=7)
    rate = res["splits"]["objects"]["objects"][obj]["success_rate"]
    assert rate >= least, f"{name} solved {obj} in {rate:.0%} of {episodes} episodes"
    with open(os.path.join(ROOT, "docs", "calibration", f"{task}.json")) as f:
        card = json.load(f)
    rel = os.path.join("docs", "results", "feasibility", "specialists", name)
    assert any(e["run"] == rel and obj in e["objects"] for e in card["feasibility_specialists"].values())
    split = "seen" if obj in card["feasibility_best"]["seen"]["objects"] else "unseen"
    best = card["feasibility_best"][split]["objects"][obj]
    assert rel in best["controller"]  # the best controller the card knows for this object
    if name in BELOW_TARGET:  # published as the object's best controller, short of 90 %
        assert BELOW_TARGET[name] <= best["success_rate"] < 0.9
    else:
        assert best["success_rate"] >= 0.9
