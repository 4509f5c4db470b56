"""`vtdex data prepare`: an undecodable frame stops it naming `vtdex data check`; --skip-broken leaves it out."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from vtdexmanip.cli import main
from vtdexmanip.data.layout import write_raw_trajectory
from vtdexmanip.data.preprocess import PackedDataError, PackedDataset, prepare

VIDS = ["201000", "202000", "203000", "204000", "205000"]
T = 10


@pytest.fixture
def src(tmp_path) -> Path:
    root = tmp_path / "raw"
    rng = np.random.default_rng(0)
    for k, vid in enumerate(VIDS):
        frames = [rng.integers(0, 256, size=(48, 64, 3), dtype=np.uint8) for _ in range(T)]
        volts = rng.uniform(0.0, 0.1, size=(T, 4, 5))
        volts[4, 0, 0] = 1.0
        write_raw_trajectory(root, vid, frames, volts, "pickup", 0)
    # a frame in the middle (a sample) that only fails when decoded
    bad = root / "videos" / VIDS[1] / f"{VIDS[1]}_idx=5.png"
    bad.write_bytes(bad.read_bytes()[:120])
    # the first frame is trimmed away (never a sample): it does not make its trajectory broken
    unused = root / "videos" / VIDS[3] / f"{VIDS[3]}_idx=0.png"
    unused.write_bytes(unused.read_bytes()[:120])
    return root


def test_undecodable_frame_error_names_the_check_command(src, tmp_path, capsys):
    with pytest.raises(PackedDataError, match=rf"{VIDS[1]}_idx=5\.png.*run `vtdex data check {src}`") as err:
        prepare(src, tmp_path / "out", shard_size=8)
    assert "check_dataset" not in str(err.value)
    assert main(["data", "prepare", str(src), str(tmp_path / "out2"), "--quiet"]) == 2
    stderr = capsys.readouterr().err
    assert f"`vtdex data check {src}`" in stderr and "--skip-broken" in stderr


@pytest.mark.parametrize("workers", [0, 2])
def test_skip_broken_leaves_out_trajectories_with_undecodable_frames(src, tmp_path, capsys, workers):
    dst = tmp_path / "out"
    args = ["data", "prepare", str(src), str(dst), "--skip-broken", "--shard-size", "8", "--json", "--quiet"]
    assert main(args + ["--workers", str(workers)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert [b["vid"] for b in summary["broken"]] == [VIDS[1]]
    assert summary["broken"][0]["path"].endswith(f"{VIDS[1]}_idx=5.png")
    assert "cannot decode image" in summary["broken"][0]["reason"]
    vids = {t["vid"] for split in ("train", "val") for t in PackedDataset(dst, split).index["trajectories"]}
    assert vids == set(VIDS) - {VIDS[1]}
    n = sum(s["n_samples"] for s in summary["splits"].values())
    assert n == sum(len(PackedDataset(dst, split)) for split in ("train", "val")) > 0
