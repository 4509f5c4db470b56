"""The device-resident env step (``EnvConfig(array_backend="torch")``, issue 13) against the numpy path.

Every task on the warp back end (Warp's CPU device), four worlds with different objects: a numpy-mode and a
torch-mode env from the same seed take the same 20 policy steps. The torch mode computes the joint targets in
float64 like the numpy mode, so both step the same physics and the state must agree within float32 round-off
(measured: bit for bit); observations and rewards are computed in float32 on tensors and in float64 on numpy,
so they agree within `TOL`. Episodes are cut to 8 steps and two worlds start at the task's success and its
failure / termination condition (`EDGES`: world 1 succeeds and world 2 is terminated on the first step, checked),
so that latching, termination, truncation and the autoreset path (in torch mode on the device) are compared
too, and at step 13 a NaN velocity makes one world unstable in both. The torch mode's resets draw from a
`torch.Generator` on the device, other numbers than the numpy mode's Generator: for these comparisons the
torch-mode env draws its reset noise from its own numpy Generator instead (`_replay_numpy_draws`: the same
numbers, copied to the device), so that the device reset code computes from the same draws with the noise on.
`test_device_reset` checks the device generator itself: without noise both modes reset to the same state, with
noise its draws lie in each task's ranges, differ between worlds, repeat for a seed, stay on the device and
are restored by set_state. Every run prints the tolerances and the measured differences.

The errors for a back end or task without torch support need no kernels and run in `make test`; the rest is
marked `warp` (`make test-gpu-parity`; kernel compilation on the first run, cache in ~/.cache/warp).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from vtdexmanip.tasks.base import EnvConfig, VTDexEnv
from vtdexmanip.tasks.registry import make_task

STEPS = 20
NUM_ENVS = 4
EPISODE = 8
UNSTABLE_AT = 13
TOL = {"state": 1e-5, "obs": 1e-5, "reward": 1e-5, "reward_term": 1e-5}
"""float32 tolerances: state (qpos, qvel, ctrl, sensordata, site_xpos, mocap), observations, rewards, terms."""
TASKS = ("bottle_cap", "faucet", "lever", "table_reorient", "inhand_reorient", "handover")


def _edge_bottle_cap(task, sim):  # past the success angle (6 rad); past the termination angle (6.15 rad)
    sim["qpos"][1, task.cap_q] = 6.05
    sim["qpos"][2, task.cap_q] = 6.2


def _edge_faucet(task, sim):  # the same angles on the handle
    sim["qpos"][1, task.handle_q] = 6.05
    sim["qpos"][2, task.handle_q] = 6.2


def _edge_lever(task, sim):  # past the success position (0.15 m); past the reset position (0.17 m)
    sim["qpos"][1, task.slide_q] = 0.16
    sim["qpos"][2, task.slide_q] = 0.18


def _edge_table_reorient(task, sim):  # the object at its goal orientation; slid 6 cm away (>= 5 cm)
    q = task.obj_q
    sim["qpos"][1, q + 3:q + 7] = sim["mocap_quat"][1, task.goal_mocap]
    sim["qpos"][2, q:q + 2] += 0.06


def _edge_inhand_reorient(task, sim):  # psi already 3.05 rad (> 3); the object below the drop height
    sim["mocap_pos"][1, task.track_mocap, 0] = 3.05
    sim["qpos"][2, task.obj_q + 2] = task.drop_z - 0.01


def _edge_handover(task, sim):  # the object at the goal position (success, latched); below the palms (fallen)
    sim["qpos"][1, task.obj_q:task.obj_q + 3] = task.goal_pos[1]
    sim["qpos"][2, task.obj_q + 2] = task.fall_z - 0.01


EDGES = {name: globals()[f"_edge_{name}"] for name in TASKS}
"""Per task: edit a sim state (get_state()["sim"]) so that world 1 succeeds and world 2 is terminated."""


def test_torch_mode_errors_name_backend_and_task():
    from vtdexmanip.tasks.faucet import FaucetTask

    able = ", ".join(TASKS)
    with pytest.raises(ValueError, match=rf"back end 'cpu'.*backend='warp' \(tasks: {able}\)"):
        VTDexEnv(make_task("bottle_cap"), EnvConfig(num_envs=2, array_backend="torch"))

    class NumpyOnlyFaucet(FaucetTask):  # a task that does not declare torch support (every built-in one does)
        array_backends = ("numpy",)

    with pytest.raises(ValueError, match=rf"task 'faucet' runs with array_backend 'numpy' only; 'torch' works for "
                                         rf"task\(s\) {able}"):
        VTDexEnv(NumpyOnlyFaucet(), EnvConfig(num_envs=2, backend="warp", device="cpu", array_backend="torch"))
    with pytest.raises(ValueError, match="array_backend must be one of"):
        VTDexEnv(make_task("bottle_cap"), EnvConfig(num_envs=2, array_backend="jax"))
    assert all(make_task(t).array_backends == ("numpy", "torch") for t in TASKS)


def _actions(seed: int = 3, num_actions: int = 20) -> np.ndarray:
    """A smooth random walk in [-1, 1] (float32: both modes get the same action values)."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-0.3, 0.3, (NUM_ENVS, num_actions))
    out = []
    for _ in range(STEPS):
        x = np.clip(x + rng.normal(0.0, 0.15, x.shape), -1.0, 1.0)
        out.append(x.astype(np.float32))
    return np.stack(out)


def _make(mode: str, action_ema: float = 1.0, task: str = "bottle_cap", reset_noise: bool = True,
          episode: int = EPISODE) -> VTDexEnv:
    names = make_task(task).object_names("seen")[:NUM_ENVS]
    cfg = EnvConfig(num_envs=NUM_ENVS, objects=tuple(names), seed=0, nthread=1, backend="warp", device="cpu",
                    array_backend=mode, action_ema=action_ema, reset_noise=reset_noise)
    cfg.tactile.hysteresis = (0.005, 0.02)  # tactile state carried over time (and reset) on the device
    return VTDexEnv(make_task(task, overrides={"episode_length": episode}), cfg)


def _replay_numpy_draws(env: VTDexEnv) -> None:
    """Make a torch-mode env draw its reset noise from its numpy Generator (``env.rng``, seeded, saved and
    restored like the numpy mode's, otherwise unused in torch mode), copied to the device: the numpy mode's
    numbers, in the order the shared reset code asks for them, for comparisons of the reset computations."""
    import torch

    device = env.sim.qpos.device
    env.uniform = lambda low, high, shape: torch.as_tensor(env.rng.uniform(low, high, size=shape), device=device)


def _start(env: VTDexEnv, state: dict) -> None:
    env.reset(seed=0)
    env.set_state(state)


def _np(x):
    return x if isinstance(x, np.ndarray) else x.cpu().numpy()


def _sim_state(env: VTDexEnv) -> dict[str, np.ndarray]:
    sim = env.sim
    out = {"qpos": sim.qpos, "qvel": sim.qvel, "ctrl": sim.ctrl, "sensordata": sim["sensordata"],
           "site_xpos": sim["site_xpos"], "mocap_pos": sim.mocap_pos, "mocap_quat": sim.mocap_quat}
    return {k: np.asarray(_np(v), dtype=np.float64) for k, v in out.items()}


@pytest.mark.warp
@pytest.mark.parametrize("task", TASKS)
def test_torch_mode_matches_numpy_mode(task, capsys):
    pytest.importorskip("mujoco_warp")
    import torch

    envs = {mode: _make(mode, task=task) for mode in ("numpy", "torch")}
    ref, dev = envs["numpy"], envs["torch"]
    _replay_numpy_draws(dev)
    ref.reset(seed=0)
    state = ref.get_state()
    EDGES[task](ref.task, state["sim"])  # world 1 at its success condition, world 2 at its termination condition
    obs_n, _ = ref.reset(seed=0)
    obs_t, _ = dev.reset(seed=0)
    diff = {"reset_obs": max(float(np.abs(obs_n[k] - _np(obs_t[k])).max()) for k in obs_n)}
    _start(ref, state)
    _start(dev, state)

    device = dev.sim.qpos.device
    assert isinstance(dev.sim.qpos, torch.Tensor) and dev.sim.qpos.dtype == torch.float32
    # one structure group (BottleCap: the 4 bottles batch into one MuJoCo Warp model): the task reads MuJoCo
    # Warp's own arrays (zero-copy), no host mirror; several (the other tasks' first 4 objects differ in
    # structure: 2-4 groups): (N, ...) tensors gathered from / scattered to the groups' arrays on the device
    groups = dev.sim.ngroups
    assert (groups == 1) == (task == "bottle_cap") == dev.sim._dense, groups
    if groups == 1:
        assert dev.sim.qpos.data_ptr() == dev.sim.device_arrays("qpos")[0].ptr
        assert dev.sim["site_xpos"].data_ptr() == dev.sim.device_arrays("site_xpos")[0].ptr
    else:
        assert dev.sim.qpos.data_ptr() not in {a.ptr for a in dev.sim.device_arrays("qpos")}

    acts = _actions(num_actions=ref.num_actions)
    dstate = dobs = drew = 0.0
    dterm: dict[str, float] = {}
    bits_same = bits_total = 0
    dones = successes = 0
    unstable_seen = 0
    for t in range(STEPS):
        if t == UNSTABLE_AT:  # a NaN velocity in world 3: both modes must flag it, zero its reward and reset it
            for env in (ref, dev):
                env.sim.qvel[3, env.hand_dadr[0]] = float("nan")
            with pytest.warns(RuntimeWarning, match="unstable simulation"):
                on, rn, tn, trn, inf_n = ref.step(acts[t])
            with pytest.warns(RuntimeWarning, match="unstable simulation"):
                ot, rt, tt, trt, inf_t = dev.step(torch.as_tensor(acts[t], device=device))
        else:
            on, rn, tn, trn, inf_n = ref.step(acts[t])
            ot, rt, tt, trt, inf_t = dev.step(torch.as_tensor(acts[t], device=device))
        np.testing.assert_array_equal(inf_n["unstable"], _np(inf_t["unstable"]), err_msg=f"unstable, step {t}")
        unstable_seen += int(inf_n["unstable"].sum())
        for v in (*ot.values(), rt, tt, trt, inf_t["success"], inf_t["unstable"], *inf_t["reward_terms"].values()):
            assert isinstance(v, torch.Tensor) and v.device == device
        assert rt.dtype == torch.float32 and tt.dtype == torch.bool and trt.dtype == torch.bool
        assert set(on) == set(ot) and all(ot[k].dtype == torch.float32 for k in ot)
        sn, st = _sim_state(ref), _sim_state(dev)
        dstate = max(dstate, max(float(np.abs(sn[k] - st[k]).max()) for k in sn))
        dobs = max(dobs, max(float(np.abs(on[k] - _np(ot[k])).max()) for k in on if k != "tactile"))
        bits_same += int((on["tactile"] == _np(ot["tactile"])).sum())
        bits_total += on["tactile"].size
        drew = max(drew, float(np.abs(rn - _np(rt)).max()))
        assert inf_n["reward_terms"].keys() == inf_t["reward_terms"].keys()
        for k, v in inf_n["reward_terms"].items():
            dterm[k] = max(dterm.get(k, 0.0), float(np.abs(v - _np(inf_t["reward_terms"][k])).max()))
        np.testing.assert_array_equal(tn, _np(tt), err_msg=f"terminated, step {t}")
        np.testing.assert_array_equal(trn, _np(trt), err_msg=f"truncated, step {t}")
        np.testing.assert_array_equal(inf_n["success"], _np(inf_t["success"]), err_msg=f"success, step {t}")
        if t == 0:  # the edge worlds did reach their conditions (in both modes: the flags are equal)
            assert inf_n["success"][1] and tn[2], (inf_n["success"], tn)
        assert ("episode" in inf_n) == ("episode" in inf_t)
        if "episode" in inf_n:
            en, et = inf_n["episode"], inf_t["episode"]
            np.testing.assert_array_equal(en["ids"], _np(et["ids"]))
            np.testing.assert_array_equal(en["length"], _np(et["length"]))
            np.testing.assert_array_equal(en["success"], _np(et["success"]))
            np.testing.assert_array_equal(en["object"], _np(et["object"]))
            np.testing.assert_allclose(en["return"], _np(et["return"]), atol=EPISODE * TOL["reward"], rtol=0)
            # the task's progress() (its maximum over the episode)
            np.testing.assert_allclose(en["progress_max"], _np(et["progress_max"]), atol=TOL["obs"], rtol=0)
            for k in on:
                np.testing.assert_allclose(inf_n["final_obs"][k], _np(inf_t["final_obs"][k]), atol=TOL["obs"], rtol=0)
        dones += int((tn | trn).sum())
        successes += int(inf_n["success"].sum())
    assert unstable_seen == 1 and ref.unstable_resets == dev.unstable_resets == 1
    if task == "handover":  # the giver's pads, which are not in the tactile group
        giver = dev.task.hand_touch(dev, "giver/")
        assert isinstance(giver, torch.Tensor) and giver.device == device
        np.testing.assert_allclose(ref.task.hand_touch(ref, "giver/"), _np(giver), atol=TOL["obs"], rtol=0)
    result = {"state": dstate, "obs": dobs, "reset_obs": diff["reset_obs"], "reward": drew, "reward_terms": dterm,
              "bits_agree": bits_same / bits_total, "dones": dones, "success_steps": successes, "groups": groups}
    with capsys.disabled():
        print(f"\n[device env] {task} warp cpu, {NUM_ENVS} objects, {STEPS} steps; tolerances {json.dumps(TOL)}")
        print(f"[device env] torch vs numpy mode: {json.dumps(result)}")
    # the comparison covers latching, termination and autoresets: it would pass vacuously without them
    assert successes > 0 and dones >= NUM_ENVS + 2, result
    assert dstate <= TOL["state"] and dobs <= TOL["obs"] and diff["reset_obs"] <= TOL["obs"], result
    assert drew <= TOL["reward"] and all(v <= TOL["reward_term"] for v in dterm.values()), result
    assert bits_same == bits_total, result

    # exact resume in torch mode: get_state (host data) and set_state replay the same steps
    snap = dev.get_state()
    first = [dev.step(torch.as_tensor(a, device=device)) for a in acts[:5]]
    dev.set_state(snap)
    again = [dev.step(torch.as_tensor(a, device=device)) for a in acts[:5]]
    for (o1, r1, *_), (o2, r2, *_) in zip(first, again):
        assert torch.equal(r1, r2) and all(torch.equal(o1[k], o2[k]) for k in o1)

    with pytest.raises(TypeError, match="takes actions as a torch tensor"):
        dev.step(acts[0])
    bad = torch.as_tensor(acts[0], device=device).clone()
    bad[2, 3] = float("nan")
    with pytest.raises(ValueError, match=r"NaN or inf in env\(s\) \[2\]"):
        dev.step(bad)
    ref.close()
    dev.close()


@pytest.mark.warp
def test_torch_mode_with_several_structure_groups(monkeypatch):
    """Worlds split over two structure groups, not in order: the (N, ...) tensors are gathered from and
    scattered to the groups' arrays on the device; the state must equal the numpy mode's as in one group.
    (With joint-target smoothing, whose previous target is read back from the device's ctrl.)"""
    pytest.importorskip("mujoco_warp")
    import torch

    from vtdexmanip.sim import warp_sim

    original = warp_sim.structure_groups

    def split(models, batchable):
        groups, per_world, structural = original(models, batchable)
        ids = np.concatenate(groups)
        return [ids[0::2], ids[1::2]], per_world, structural

    monkeypatch.setattr(warp_sim, "structure_groups", split)
    envs = {mode: _make(mode, action_ema=0.5) for mode in ("numpy", "torch")}
    ref, dev = envs["numpy"], envs["torch"]
    _replay_numpy_draws(dev)
    assert dev.sim.ngroups == 2 and not dev.sim._dense
    assert dev.sim.qpos.data_ptr() not in {a.ptr for a in dev.sim.device_arrays("qpos")}
    obs_n, _ = ref.reset(seed=0)
    obs_t, _ = dev.reset(seed=0)
    acts = _actions(seed=5)[:10]
    for a in acts:
        on, rn, *_ = ref.step(a)
        ot, rt, *_ = dev.step(torch.as_tensor(a))
    sn, st = _sim_state(ref), _sim_state(dev)
    for k in sn:
        np.testing.assert_allclose(sn[k], st[k], atol=TOL["state"], rtol=0, err_msg=k)
    for k in on:
        np.testing.assert_allclose(on[k], _np(ot[k]), atol=TOL["obs"], rtol=0, err_msg=k)
    np.testing.assert_allclose(rn, _np(rt), atol=TOL["reward"], rtol=0)
    ref.close()
    dev.close()


def _snapshot(env: VTDexEnv) -> dict[str, np.ndarray]:
    """`_sim_state` as copies (the numpy mode's are the sim's own arrays)."""
    return {k: v.copy() for k, v in _sim_state(env).items()}


@pytest.mark.warp
@pytest.mark.parametrize("task", TASKS)
def test_device_reset(task, monkeypatch, capsys):
    """The torch mode's reset on the device with its own generator (`VTDexEnv.reset_rng`).

    (a) ``reset_noise=False``: the same state as the numpy mode's reset, after a full reset and after a reset
    of two of the four worlds (handover's goal orientation is drawn even then, its one random quantity: a unit
    quaternion there). (b) noise on: the draws lie in the task's ranges (hand q in its interval, qdot within
    +-v, mount noise, object xy / yaw, hand-over position noise), differ between worlds, repeat for the same
    seed and change with another, go through no host copy (Tensor.cpu / Tensor.numpy raise meanwhile), and a
    set_state replays them exactly (it restores the generator: without its saved state the replay differs)."""
    pytest.importorskip("mujoco_warp")
    import torch

    ref, dev = (_make(mode, task=task, reset_noise=False, episode=2) for mode in ("numpy", "torch"))
    assert isinstance(dev.reset_rng, torch.Generator) and ref.reset_rng is ref.rng
    goal_quat = dev.task.goal_mocap if task == "handover" else None

    def compare(label):
        sn, st = _snapshot(ref), _snapshot(dev)
        if goal_quat is not None:
            q = st["mocap_quat"][:, goal_quat]
            np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)
            for s in (sn, st):
                s["mocap_quat"][:, goal_quat] = 0.0
        worst = max(float(np.abs(sn[k] - st[k]).max()) for k in sn)
        assert worst <= TOL["state"], (label, {k: float(np.abs(sn[k] - st[k]).max()) for k in sn})
        return worst

    ref.reset(seed=0)
    dev.reset(seed=0)
    worst = compare("full reset")
    free = _snapshot(ref)  # the noise-free reset state
    step = np.full((NUM_ENVS, ref.num_actions), 0.5, np.float32)
    ref.step(step)
    dev.step(torch.as_tensor(step))  # episode length 2: no reset yet
    stepped = _snapshot(ref)["qpos"]
    ref._reset_envs(np.array([1, 3]))
    dev._reset_envs(torch.tensor([1, 3]))
    worst = max(worst, compare("reset of worlds 1 and 3"))
    after = _snapshot(ref)["qpos"]
    np.testing.assert_array_equal(after[[0, 2]], stepped[[0, 2]])  # the other worlds are left alone
    assert np.abs(after[[1, 3]] - stepped[[1, 3]]).max() > 1e-3  # the reset worlds went back

    # (b) with noise: ranges of the draws
    dev.cfg.reset_noise = True
    dev.reset(seed=0)
    st = _snapshot(dev)
    cfg = dev.task.config
    lo, hi = dev.hand_lo, dev.hand_hi
    umin = -1.0 if task == "handover" else 0.0
    q = st["qpos"][:, dev.hand_qadr]
    q_lo = np.clip(cfg.hand_q_interval * (lo + (hi - lo) * umin), lo, hi)
    q_hi = np.clip(cfg.hand_q_interval * hi, lo, hi)
    eps = 1e-6
    assert np.all(q >= q_lo - eps) and np.all(q <= q_hi + eps), (q, q_lo, q_hi)
    qd = st["qvel"][:, dev.hand_dadr]
    assert np.all(np.abs(qd) <= cfg.hand_v_interval + eps)  # the free-object tasks' interval is 0
    moved = np.abs(q - free["qpos"][:, dev.hand_qadr]).max(axis=1)
    assert np.all(moved > 0), moved
    v = cfg.hand_v_interval > 0
    for i in range(NUM_ENVS):  # every world drew its own numbers
        for j in range(i):
            assert not np.allclose(q[i], q[j]) and not (v and np.allclose(qd[i], qd[j])), (i, j)
    checked = ["hand q"] + (["hand qdot"] if v else [])
    if getattr(cfg, "hand_root_noise", 0.0) > 0:
        mount = int(dev.mocap_ids["rh/"])
        d = st["mocap_pos"][:, mount] - free["mocap_pos"][:, mount]
        assert np.all(np.abs(d) <= cfg.hand_root_noise + eps) and np.all(np.abs(d).max(axis=1) > 0), d
        checked.append("mount noise")
    if task in ("table_reorient", "inhand_reorient", "handover"):
        oq = dev.task.obj_q
        d = st["qpos"][:, oq:oq + 3] - free["qpos"][:, oq:oq + 3]
        quat = st["qpos"][:, oq + 3:oq + 7]
        np.testing.assert_allclose(np.linalg.norm(quat, axis=1), 1.0, atol=1e-6)
        if task == "handover":
            assert np.all(np.abs(d) <= cfg.position_noise + eps) and np.all(np.abs(d).max(axis=1) > 0), d
            checked.append("object position noise")
        else:
            assert np.all(np.abs(d[:, :2]) <= cfg.xy_noise + eps) and np.all(np.abs(d[:, 2]) <= eps), d
            assert np.all(np.abs(d[:, :2]).max(axis=1) > 0), d
            # yaw_quat(yaw) = (cos(yaw / 2), 0, 0, sin(yaw / 2)): yaw in [-pi, pi] <=> w >= 0
            assert np.all(np.abs(quat[:, 1:3]) <= eps) and np.all(quat[:, 0] >= -eps), quat
            yaw = 2.0 * np.arctan2(quat[:, 3], quat[:, 0])
            assert np.all(np.abs(yaw) <= np.pi + eps) and len(set(np.round(yaw, 6))) == NUM_ENVS, yaw
            checked.append("object xy and yaw")
        assert len({tuple(np.round(r, 6)) for r in quat}) == NUM_ENVS
    dev.reset(seed=0)
    again = _snapshot(dev)
    for k in st:
        np.testing.assert_array_equal(st[k], again[k], err_msg=f"seed 0 twice: {k}")
    dev.reset(seed=1)
    assert not np.allclose(_snapshot(dev)["qpos"][:, dev.hand_qadr], q)

    # steps with resets (episode length 2) on the device: no host copy; set_state replays them exactly
    dev.reset(seed=0)
    acts = torch.as_tensor(_actions(num_actions=dev.num_actions)[:4])
    snap = dev.get_state()
    assert isinstance(snap["reset_rng"], torch.Tensor) and snap["reset_rng"].device.type == "cpu"

    def host_copy(*args, **kwargs):
        raise AssertionError("a host copy in a torch-mode step")

    with monkeypatch.context() as m:
        m.setattr(torch.Tensor, "cpu", host_copy)
        m.setattr(torch.Tensor, "numpy", host_copy)
        first = []
        for a in acts:
            obs, reward, terminated, truncated, info = dev.step(a)
            first.append((obs["proprio"], reward, dev.sim.qpos.clone()))
    assert bool(truncated.all()) and "episode" in info  # the last step reset every world
    dev.set_state(snap)
    for a, (p1, r1, q1) in zip(acts, first):
        obs, reward, *_ = dev.step(a)
        assert torch.equal(p1, obs["proprio"]) and torch.equal(r1, reward) and torch.equal(q1, dev.sim.qpos)
    stale = {k: v for k, v in snap.items() if k != "reset_rng"}  # the generator left where it is
    dev.set_state(stale)
    for a in acts:
        dev.step(a)
    assert not torch.equal(dev.sim.qpos, first[-1][2])
    with capsys.disabled():
        print(f"\n[device reset] {task}: no-noise reset vs numpy mode max |diff| {worst:.2e} (tolerance "
              f"{TOL['state']}); noise ranges checked: {', '.join(checked)}")
    ref.close()
    dev.close()


def test_gpu_stream_order_around_warp_launches():
    """On a GPU the physics runs on Warp's stream and the task code on torch's: `_warp_after_torch` must make
    Warp wait for the torch work before its launches and torch wait for Warp's after them (no GPU here: the
    two libraries are stood in for by recorders of those calls)."""
    from types import SimpleNamespace

    from vtdexmanip.sim.warp_sim import WarpSim

    calls = []

    class Stream:
        def __init__(self, name):
            self.name = name

        def wait_stream(self, other):
            calls.append(f"{self.name} waits for {other.name}")

    warp_stream = Stream("warp")
    current = SimpleNamespace(cuda_stream=1234)
    wp = SimpleNamespace(stream_from_torch=lambda s: calls.append("wrap") or Stream("torch"),
                         get_stream=lambda device: warp_stream)
    torch = SimpleNamespace(cuda=SimpleNamespace(current_stream=lambda device: current))
    sim = WarpSim.__new__(WarpSim)  # only the fields `_warp_after_torch` reads
    sim.wp, sim._torch, sim._tdevice, sim._torch_stream_cache = wp, torch, "cuda:0", (None, None)
    sim.device = SimpleNamespace(is_cuda=True)
    for _ in range(2):
        with sim._warp_after_torch():
            calls.append("launch")
    assert calls == ["wrap", "warp waits for torch", "launch", "torch waits for warp",
                     "warp waits for torch", "launch", "torch waits for warp"]  # the torch stream wrapped once
    sim.device = SimpleNamespace(is_cuda=False)  # Warp's CPU device runs in order: nothing to wait for
    calls.clear()
    with sim._warp_after_torch():
        calls.append("launch")
    assert calls == ["launch"]
