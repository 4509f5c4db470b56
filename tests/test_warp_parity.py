"""Parity of the warp back end (MuJoCo Warp on Warp's CPU device) with the cpu back end (C MuJoCo).

For each task, a few worlds with different objects start from the same state (the cpu env's reset,
copied into the warp env) and take the same 20 policy steps; joint positions, touch forces, tactile
bits, reward terms and success must agree within the tolerances below (float32 Warp vs float64 C,
contact-rich: the tolerances allow the drift of 40 substeps, not a different simulation). Every run
prints its tolerances and the measured differences.

Marked `warp`: deselected from `make test`; `make test-gpu-parity` runs it (kernel compilation on
the first run, cache in ~/.cache/warp or WARP_CACHE_PATH).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("mujoco_warp")

from vtdexmanip.tasks.base import EnvConfig, VTDexEnv  # noqa: E402
from vtdexmanip.tasks.registry import make_task  # noqa: E402

pytestmark = pytest.mark.warp

STEPS = 20

# worlds with different objects; where objects differ in geom types (free-object tasks) the warp back
# end runs them as separate structure groups, so these choices exercise both per-world fields and groups
OBJECTS = {
    "bottle_cap": 3,
    "faucet": 3,
    "lever": 3,
    "table_reorient": 3,
    "inhand_reorient": 3,
    "handover": 2,
}

TOLERANCES = {
    "hand_qpos": 0.05,      # rad, max over worlds, joints and steps
    "object_qpos": 0.02,    # m / rad / quaternion units, the task's object or mechanism joints
    "touch_force": 2.0,     # N, max |difference| of one pad
    "touch_force_mean": 0.2,  # N, mean |difference| over pads, worlds and steps
    "bits_agree": 0.95,     # fraction of (world, pad, step) tactile bits that agree
    "reward_term": 0.1,     # max |difference| of one term of one world at one step
    "success_equal": 1.0,   # fraction of (world, step) success flags that agree
}


def _actions(n: int, num_actions: int, steps: int, seed: int = 3) -> np.ndarray:
    """A smooth random walk in [-1, 1]: contact-making but not violent."""
    rng = np.random.default_rng(seed)
    a = np.zeros((steps, n, num_actions))
    x = rng.uniform(-0.3, 0.3, (n, num_actions))
    for t in range(steps):
        x = np.clip(x + rng.normal(0.0, 0.15, x.shape), -1.0, 1.0)
        a[t] = x
    return a


def run_parity(task_name: str, nobj: int, steps: int = STEPS, device: str = "cpu") -> dict:
    """Step a cpu and a warp env of `task_name` side by side; return the measured differences."""
    task = make_task(task_name)
    names = task.object_names("seen")[:nobj]
    envs = {}
    for backend in ("cpu", "warp"):
        cfg = EnvConfig(num_envs=nobj, objects=tuple(names), seed=0, nthread=1, backend=backend,
                        device=device if backend == "warp" else None)
        envs[backend] = VTDexEnv(make_task(task_name), cfg)
    cpu, warp = envs["cpu"], envs["warp"]
    cpu.reset(seed=0)
    warp.reset(seed=0)
    warp.set_state(cpu.get_state())
    hand_q = cpu.hand_qadr
    other_q = np.setdiff1d(np.arange(cpu.model.nq), hand_q)
    acts = _actions(nobj, cpu.num_actions, steps)
    dq, dobj, dforce, dforce_sum, bits_same, bits_total, succ_same, succ_total = 0.0, 0.0, 0.0, 0.0, 0, 0, 0, 0
    dterms: dict[str, float] = {}
    max_force = 0.0
    for t in range(steps):
        oc, _, tc, trc, ic = cpu.step(acts[t])
        ow, _, tw, trw, iw = warp.step(acts[t])
        assert not ic["unstable"].any() and not iw["unstable"].any(), f"{task_name}: unstable at step {t}"
        dq = max(dq, float(np.abs(cpu.sim.qpos[:, hand_q] - warp.sim.qpos[:, hand_q]).max()))
        if other_q.size:
            dobj = max(dobj, float(np.abs(cpu.sim.qpos[:, other_q] - warp.sim.qpos[:, other_q]).max()))
        f = np.abs(oc["tactile_force"] - ow["tactile_force"])
        dforce = max(dforce, float(f.max()))
        dforce_sum += float(f.sum())
        max_force = max(max_force, float(oc["tactile_force"].max()))
        bits_same += int((oc["tactile"] == ow["tactile"]).sum())
        bits_total += oc["tactile"].size
        succ_same += int((ic["success"] == iw["success"]).sum())
        succ_total += ic["success"].size
        for k, v in ic["reward_terms"].items():
            dterms[k] = max(dterms.get(k, 0.0), float(np.abs(np.asarray(v) - np.asarray(iw["reward_terms"][k])).max()))
        assert np.array_equal(tc, tw) and np.array_equal(trc, trw), f"{task_name}: termination differs at step {t}"
    out = {
        "task": task_name, "objects": names, "warp_groups": warp.sim.ngroups,
        "per_world_fields": len(warp.sim.per_world_fields), "hand_qpos": dq, "object_qpos": dobj,
        "touch_force": dforce, "touch_force_mean": dforce_sum / (steps * nobj * oc["tactile_force"].shape[1]),
        "max_touch_force_cpu": max_force, "bits_agree": bits_same / bits_total,
        "success_equal": succ_same / succ_total, "reward_terms": dterms,
    }
    cpu.close()
    warp.close()
    return out


def check(result: dict) -> list[str]:
    """The tolerances `result` violates (empty: parity holds)."""
    bad = []
    for key in ("hand_qpos", "object_qpos", "touch_force", "touch_force_mean"):
        if not result[key] <= TOLERANCES[key]:
            bad.append(f"{key} {result[key]:.4g} > {TOLERANCES[key]}")
    for key in ("bits_agree", "success_equal"):
        if not result[key] >= TOLERANCES[key]:
            bad.append(f"{key} {result[key]:.4g} < {TOLERANCES[key]}")
    for k, v in result["reward_terms"].items():
        if not v <= TOLERANCES["reward_term"]:
            bad.append(f"reward term {k} {v:.4g} > {TOLERANCES['reward_term']}")
    return bad


@pytest.mark.parametrize("task_name", list(OBJECTS))
def test_warp_matches_cpu(task_name, capsys):
    result = run_parity(task_name, OBJECTS[task_name])
    with capsys.disabled():
        print(f"\n[warp parity] tolerances {json.dumps(TOLERANCES)}")
        print(f"[warp parity] {json.dumps(result)}")
    assert result["max_touch_force_cpu"] > 0.0, f"{task_name}: no pad touched anything; the test checks no contact"
    bad = check(result)
    assert not bad, f"{task_name}: warp back end differs from cpu: {'; '.join(bad)}"
