"""The feasibility planner (vtdexmanip/planner.py): its episodes are real trajectories of the simulator
(replayed open loop they succeed again, and a changed action sequence does not), it beats the policy that
guides it on an object that policy often drops, and bad settings are refused by name."""

import os
import subprocess
import sys

import numpy as np
import pytest

from vtdexmanip.planner import PlanReplayError, Planner, PlannerConfig, broadcast_state, plan_object, replay

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HANDOVER = os.path.join(ROOT, "docs", "results", "feasibility", "handover")


def _planner(samples=8, objects=("wood_block",)):
    from vtdexmanip.rl.checkpointing import load_policy
    from vtdexmanip.rl.run_config import run_config_from_dir
    from vtdexmanip.rl.env_factory import build_run_env

    cfg = run_config_from_dir(HANDOVER)
    env, vec, _ = build_run_env(cfg, samples, 0, "seen", objects=list(objects), dr=False)
    policy = load_policy(HANDOVER, obs=vec.get_observations(), num_actions=env.num_actions, config=cfg)
    return env, vec, policy


def test_broadcast_state_copies_one_row_everywhere():
    state = {"sim": {"qpos": np.arange(12.0).reshape(4, 3)}, "progress": np.array([1, 2, 3, 4]),
             "rng": {"state": 1}, "unstable_resets": 0}
    out = broadcast_state(state, 2, 4)
    assert (out["sim"]["qpos"] == [6.0, 7.0, 8.0]).all()
    assert (out["progress"] == 3).all()
    assert out["rng"] == {"state": 1} and out["unstable_resets"] == 0
    assert (state["progress"] == [1, 2, 3, 4]).all()  # the input is not changed


def test_planned_episodes_replay_open_loop_and_a_changed_sequence_does_not():
    env, vec, policy = _planner()
    try:
        planner = Planner(env, vec, policy, PlannerConfig(samples=8, horizon=16, commit=6))
        episodes = [planner.episode(seed) for seed in (1, 2, 3)]
        assert any(ep.success for ep in episodes)
        for ep in episodes:
            assert ep.actions.shape == (ep.length, env.num_actions)
            assert ep.sim_steps >= ep.length
            if ep.success:
                ok, at = replay(env, ep)
                assert ok and at == ep.length - 1  # the same step as in the search
                still = type(ep)(**{**ep.__dict__, "actions": np.zeros_like(ep.actions)})
                assert replay(env, still) == (False, -1)  # open hands do not catch it
    finally:
        env.close()


def test_planner_beats_its_guide_on_the_wood_block():
    # the published hand-over controller alone catches the wood block in about 40 % of its episodes
    # (docs/calibration/README.md, twenty-fourth session); guided search must do better on the same starts
    r = plan_object(HANDOVER, "wood_block", "seen", episodes=4, seed=777,
                    config=PlannerConfig(samples=16, horizon=16, commit=8), log=lambda *a: None)
    assert r["episodes"] == 4 and r["replayed"]
    assert r["success_rate"] >= 0.75, r


def test_bad_settings_are_refused_by_name():
    with pytest.raises(ValueError, match="commit=9 must lie in"):
        PlannerConfig(horizon=8, commit=9)
    with pytest.raises(ValueError, match="at least 2 rollouts"):
        PlannerConfig(samples=1)
    env, vec, policy = _planner(samples=4, objects=("wood_block", "apple"))
    try:
        with pytest.raises(ValueError, match="one object in every env"):
            Planner(env, vec, policy, PlannerConfig(samples=4))
        with pytest.raises(ValueError, match="PlannerConfig.samples is 8"):
            Planner(env, vec, policy, PlannerConfig(samples=8))
    finally:
        env.close()


def test_cli_planner_needs_a_guide_run():
    out = subprocess.run([sys.executable, "-m", "vtdexmanip.cli", "calibrate", "--task", "handover",
                          "--feasibility-planner"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert "--feasibility-planner plans with a trained run as its guide; give --feasibility-run" in out.stderr


def test_card_takes_the_planner_where_it_beats_the_policies_and_says_so(tmp_path):
    from vtdexmanip.calibrate import add_feasibility_planner, card_markdown

    card = {"task": "handover", "feasibility_policies": {"mean": {
        "seen": {"objects": {"wood_block": {"success_rate": 0.4, "episodes": 4},
                             "apple": {"success_rate": 1.0, "episodes": 4}}},
        "unseen": {"objects": {"lemon": {"success_rate": 0.5, "episodes": 4}}}}}}
    add_feasibility_planner(card, HANDOVER, objects=["wood_block"], episodes=2, seed=777,
                            config=PlannerConfig(samples=16, horizon=16, commit=8), log=lambda *a: None)
    (entry,) = card["feasibility_planners"].values()
    got = entry["objects"]["wood_block"]
    assert got["episodes"] == 2 and got["split"] == "seen" and got["replayed"]
    assert card["feasibility_best"]["seen"]["objects"]["wood_block"]["controller"] == "generalist (mean)"  # policies
    best = card["feasibility_best_planned"]["seen"]["objects"]
    assert best["apple"]["controller"] == "generalist (mean)"  # the planner did not plan the apple
    assert got["success_rate"] > 0.4, got  # the guide alone: about 40 %
    assert best["wood_block"]["controller"] == f"planner guided by {entry['run']}"
    card.update({"episodes_per_split": 4, "seed": 0, "smooth_ema": 0.25, "env_steps_per_s": {},
                 "policies": {}, "reward_terms_random": {"seen": {}, "unseen": {}}})
    card["policies"] = {"random": {"seen": {"objects": {}}, "unseen": {"objects": {}}},
                        "smoothed_random": {"seen": {"objects": {}}, "unseen": {"objects": {}}}}
    card["env_steps_per_s"] = {"random": {"seen": 1.0}, "smoothed_random": {"seen": 1.0}}
    for k in ("random", "smoothed_random"):
        for s in ("seen", "unseen"):
            card["policies"][k][s].update({"success_rate": 0.0, "mean_progress_max": 0.0})
    md = card_markdown(card, "vtdex calibrate --task handover")
    assert "feasibility planner (predictive sampling on the simulator" in md and "each success replayed" in md
    assert "Best controller per object counting the feasibility planner" in md and "**2 of 3 objects**" in md


def test_planner_objects_must_be_the_tasks():
    from vtdexmanip.calibrate import add_feasibility_planner

    with pytest.raises(ValueError, match="planner objects teapot are not among handover's"):
        add_feasibility_planner({"task": "handover"}, HANDOVER, objects=["teapot"], episodes=1)
    with pytest.raises(ValueError, match="is a 'handover' run; the card is for 'lever'"):
        add_feasibility_planner({"task": "lever"}, HANDOVER, episodes=1)


@pytest.mark.parametrize("guide,obj,split,noise", [
    ("specialists/table_reorient_round4", "tennis_ball", "seen", 2.0),  # its guide alone: 0-10 %
    ("specialists/table_reorient_round4", "lemon", "unseen", 2.0),  # alone: 5-10 %
    ("specialists/inhand_reorient_wood_block_l", "wood_block_l", "seen", 1.0),  # alone: 10 %
    ("handover", "rubber_duck", "unseen", 1.0),  # alone: 62.5 % (mean action)
])
def test_planner_solves_what_its_guide_rarely_does(guide, obj, split, noise):
    run = os.path.join(ROOT, "docs", "results", "feasibility", guide)
    r = plan_object(run, obj, split, episodes=1, seed=777, config=PlannerConfig(noise=noise), log=lambda *a: None)
    assert r["success_rate"] == 1.0 and r["replayed"], r


def test_a_success_that_does_not_replay_is_an_error_not_a_count(monkeypatch):
    import vtdexmanip.planner as planner

    monkeypatch.setattr(planner, "replay", lambda env, ep: (False, -1))
    with pytest.raises(PlanReplayError, match="succeeded in the search but not when its actions were replayed"):
        plan_object(HANDOVER, "apple", "seen", episodes=1, seed=777, config=PlannerConfig(samples=8, horizon=16),
                    log=lambda *a: None)
