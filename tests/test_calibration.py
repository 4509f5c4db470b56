"""Calibration: cards, chance success, and the asymmetric critic."""

import json
import os

import numpy as np
import pytest
import torch

from vtdexmanip.calibrate import calibrate, card_markdown, make_policy, rollout, write_card
from vtdexmanip.rl.env_factory import make_env
from vtdexmanip.rl.train import RunConfig, Trainer


def test_card_has_every_policy_split_and_term(tmp_path):
    card = calibrate("handover", episodes=6, seed=0, nthread=1, log=lambda *a: None)
    for kind in ("zero", "random", "smoothed_random"):
        for split in ("seen", "unseen"):
            entry = card["policies"][kind][split]
            assert 0.0 <= entry["success_rate"] <= 1.0 and entry["episodes"] >= 6
            assert set(entry["objects"]) == set(make_env("handover", 1, 0, split).task.object_names(split))
    env = make_env("handover", 2, 0)
    env.reset(seed=0)
    *_, info = env.step(np.zeros((2, env.num_actions), np.float32))
    assert set(card["reward_terms_random"]["seen"]) == set(info["reward_terms"])
    assert card["env_steps_per_s"]["random"]["seen"] > 0
    js, md = write_card(card, str(tmp_path), "vtdex calibrate --task handover")
    text = open(md).read()
    assert "smoothed_random" in text and "| random |" in text and "handover" in text


def test_feasibility_only_merges_one_object_into_an_existing_card(tmp_path):
    import json
    import os

    base = json.load(open(os.path.join(os.path.dirname(__file__), "..", "docs", "calibration", "handover.json")))
    base.pop("feasibility", None)
    chance = json.dumps(base["policies"], sort_keys=True)
    card = calibrate("handover", card=base, objects=("apple",), population=4, resets=1, generations=1,
                     feasibility_episodes=2, nthread=1, log=lambda *a: None)
    assert json.dumps(card["policies"], sort_keys=True) == chance  # chance policies were not rolled out again
    seen = card["feasibility"]["seen"]
    assert list(seen["objects"]) == ["apple"] and seen["objects_searched"] == 1 and seen["objects_total"] == 5
    assert "unseen" not in card["feasibility"] and seen["objects"]["apple"]["episodes"] == 2
    assert "(1 of 5 objects)" in card_markdown(card, "cmd") and "not searched" in card_markdown(card, "cmd")
    with pytest.raises(ValueError, match="banana.*not among handover's objects"):
        calibrate("handover", card=base, objects=("banana",), log=lambda *a: None)
    with pytest.raises(ValueError, match="card is for task 'handover', not 'lever'"):
        calibrate("lever", card=base, log=lambda *a: None)


@pytest.mark.parametrize("task,episodes", [("bottle_cap", 10), ("faucet", 10), ("lever", 10), ("table_reorient", 10),
                                           ("inhand_reorient", 10), ("handover", 16)])
def test_random_policy_rarely_succeeds(task, episodes):
    env = make_env(task, episodes, seed=3, nthread=1)
    res = rollout(env, make_policy("random", env.num_envs, env.num_actions, 3), 1)
    assert np.sum(res.success * res.episodes) <= 0.05 * res.episodes.sum() + 1e-9


def test_critic_sees_privileged_state_actor_does_not(tmp_path):
    sym = Trainer(RunConfig(task="bottle_cap", method="t", num_envs=2, nthread=1, asymmetric=False,
                            out=str(tmp_path / "sym")), quiet=True)
    asym = Trainer(RunConfig(task="bottle_cap", method="t", num_envs=2, nthread=1, asymmetric=True,
                             out=str(tmp_path / "asym")), quiet=True)
    assert "privileged" not in asym.groups and "privileged" in asym.critic_groups
    assert asym.train_cfg["obs_groups"]["actor"] == sym.train_cfg["obs_groups"]["actor"]
    a_sym, a_asym = sym.alg.get_policy(), asym.alg.get_policy()
    assert a_sym.state_enc.in_features == a_asym.state_enc.in_features == 48
    priv = asym.env.privileged_dim
    assert asym.alg.critic.state_enc.in_features == 48 + priv
    assert sym.alg.critic.state_enc.in_features == 48


def test_privileged_actor_sees_the_privileged_group_and_reloads(tmp_path):
    run = tmp_path / "priv"
    from vtdexmanip.rl.train import train
    from vtdexmanip.rl.checkpointing import load_policy
    trainer = train(RunConfig(task="bottle_cap", method="base", num_envs=2, nthread=1, iterations=1,
                              actor_privileged=True, out=str(run)), quiet=True)
    priv = trainer.env.privileged_dim
    first = lambda m: next(x for x in m.modules() if isinstance(x, torch.nn.Linear)).in_features  # noqa: E731
    assert "privileged" in trainer.groups and first(trainer.alg.get_policy()) == 48 + priv
    assert RunConfig(task="bottle_cap", actor_privileged=True).run_dir().endswith("base_privileged/seed0")
    policy = load_policy(str(run))  # the saved config rebuilds the wider actor
    assert first(policy.actor) == 48 + priv
    obs = trainer.vec.get_observations()
    assert policy(obs).shape == (2, trainer.env.num_actions)


def test_paper_preset_follows_the_original_schedule_per_task():
    p = RunConfig(task="lever", method="t", preset="paper").resolved_preset()
    assert (p.iterations, p.num_learning_epochs, p.save_interval, p.num_mini_batches) == (6000, 10, 100, 4)
    p = RunConfig(task="handover", method="base", preset="paper").resolved_preset()
    assert (p.iterations, p.num_learning_epochs, p.num_envs, p.hidden_dims) == (2200, 5, 200, (1024, 1024, 512))
    assert RunConfig(task="faucet", method="vt_resnet18", preset="paper").resolved_preset().num_mini_batches == 16
    q = RunConfig(task="lever", method="t", preset="quick").resolved_preset()
    assert q.iterations == 300 and q.num_learning_epochs == 5
    steps = {t: RunConfig(task=t, preset="paper").resolved_preset().iterations * 200 * 32
             for t in ("bottle_cap", "faucet", "table_reorient")}
    assert steps == {"bottle_cap": 16_000_000, "faucet": 13_440_000, "table_reorient": 32_640_000}


def test_curves_write_csv_and_png(tmp_path):
    from vtdexmanip.cli import main

    run = tmp_path / "run"
    tr_cfg = RunConfig(task="handover", method="base", num_envs=2, iterations=2, nthread=1, out=str(run))
    from vtdexmanip.rl.train import train

    train(tr_cfg, quiet=True)
    assert main(["curves", str(run), "--out", str(tmp_path / "c")]) == 0
    rows = (tmp_path / "c" / "handover_base.csv").read_text().splitlines()
    assert rows[0].startswith("iteration,env_steps,success_rate") and len(rows) == 3
    assert (tmp_path / "c" / "handover.png").read_bytes()[:4] == b"\x89PNG"
    assert main(["curves", str(tmp_path), "--out", str(tmp_path / "d")]) == 2
    # redrawn from the CSV alone (the run folder gone), with an evaluation marker from --evals
    evals = tmp_path / "evals"
    evals.mkdir()
    (evals / "handover_base.json").write_text(json.dumps({"splits": {"seen": {"success_rate": 0.25}}}))
    csv_in = tmp_path / "c" / "handover_base.csv"
    assert main(["curves", str(csv_in), "--out", str(tmp_path / "e"), "--evals", str(evals)]) == 0
    assert (tmp_path / "e" / "handover_base.csv").read_text() == csv_in.read_text()
    assert (tmp_path / "e" / "handover.png").read_bytes()[:4] == b"\x89PNG"
    assert main(["curves", str(csv_in), "--out", str(tmp_path / "c")]) == 0  # in place: same rows
    assert (tmp_path / "c" / "handover_base.csv").read_text().splitlines() == rows
    bad = tmp_path / "nothing_base.csv"
    bad.write_text(csv_in.read_text())
    assert main(["curves", str(bad), "--out", str(tmp_path / "f")]) == 2
    assert main(["curves", str(tmp_path / "missing.csv"), "--out", str(tmp_path / "f")]) == 2


def test_torch_thread_defaults(monkeypatch):
    from vtdexmanip.rl.env_factory import torch_threads_for

    monkeypatch.delenv("VTDEX_LEGACY_THREADS", raising=False)
    assert torch_threads_for(RunConfig(method="t")) == 1
    assert torch_threads_for(RunConfig(method="base", torch_threads=3)) == 3
    assert torch_threads_for(RunConfig(method="v")) >= 1
    monkeypatch.setenv("VTDEX_LEGACY_THREADS", "1")
    assert torch_threads_for(RunConfig(method="t")) == 0


def test_feasibility_run_adds_a_closed_loop_controller_to_the_card(tmp_path, capsys):
    import json
    import shutil
    from pathlib import Path

    from vtdexmanip.cli import main

    docs = Path(__file__).resolve().parents[1] / "docs"
    run = tmp_path / "run"
    shutil.copytree(docs / "results" / "reference" / "bottle_cap_t", run)  # eval writes eval.json into the run
    cards = tmp_path / "cards"
    cards.mkdir()
    base = json.load(open(docs / "calibration" / "bottle_cap.json"))
    base.pop("feasibility_policy", None)
    (cards / "bottle_cap.json").write_text(json.dumps(base))
    chance = json.dumps(base["policies"], sort_keys=True)
    config = json.loads((run / "config.json").read_text())
    config["run"]["task_set"] = {"episode_length": "300"}  # a changed task: refused, naming the field
    (run / "config.json").write_text(json.dumps(config))
    assert main(["calibrate", "--task", "bottle_cap", "--feasibility-run", str(run), "--out", str(cards)]) == 2
    err = capsys.readouterr().err
    assert "trained on a changed task" in err and "episode_length change more than its reward" in err
    config["run"]["task_set"] = {"reward_scales.velocity": "2"}  # a reward-only change: the task is the card's
    (run / "config.json").write_text(json.dumps(config))
    assert main(["calibrate", "--task", "bottle_cap", "--feasibility-run", str(run), "--feasibility-episodes", "1",
                 "--out", str(cards)]) == 0
    assert json.load(open(cards / "bottle_cap.json"))["feasibility_policy"]["trained_reward_set"] == \
        {"reward_scales.velocity": "2"}
    assert "trained with reward_scales.velocity=2" in (cards / "bottle_cap.md").read_text()
    config["run"]["task_set"] = {}
    (run / "config.json").write_text(json.dumps(config))
    assert main(["calibrate", "--task", "bottle_cap", "--feasibility-run", str(run), "--feasibility-episodes", "1",
                 "--out", str(cards)]) == 0
    card = json.load(open(cards / "bottle_cap.json"))
    assert json.dumps(card["policies"], sort_keys=True) == chance  # the chance policies were not rolled out again
    fp = card["feasibility_policy"]
    assert fp["method"] == "t" and not fp["actor_privileged"] and fp["env_steps"] == fp["iteration"] * 128 * 32
    for split, n in (("seen", 10), ("unseen", 5)):
        rates = [o["success_rate"] for o in fp[split]["objects"].values()]
        assert len(rates) == n and fp[split]["objects_at_target"] == sum(r >= 0.9 for r in rates)
        assert all(o["episodes"] == 1 for o in fp[split]["objects"].values())
    md = (cards / "bottle_cap.md").read_text()
    assert "feasibility (PPO `t`" in md and "| target met |" in md and card["command"] in md
    # the same controller with sampled actions: a second row; the card's controller is the better of the two
    assert main(["calibrate", "--task", "bottle_cap", "--feasibility-run", str(run), "--feasibility-episodes", "1",
                 "--feasibility-stochastic", "--out", str(cards)]) == 0
    card = json.load(open(cards / "bottle_cap.json"))
    assert set(card["feasibility_policies"]) == {"mean", "sampled"} and (run / "eval_stochastic.json").exists()
    assert card["feasibility_policy"] in card["feasibility_policies"].values()
    md = (cards / "bottle_cap.md").read_text()
    assert "mean actions)" in md and "sampled actions)" in md
    assert main(["calibrate", "--task", "lever", "--feasibility-run", str(run), "--out", str(cards)]) == 2
    assert "is a 'bottle_cap' run; the card is for 'lever'" in capsys.readouterr().err


def test_best_per_object_takes_a_specialist_where_it_beats_the_generalist():
    from vtdexmanip.calibrate import update_best_per_object

    def objs(**rates):
        return {n: {"success_rate": r, "episodes": 20} for n, r in rates.items()}

    card = {"feasibility_policies": {
        "mean": {"seen": {"objects": objs(a=0.95, b=0.5)}, "unseen": {"objects": objs(c=0.2)}},
        "sampled": {"seen": {"objects": objs(a=0.9, b=0.6)}, "unseen": {"objects": objs(c=0.3)}}},
        "feasibility_specialists": {"runs/b|mean": {"run": "runs/b", "actions": "mean", "objects": {
            "b": {"success_rate": 1.0, "episodes": 20, "split": "seen"},
            "c": {"success_rate": 0.1, "episodes": 20, "split": "unseen"}}}}}
    best = update_best_per_object(card)["feasibility_best"]
    assert best["seen"]["objects"]["a"]["controller"] == "generalist (mean)"
    assert best["seen"]["objects"]["b"] == {"success_rate": 1.0, "episodes": 20, "controller": "specialist runs/b (mean)"}
    assert best["unseen"]["objects"]["c"]["controller"] == "generalist (sampled)"  # 0.3 beats the specialist's 0.1
    assert (best["seen"]["objects_at_target"], best["unseen"]["objects_at_target"]) == (2, 0)


def test_a_specialist_fine_tuned_on_one_object_joins_the_card(tmp_path, capsys):
    import json
    import shutil
    from pathlib import Path

    from vtdexmanip.cli import main

    docs = Path(__file__).resolve().parents[1] / "docs"
    cards = tmp_path / "cards"
    cards.mkdir()
    shutil.copy(docs / "calibration" / "bottle_cap.json", cards / "bottle_cap.json")
    ref, spec = docs / "results" / "reference" / "bottle_cap_t", tmp_path / "spec"
    assert main(["train", "--task", "bottle_cap", "--method", "t", "--num-envs", "2", "--iterations", "1",
                 "--threads", "1", "--quiet", "--init-from", str(ref), "--object", "pill_bottle",
                 "--out", str(spec)]) == 0
    assert main(["calibrate", "--task", "bottle_cap", "--feasibility-run", str(spec), "--feasibility-episodes", "1",
                 "--out", str(cards)]) == 0
    card = json.load(open(cards / "bottle_cap.json"))
    (entry,) = card["feasibility_specialists"].values()
    assert set(entry["objects"]) == {"pill_bottle"} and entry["objects"]["pill_bottle"]["split"] == "unseen"
    assert os.path.abspath(entry["init_from"]) == str(ref) and entry["iteration"] == 1 and entry["objects"]["pill_bottle"]["episodes"] == 1
    assert entry["command"].startswith("vtdex calibrate ")  # the command line that added it
    best = card["feasibility_best"]
    assert best["seen"]["objects_total"] == 10 and best["unseen"]["objects_total"] == 5
    generalist = max(e["unseen"]["objects"]["pill_bottle"]["success_rate"] for e in card["feasibility_policies"].values())
    assert best["unseen"]["objects"]["pill_bottle"]["success_rate"] == \
        max(generalist, entry["objects"]["pill_bottle"]["success_rate"])
    md = (cards / "bottle_cap.md").read_text()
    assert "feasibility specialist (PPO `t` on its objects only, fine-tuned from" in md
    assert "Best closed-loop controller per object" in md
    # the same run again replaces its entry instead of adding one; --feasibility-seed is stored with it
    assert main(["calibrate", "--task", "bottle_cap", "--feasibility-run", str(spec), "--feasibility-episodes", "1",
                 "--feasibility-seed", "777", "--out", str(cards)]) == 0
    (entry,) = json.load(open(cards / "bottle_cap.json"))["feasibility_specialists"].values()
    assert entry["seed"] == 777
