"""The benchmark protocol (issue: does touch help?): the hand's mount is the task's, the original's critic, noise
and exploration by default, protocol 1 runs keep their own settings, and the report's statistics."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from vtdexmanip.rl.run_config import ORIGINAL_NOISE, PROTOCOL, RunConfig, run_config_from_dict
from vtdexmanip.tasks.base import EnvConfig, VTDexEnv
from vtdexmanip.tasks.registry import make_task

PART = {"bottle_cap": ("body", "cap"), "faucet": ("site", "handle_grip"), "lever": ("site", "handle")}


def _mount_and_part(task_name: str, placement: str, objects: list[str], noise: bool):
    task = make_task(task_name, overrides={"placement": placement})
    env = VTDexEnv(task, EnvConfig(num_envs=len(objects), objects=tuple(objects), seed=0, nthread=1,
                                   reset_noise=noise))
    env.reset(seed=1)
    out = []
    kind, name = PART[task_name]
    for i in range(env.num_envs):
        model, data = env.object_models[env.object_index[i]], env.sim.get_data(i)
        import mujoco

        mujoco.mj_kinematics(model, data)
        palm = data.xpos[model.body("rh/robot0:palm").id].copy()
        part = data.xpos[model.body(name).id] if kind == "body" else data.site_xpos[model.site(name).id]
        out.append((palm, part.copy()))
    env.close()
    return out


@pytest.mark.parametrize("task_name", ["bottle_cap", "faucet", "lever"])
def test_mount_is_the_tasks_not_the_objects(task_name):
    """Two objects of a task: the same hand pose at the zero reset and up to the +-1 cm root noise, while the
    hand-to-part offset differs between them by more than a centimetre; placement "object" is the opposite."""
    task = make_task(task_name)
    names = [o.name for o in task.objects("seen")]
    poses = _mount_and_part(task_name, "task", names, noise=False)
    palms = np.array([p for p, _ in poses])
    offsets = np.array([p - q for p, q in poses])
    assert np.abs(palms - palms[0]).max() < 1e-9
    assert np.ptp(offsets[:, 2]) > 0.015 and np.ptp(offsets[:, 0]) > 0.01
    noisy = np.array([p for p, _ in _mount_and_part(task_name, "task", names, noise=True)])
    assert 0 < np.abs(noisy - palms[0]).max() <= 0.0101 + 0.005  # root noise (+ the fingers' reset jitter)
    legacy = _mount_and_part(task_name, "object", names, noise=False)
    legacy_offsets = np.array([p - q for p, q in legacy])
    assert np.ptp(np.array([p for p, _ in legacy])[:, 2]) > 0.01  # the legacy mount moves with the object
    assert np.ptp(legacy_offsets[:, 2]) < np.ptp(offsets[:, 2])


@pytest.mark.parametrize("task_name", ["bottle_cap", "faucet", "lever"])
def test_unseen_offsets_lie_outside_the_seen_ones(task_name):
    task = make_task(task_name)
    seen = np.array([task.placement_shift(o) + [0, 0, o_top(task_name, o)] for o in task.objects("seen")])
    unseen = np.array([task.placement_shift(o) + [0, 0, o_top(task_name, o)] for o in task.objects("unseen")])
    for axis in (0, 2):  # along the fingers and the height of the part's top
        lo, hi = seen[:, axis].min(), seen[:, axis].max()
        assert np.all((unseen[:, axis] < lo - 1e-6) | (unseen[:, axis] > hi + 1e-6)), axis


def o_top(task_name, obj):
    return getattr(obj, {"bottle_cap": "cap_top", "faucet": "handle_top", "lever": "top"}[task_name])


def test_placement_refuses_unknown_values():
    task = make_task("lever", overrides={"placement": "hand"})
    with pytest.raises(ValueError, match="placement must be one of task, object"):
        task.placement_shift(task.objects("seen")[0])


def test_protocol_defaults():
    cfg = RunConfig(task="bottle_cap", method="t")
    assert cfg.protocol == PROTOCOL == 2
    assert cfg.asymmetric is False
    assert cfg.noise_on() and cfg.env_dr() == ORIGINAL_NOISE
    assert cfg.task_overrides() == {}
    assert cfg.resolved_preset().exploration == "original"
    assert RunConfig(task="table_reorient", method="base").noise_on()
    for task in ("faucet", "lever", "inhand_reorient", "handover"):
        assert not RunConfig(task=task, method="t").noise_on() and RunConfig(task=task, method="t").env_dr() is None
    assert not RunConfig(task="bottle_cap", method="t", original_noise=False).noise_on()
    assert make_task("bottle_cap").config.placement == "task"


def test_protocol_one_runs_keep_their_settings():
    old = run_config_from_dict({"task": "lever", "method": "t", "seed": 3})
    assert old.protocol == 1 and old.asymmetric is True and not old.noise_on()
    assert old.task_overrides() == {"placement": "object"}
    assert run_config_from_dict({"task": "faucet", "method": "t"}).task_overrides() == {
        "placement": "object", "handle_damping": 0.5}
    assert old.resolved_preset().exploration == "rsl"
    old_bc = run_config_from_dict({"task": "bottle_cap", "method": "t", "task_set": {"placement": "task"}})
    assert old_bc.task_overrides() == {"placement": "task"} and old_bc.env_dr() is None
    with pytest.raises(ValueError, match="protocol must be 1 or 2"):
        RunConfig(task="lever", method="t", protocol=7)


def test_original_gaussian_std_is_sigma_squared_and_kl_uses_sigma():
    from vtdexmanip.rl.policy import OriginalGaussian

    d = OriginalGaussian(3, init_std=0.8, std_type="log")
    d.update(torch.zeros(2, 3))
    assert torch.allclose(d.std.detach(), torch.full((2, 3), 0.64))
    mean, std = d.params
    new = (mean + 0.1, std)
    # KL as if the std were sigma = 0.8: 3 * 0.1^2 / (2 * 0.64)
    assert math.isclose(float(d.kl_divergence((mean, std), new)[0].detach()), 3 * 0.01 / (2 * 0.64), rel_tol=1e-5)


def test_report_statistics_equal_a_hand_computation():
    """IQM and P(T > Base) of a fixed table: the IQM is the mean of the middle half, P(X > Y) the share of
    (x, y) pairs with x > y (ties half), averaged over tasks."""
    from vtdexmanip.bench import stats

    x = np.array([[0.1, 0.5], [0.2, 0.6], [0.3, 0.7], [0.4, 0.8]])
    y = np.array([[0.0, 0.5], [0.1, 0.5], [0.1, 0.6], [0.2, 0.9]])
    assert math.isclose(stats.iqm(x), (0.3 + 0.4 + 0.5 + 0.6) / 4)
    q, lo, hi = stats.iqm_ci(x)
    assert math.isclose(q, 0.45) and lo <= q <= hi and 0.1 <= lo and hi <= 0.8
    p, plo, phi = stats.probability_of_improvement(x, y)
    assert math.isclose(p, (13.5 / 16 + 9.5 / 16) / 2)
    assert plo <= p <= phi
    assert stats.probability_of_improvement(y + 2, y)[0] == 1.0


def test_report_statistics_section(tmp_path):
    """`vtdex report` on run folders with bench results: the statistics table, P(T > Base), profiles; a
    protocol 1 run stays out and is named in the notes."""
    from vtdexmanip.bench.report import write_report

    def run(task, method, seed, rate, protocol=2):
        d = tmp_path / "runs" / task / method / f"p{protocol}" / f"seed{seed}"
        d.mkdir(parents=True)
        run_cfg = {"task": task, "method": method, "seed": seed}
        if protocol == 2:
            run_cfg["protocol"] = 2
        (d / "config.json").write_text(json.dumps({"run": run_cfg}))
        splits = {s: {"success_rate": rate, "sampled_success_rate": rate / 2, "episodes": 100} for s in
                  ("seen", "unseen")}
        (d / "bench.json").write_text(json.dumps({"version": "x", "variant": "default", "iteration": 1,
                                                   "eval": {"conditions": {"default": {"splits": splits}}}}))

    for seed, (b, t) in enumerate([(0.1, 0.5), (0.2, 0.6), (0.3, 0.7), (0.4, 0.8), (0.5, 0.9)]):
        run("lever", "base", seed, b)
        run("lever", "t", seed, t)
    run("lever", "t", 9, 0.0, protocol=1)
    out = tmp_path / "report"
    write_report(str(tmp_path / "runs"), str(out))
    md = (out / "tables.md").read_text()
    assert "## Statistics" in md and "P(T > Base)" in md
    st = json.loads((out / "stats.json").read_text())["default"]
    t_cell = next(c for c in st["cells"] if c["method"] == "t")
    assert t_cell["seeds"] == [0, 1, 2, 3, 4]
    assert math.isclose(t_cell["seen"]["iqm"], 0.7) and math.isclose(t_cell["seen"]["sampled_mean"], 0.35)
    imp = st["improvement"][0]
    assert imp["scope"] == "lever" and math.isclose(imp["seen"]["p"], 24.5 / 25)  # one tie (0.5 vs 0.5)
    assert "protocol 1" in md and "p1/seed9" in md
    assert (out / "profiles_default_seen.png").exists()
