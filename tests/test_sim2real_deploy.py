"""Deployment loop: voltages to bits, frames to the training size, watchdog, and the simulated robot."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import vtdexmanip.rl.train as tr
from vtdexmanip.rl.train import RunConfig
from vtdexmanip.sim2real.deploy import (ActuatorSink, DeploymentLoop, LoopConfig, SensorFrame, SensorSource, SimSink,
                                        SimSource, SimSourceConfig, VoltageBinarizer, crop_resize, rehearse)
from vtdexmanip.sim2real.export import export_run
from vtdexmanip.tactile import force_to_voltage


@pytest.fixture(scope="module")
def policy_file(tmp_path_factory):
    root = tmp_path_factory.mktemp("deploy")
    old = tr.PRESETS["quick"]
    tr.PRESETS["quick"] = dataclasses.replace(old, num_steps_per_env=4, hidden_dims=(32, 32), save_interval=1)
    try:
        tr.train(RunConfig(task="bottle_cap", method="t", num_envs=2, iterations=1, nthread=1, torch_threads=1,
                           out=str(root / "t")), quiet=True)
        return export_run(str(root / "t"), "onnx")
    finally:
        tr.PRESETS["quick"] = old


def test_voltage_threshold_and_hysteresis():
    b = VoltageBinarizer()
    assert b.threshold == 0.2 and b.threshold_force == pytest.approx(((0.2 - 0.0398) / 0.7216) ** (1 / 0.5025))
    u = force_to_voltage(np.array([0.0, 0.04, 0.06, 5.0] + [0.0] * 16))
    assert b(u)[:4].tolist() == [0, 0, 1, 1]
    h = VoltageBinarizer(hysteresis=(0.15, 0.3))
    seq = [0.2, 0.35, 0.2, 0.1, 0.2]
    assert [h(np.full(20, v))[0] for v in seq] == [0, 1, 1, 0, 0]
    with pytest.raises(ValueError, match="hysteresis"):
        VoltageBinarizer(hysteresis=(0.3, 0.1))


def test_crop_resize_takes_the_centred_square():
    frame = np.zeros((60, 100, 3), np.uint8)
    frame[:, 20:80] = 200  # the centred 60x60 square
    out = crop_resize(frame, 30)
    assert out.shape == (30, 30, 3) and out.min() == 200
    assert crop_resize(frame, 10, box=(0, 0, 20, 20)).max() == 0
    with pytest.raises(ValueError, match="does not fit"):
        crop_resize(frame, 10, box=(0, 0, 200, 20))


class _Clock(SensorSource):
    """Fresh joint / glove data until `freeze_at`, then the same old frame forever."""

    def __init__(self, freeze_at=5, thaw_at=None):
        self.t, self.k, self.freeze_at, self.thaw_at = 0.0, 0, freeze_at, thaw_at
        self.frame = None

    def now(self):
        return self.t

    def read(self):
        frozen = self.k >= self.freeze_at and (self.thaw_at is None or self.k < self.thaw_at)
        if not frozen or self.frame is None:
            self.frame = SensorFrame(np.zeros(24), np.zeros(24), self.t, np.full(20, 0.5), self.t)
        self.k += 1
        self.t += 1 / 60
        return self.frame


class _Record(ActuatorSink):
    def __init__(self):
        self.sent, self.holds = [], 0

    def send(self, targets):
        self.sent.append(np.array(targets))

    def hold(self):
        self.holds += 1


def test_watchdog_holds_the_last_target_says_so_and_resumes(policy_file):
    src, sink, msgs = _Clock(freeze_at=5, thaw_at=20), _Record(), []
    loop = DeploymentLoop(policy_file, src, sink, LoopConfig(max_age_s=0.05), log=msgs.append)
    for _ in range(25):
        loop.step()
    assert len(sink.sent) == 25 and loop.stats.holds > 0 and loop.stats.stale_spells == 1
    held = [i for i in range(25) if i >= 8 and i < 20]
    assert all(np.array_equal(sink.sent[i], sink.sent[4]) for i in held)
    assert any("tactile data are" in m or "joints data are" in m for m in msgs)
    assert any("holding the last safe target" in m for m in msgs) and any("resuming" in m for m in msgs)
    # no data at all: nothing is sent, the sink is told to hold still
    class _Empty(SensorSource):
        def read(self):
            return SensorFrame(None, None, float("-inf"))

    sink2 = _Record()
    DeploymentLoop(policy_file, _Empty(), sink2, log=msgs.append).step()
    assert sink2.sent == [] and sink2.holds == 1 and "no joints data yet" in msgs[-1]


def test_sim_source_latency_drops_and_episode_results(policy_file):
    src = SimSource("bottle_cap", objects=("water_500ml",), seed=0,
                    config=SimSourceConfig(latency_steps=2, drop_rate=0.0, voltage_noise=0.0))
    src.env.episode_length = 12  # a short episode for the test
    frame = src.read()
    assert frame.joint_pos is None  # nothing has arrived yet with 2 steps of latency
    src.apply(None)
    src.apply(None)
    frame = src.read()
    assert frame.joint_stamp == pytest.approx(src.now() - 2 * src.dt)
    loop = DeploymentLoop(policy_file, src, SimSink(src), log=lambda m: None)
    loop.run(realtime=False, until=lambda: len(src.results) >= 1)
    assert src.results[0]["length"] == 12 and src.results[0]["object"] == "water_500ml"
    # a source that drops everything after its first frame ends in watchdog holds
    drop = SimSource("bottle_cap", objects=("water_500ml",), seed=1,
                     config=SimSourceConfig(latency_steps=0, drop_rate=0.999999, voltage_noise=0.0))
    loop = DeploymentLoop(policy_file, drop, SimSink(drop), LoopConfig(max_age_s=0.05), log=lambda m: None)
    loop.run(steps=10, realtime=False)
    assert loop.stats.holds >= 6 and loop.stats.sent <= 4


def test_rehearse_reports_success_per_object(policy_file, monkeypatch):
    from vtdexmanip.sim2real import deploy

    orig = deploy.SimSource.__init__

    def short(self, *a, **k):
        orig(self, *a, **k)
        self.env.episode_length = 10

    monkeypatch.setattr(deploy.SimSource, "__init__", short)
    out = rehearse(policy_file, episodes_per_object=1, objects=["water_500ml", "ketchup"])
    assert out["episodes"] == 2 and set(out["objects"]) == {"water_500ml", "ketchup"}
    assert out["ticks"] >= 20 and 0.0 <= out["success_rate"] <= 1.0
