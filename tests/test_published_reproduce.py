"""Every published policy still gives its recorded per-episode outcomes.

A published evaluation (docs/results/**/eval.json) is a count of successful episodes; a change to physics,
task, observation, policy loading or evaluation that moves one episode moves it. Each published folder (every
one with a ``checkpoints/latest.pt``) is evaluated here on a few episodes (each env's first, at least four per
split, reset seed 12345, mean actions: `vtdexmanip.rl.reproduce`) and every episode's success, length, return
and maximum progress must equal tests/data/published_outcomes.json.

The default run covers one policy per task (FAST) and every policy trained on a few objects of its own (few envs,
the "train_objects" path); ``-m slow`` covers the others.
"""

import json
import os

import pytest

from vtdexmanip.rl.evaluate import numeric_platform
from vtdexmanip.rl.reproduce import RECORD_COMMAND, compare, policy_outcomes, published_policies

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RECORD = os.path.join(ROOT, "tests", "data", "published_outcomes.json")
RECORDED = json.load(open(RECORD))

FAST = (  # one published policy per task, evaluated on both built-in splits
    "docs/results/reference/bottle_cap_t",
    "docs/results/reference/faucet_lever_3M/faucet_t",
    "docs/results/reference/faucet_lever_3M/lever_base",
    "docs/results/reference/handover_6M/ho_t",
    "docs/results/reference/reorient_handover_3M/inhand_t",
    "docs/results/reference/reorient_handover_3M/table_base",
)
PUBLISHED = published_policies(os.path.join(ROOT, "docs", "results"))


def _trained_on_own_objects(folder):
    with open(os.path.join(ROOT, folder, "config.json")) as fh:
        return bool(json.load(fh)["run"].get("objects"))


DEFAULT = list(FAST) + [f for f in PUBLISHED if f not in FAST and _trained_on_own_objects(f)]


def test_every_published_policy_has_recorded_outcomes():
    missing = sorted(set(PUBLISHED) - set(RECORDED["policies"]))
    stale = sorted(set(RECORDED["policies"]) - set(PUBLISHED))
    assert not missing and not stale, (
        f"published policies without recorded outcomes: {missing}; recorded but no longer published: {stale}. "
        f"Record them: {RECORD_COMMAND} {' '.join(missing)}")


def test_the_fast_set_covers_every_published_task():
    tasks = {RECORDED["policies"][f]["task"] for f in PUBLISHED}
    assert {RECORDED["policies"][f]["task"] for f in FAST} == tasks
    assert set(FAST) <= set(PUBLISHED)


def _check(folder):
    here, there = numeric_platform()["torch_cpu_capability"], RECORDED["platform"]["torch_cpu_capability"]
    assert here == there, (
        f"the outcomes were recorded with torch's CPU kernels at {there}, this machine runs {here}: floating-point "
        f"results differ in the last bits and a rollout amplifies them, so no published number (eval.json) "
        f"reproduces here either (README, 'Reproducing a published evaluation'). Run where torch's kernels are "
        f"at {there} (ATEN_CPU_CAPABILITY={there.lower()} lowers a newer CPU's level), or re-record the "
        f"published evaluations and these outcomes on this one: {RECORD_COMMAND}")
    observed = policy_outcomes(os.path.join(ROOT, folder))
    lines = compare(folder, RECORDED["policies"][folder], observed)
    assert not lines, (
        f"{folder} no longer gives its recorded outcomes, so its published evaluation moved:\n  "
        + "\n  ".join(lines[:20]) + ("\n  ..." if len(lines) > 20 else "")
        + f"\nIf the change is intended, say it (docs/deviations.md or the folder's README), re-record the "
          f"published evaluations (python scripts/rerecord_published.py docs/results/...) and these outcomes: "
          f"{RECORD_COMMAND} {folder}")


def test_compare_names_the_folder_split_object_and_episode_of_each_difference():
    rec = {"task": "lever", "method": "t", "iteration": 7, "episodes_per_object": 1, "splits": {"seen": {"a": [
        {"success": True, "length": 30, "return": 1.5, "progress_max": 0.2},
        {"success": False, "length": 250, "return": 0.5, "progress_max": 0.1}]}}}
    assert compare("F", rec, json.loads(json.dumps(rec))) == []
    obs = json.loads(json.dumps(rec))
    obs["splits"]["seen"]["a"][1].update(success=True, length=31)
    obs["iteration"] = 8
    assert compare("F", rec, obs) == ["F: iteration 8, recorded 7",
                                      "F seen/a episode 1: success True (recorded False), length 31 (recorded 250)"]
    del obs["splits"]["seen"]["a"][1]
    assert "F seen/a: 1 episodes, recorded 2" in compare("F", rec, obs)


@pytest.mark.parametrize("folder", DEFAULT)
def test_published_policy_reproduces(folder):
    _check(folder)


@pytest.mark.slow
@pytest.mark.parametrize("folder", [f for f in PUBLISHED if f not in DEFAULT])
def test_every_other_published_policy_reproduces(folder):
    _check(folder)
