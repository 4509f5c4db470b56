"""Pretraining pipeline: synthetic data -> check -> prepare -> pretrain (resume, DDP, schedule, CLI)."""

from __future__ import annotations

import json
import math
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from vtdexmanip.data.synth import _preload_triton

# Triton must be loaded before Mesa's EGL renderer or the first torch optimiser segfaults (see
# synth._preload_triton); importing it at collection time covers tests that render before this file.
_preload_triton()

from vtdexmanip.cli import main as vtdex
from vtdexmanip.data.layout import check_dataset, scan_dataset
from vtdexmanip.data.preprocess import PackedDataset
from vtdexmanip.data.synth import synthesize  # noqa: E402
from vtdexmanip.models.vt_mae import VTMAE, config_from_original_json, load_mae
from vtdexmanip.pretrain.train import (
    TINY_OVERRIDES,
    lr_at,
    pretrain,
    scaled_lr,
    spawn_local,
)

TINY = dict(TINY_OVERRIDES, tactile_embed_dim=64)
RUN = dict(epochs=2, batch_size=4, img_size=32, model_overrides=TINY, seed=3, recon_images=2, log=None)


def _load(path):
    return torch.load(path, map_location="cpu", weights_only=True)


@pytest.fixture(scope="module")
def raw(tmp_path_factory):
    root = tmp_path_factory.mktemp("raw")
    res = synthesize(root, 2, tasks=["bottle_cap"], frames_per_episode=12, size=64, seed=0, render_every=3)
    return root, res


@pytest.fixture(scope="module")
def packed(raw, tmp_path_factory):
    dst = tmp_path_factory.mktemp("packed")
    assert vtdex(["data", "prepare", str(raw[0]), str(dst), "--size", "64", "--val-fraction", "0.5", "--quiet"]) == 0
    return dst


@pytest.fixture(scope="module")
def run_a(packed, tmp_path_factory):
    """The uninterrupted reference run: tiny VT, 2 epochs."""
    out = tmp_path_factory.mktemp("run_a")
    return pretrain("vt", packed, out, **RUN)


def test_synth_writes_the_released_layout(raw):
    root, res = raw
    assert check_dataset(root) == []
    ds = scan_dataset(root)
    assert len(ds) == 2 and res["frames"] == ds.n_frames == 24
    for t in ds:
        assert t.cls == "bottle_cap" and t.class_id == 0
        assert t.record["object"] in {"water_500ml", "soda_330ml"}
        assert t.frame_paths[0].suffix == ".png"
        assert np.all(t.tactile >= 0.0) and np.all(np.isfinite(t.tactile))
    volts = np.concatenate([t.tactile_flat for t in ds])
    assert (volts >= 0.2).any(axis=1).mean() > 0.2  # the scripted grasp touches the bottle
    assert res["contact_fraction"] == pytest.approx((volts >= 0.2).any(axis=1).mean())
    # pads without contact read the calibration offset plus noise
    assert np.median(volts) == pytest.approx(0.0398, abs=0.02)


def test_cli_check_exit_codes(raw, tmp_path, capsys):
    root = raw[0]
    assert vtdex(["data", "check", str(root)]) == 0
    assert "OK" in capsys.readouterr().out
    broken = tmp_path / "broken"
    shutil.copytree(root, broken)
    vid = sorted(p.name for p in (broken / "videos").iterdir())[0]
    frame = sorted((broken / "videos" / vid).iterdir())[0]
    frame.write_bytes(b"not a png")
    pkl = broken / "tactile" / f"{sorted(p.name for p in (broken / 'videos').iterdir())[1]}.pkl"
    pkl.write_bytes(pickle.dumps([np.zeros((4, 5))] * 3))
    assert vtdex(["data", "check", str(broken)]) == 1
    out = capsys.readouterr().out
    assert frame.name in out and "corrupt_image" in out
    assert pkl.name in out and "count_mismatch" in out
    assert vtdex(["data", "check", str(tmp_path / "nowhere")]) == 1


def test_pretrain_writes_checkpoints_figures_and_metrics(run_a, packed):
    out = Path(run_a.out_dir)
    ds = PackedDataset(packed, "train")
    spe = len(ds) // RUN["batch_size"]
    assert spe >= 2 and run_a.step == 2 * spe and run_a.epoch == 2
    for name in ("epoch=1.pt", "epoch=2.pt", "latest.pt"):
        assert (out / "checkpoints" / name).is_file()
    for e in (0, 1, 2):
        assert (out / f"recon_epoch={e}.png").stat().st_size > 1000
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in rows] == [0, 1, 2]
    assert rows[0]["train_loss"] is None and rows[0]["step"] == 0
    for r in rows:
        assert math.isfinite(r["val_loss"]) and r["val_samples"] == len(PackedDataset(packed, "val"))
    for r in rows[1:]:
        assert math.isfinite(r["train_loss"])
        assert r["train_loss"] == pytest.approx(r["train_img_loss"] + 10 * r["train_tac_loss"], rel=1e-5)
    assert run_a.val_loss_start == rows[0]["val_loss"] and run_a.val_loss_end == rows[-1]["val_loss"]

    # the model files load with the RL-side loader, and the JSON has the original's sections
    model = load_mae(out / "encoder.pt")
    assert isinstance(model, VTMAE) and model.config.img_size == 32 and model.config.encoder_dim == 64
    latest = _load(out / "checkpoints" / "latest.pt")
    for k, v in model.state_dict().items():
        assert torch.equal(v, latest["model_state_dict"][k])
    assert isinstance(load_mae(out / "checkpoints" / "epoch=1.pt"), VTMAE)
    cfg_json = json.loads((out / "model_config.json").read_text())
    cfg = config_from_original_json(cfg_json)
    assert (cfg.kind, cfg.encoder_depth, cfg.encoder_dim, cfg.tactile_embed_dim) == ("vt", 2, 64, 64)
    assert cfg_json["train_cfg"]["effective_bsz"] == 4
    for key in ("optimizer_state_dict", "scheduler", "trainer", "rng", "train_config"):
        assert key in latest
    assert latest["trainer"]["step"] == run_a.step and latest["scheduler"]["steps_per_epoch"] == spe


def test_optimizer_settings_and_lr_follow_the_schedule(run_a, packed):
    latest = _load(Path(run_a.out_dir) / "checkpoints" / "latest.pt")
    groups = latest["optimizer_state_dict"]["param_groups"]
    assert [g["weight_decay"] for g in groups] == [0.05, 0.0]
    assert all(tuple(g["betas"]) == (0.9, 0.95) for g in groups)
    spe = latest["trainer"]["steps_per_epoch"]
    peak = scaled_lr(1.5e-4, 4)
    # the lr of the last step was set from the fractional epoch (step - 1) / spe
    expect = lr_at((run_a.step - 1) / spe, peak, 2 / 20, 2)
    assert groups[0]["lr"] == pytest.approx(expect, rel=1e-9)


def test_lr_schedule_is_linear_warmup_then_cosine():
    assert scaled_lr(1.5e-4, 64) == pytest.approx(3.75e-5)
    peak, warm, total = 1e-3, 2.0, 10.0
    assert lr_at(0.0, peak, warm, total) == 0.0
    assert lr_at(0.5, peak, warm, total) == pytest.approx(2.5e-4)
    assert lr_at(1.0, peak, warm, total) == pytest.approx(5e-4)
    assert lr_at(2.0, peak, warm, total) == pytest.approx(peak)
    assert lr_at(6.0, peak, warm, total) == pytest.approx(peak / 2)
    assert lr_at(4.0, peak, warm, total) == pytest.approx(peak * 0.5 * (1 + math.cos(math.pi / 4)))
    assert lr_at(10.0, peak, warm, total) == pytest.approx(0.0, abs=1e-15)
    assert lr_at(12.0, peak, warm, total, min_lr=1e-5) == pytest.approx(1e-5)
    xs = np.linspace(2.0, 10.0, 50)
    assert np.all(np.diff([lr_at(x, peak, warm, total) for x in xs]) < 0)
    assert lr_at(3.0, peak, 0.0, 10.0) == pytest.approx(peak * 0.5 * (1 + math.cos(math.pi * 0.3)))


def test_resume_continues_exactly(run_a, packed, tmp_path):
    spe = _load(Path(run_a.out_dir) / "checkpoints" / "epoch=1.pt")["trainer"]["steps_per_epoch"]
    stop = spe + 1  # inside epoch 2
    out = tmp_path / "run_b"
    first = pretrain("vt", packed, out, max_steps=stop, **RUN)
    assert first.stopped_early and first.step == stop and first.epoch == 1
    mid = _load(out / "checkpoints" / "latest.pt")
    assert (mid["trainer"]["step"], mid["trainer"]["epoch"], mid["trainer"]["batch_in_epoch"]) == (stop, 1, 1)
    assert all(int(s["step"]) == stop for s in mid["optimizer_state_dict"]["state"].values())

    with pytest.raises(ValueError, match="already holds a pretraining run"):
        pretrain("vt", packed, out, **RUN)
    with pytest.raises(ValueError, match="different settings"):
        pretrain("vt", packed, None, 2, batch_size=8, resume_dir=out, log=None)
    second = pretrain(None, None, None, 2, resume_dir=out, log=None)
    assert second.step == run_a.step and second.epoch == 2 and not second.stopped_early

    ref = _load(Path(run_a.out_dir) / "checkpoints" / "latest.pt")
    got = _load(out / "checkpoints" / "latest.pt")
    assert got["trainer"]["step"] == ref["trainer"]["step"]
    for k, v in ref["model_state_dict"].items():
        assert torch.equal(v, got["model_state_dict"][k]), k
    ref_opt, got_opt = ref["optimizer_state_dict"], got["optimizer_state_dict"]
    assert ref_opt["param_groups"] == got_opt["param_groups"]
    for pid, st in ref_opt["state"].items():
        for name, t in st.items():
            assert torch.equal(t, got_opt["state"][pid][name]), (pid, name)
    rows_a = [json.loads(x) for x in (Path(run_a.out_dir) / "metrics.jsonl").read_text().splitlines()]
    rows_b = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in rows_b] == [0, 1, 2]
    for ra, rb in zip(rows_a, rows_b):
        assert ra["val_loss"] == rb["val_loss"] and ra["train_loss"] == rb["train_loss"]


def test_ddp_two_processes_match_one_process(packed, tmp_path):
    """Two gloo ranks with micro-batch 2 == one process with two micro-batches of 2 (same global
    batches, same per-micro-batch masks, averaged gradients)."""
    common = dict(epochs=1, batch_size=4, img_size=32, model_overrides=TINY, seed=5, warmup_epochs=0.0,
                  base_lr=0.05, steps_per_epoch=2, recon_images=1, log=None)
    single = pretrain("vt", packed, tmp_path / "single", micro_batch_size=2, **common)
    assert single.step == 2
    spawn_local(2, pretrain, args=("vt", str(packed), str(tmp_path / "ddp")), kwargs=common)
    init = pretrain("vt", packed, tmp_path / "init", max_steps=1, **{**common, "base_lr": 0.0})
    a = _load(tmp_path / "single" / "checkpoints" / "latest.pt")
    b = _load(tmp_path / "ddp" / "checkpoints" / "latest.pt")
    c = _load(Path(init.out_dir) / "checkpoints" / "latest.pt")["model_state_dict"]
    assert b["trainer"]["world_size"] == 2 and b["trainer"]["step"] == 2

    # Adam's moments are proportional to the gradients: they catch any data, mask or averaging error
    for pid, st in a["optimizer_state_dict"]["state"].items():
        other = b["optimizer_state_dict"]["state"][pid]
        torch.testing.assert_close(st["exp_avg"], other["exp_avg"], rtol=1e-4, atol=1e-7)
        torch.testing.assert_close(st["exp_avg_sq"], other["exp_avg_sq"], rtol=1e-4, atol=1e-10)
    # parameters: equal, except where Adam normalised float noise of a (near-)zero gradient to a
    # full step -- e.g. the attention key biases, whose gradient is exactly zero in exact arithmetic
    pa, pb = a["model_state_dict"], b["model_state_dict"]
    moved = max(float((pa[k] - c[k]).abs().max()) for k in pa)
    assert moved > 1e-3  # the two steps changed the weights
    n_all = sum(v.numel() for v in pa.values())
    n_diff = sum(int(((pa[k] - pb[k]).abs() > 1e-6).sum()) for k in pa)
    assert n_diff < 0.01 * n_all, (n_diff, n_all)
    ma = [json.loads(x) for x in (tmp_path / "single" / "metrics.jsonl").read_text().splitlines()]
    mb = [json.loads(x) for x in (tmp_path / "ddp" / "metrics.jsonl").read_text().splitlines()]
    assert ma[-1]["train_loss"] == pytest.approx(mb[-1]["train_loss"], rel=1e-5)


def test_v_and_t_models_and_the_pretrain_cli(packed, tmp_path, capsys):
    v = pretrain("v", packed, tmp_path / "v", epochs=1, batch_size=4, img_size=32, model_overrides=TINY_OVERRIDES,
                 steps_per_epoch=1, recon_images=1, log=None)
    assert math.isfinite(v.val_loss_end) and v.step == 1
    assert load_mae(tmp_path / "v" / "encoder.pt").kind == "v"
    code = vtdex(["pretrain", "--model", "t", "--data", str(packed), "--epochs", "1", "--batch-size", "4", "--tiny",
                  "--out", str(tmp_path / "t"), "--log-every", "0"])
    assert code == 0
    assert "val loss" in capsys.readouterr().out
    t = load_mae(tmp_path / "t" / "encoder.pt")
    assert t.kind == "t" and t.config.encoder_dim == 64
    assert (tmp_path / "t" / "recon_epoch=1.png").is_file()
    # errors map to exit code 2
    assert vtdex(["pretrain", "--model", "vt", "--data", str(tmp_path / "missing"), "--tiny"]) != 0
    assert vtdex(["pretrain", "--model", "vt", "--data", str(packed), "--batch-size", "64", "--tiny",
                  "--img-size", "32", "--out", str(tmp_path / "big")]) == 2
