"""Tests for vtdexmanip.data: released-layout reader/checker, packing, statistics."""

from __future__ import annotations

import hashlib
import json
import pickle
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

try:
    import vtdexmanip  # noqa: F401
except ImportError:  # running from a checkout without an installed package
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from PIL import Image

from vtdexmanip.data.layout import (
    CAL_C,
    check_dataset,
    force_to_voltage,
    scan_dataset,
    voltage_to_force,
    write_raw_trajectory,
)
from vtdexmanip.data.preprocess import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    PackedDataError,
    PackedDataset,
    load_index,
    prepare,
    select_frames,
    split_vids,
)

H, W, T = 64, 80, 12
CLASSES = [("pickup", 0), ("bottlecap", 1), ("reorient", 2)]
VIDS = [f"10{k}000" for k in range(6)]
ALL_ON_VID = VIDS[2]  # every frame in contact -> the on-frame rule applies
EXACT_VID = VIDS[0]  # holds a voltage exactly at 0.2 V in frame 5 (and nothing else above 0.15)
SHARD = 16


def _voltages(rng: np.random.Generator, vid: str) -> np.ndarray:
    v = rng.uniform(0.0, 0.15, size=(T, 4, 5))
    if vid == ALL_ON_VID:
        on = list(range(T))
    elif vid == EXACT_VID:
        v[5, 1, 2] = 0.2
        on = [8, 9]
    else:
        on = sorted(rng.choice(np.arange(1, T - 1), size=int(rng.integers(2, 6)), replace=False).tolist())
    for f in on:
        cells = rng.choice(20, size=int(rng.integers(1, 5)), replace=False)
        v.reshape(T, 20)[f, cells] = rng.uniform(0.3, 2.5, size=len(cells))
    return v


@pytest.fixture(scope="module")
def raw(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("raw") / "vt-dex-manip"
    rng = np.random.default_rng(1234)
    for k, vid in enumerate(VIDS):
        cls, cid = CLASSES[k % 3]
        frames = [rng.integers(0, 256, size=(H, W, 3), dtype=np.uint8) for _ in range(T)]
        write_raw_trajectory(root, vid, frames, _voltages(rng, vid), cls, cid, extra={"object": f"{cls}_obj{k // 3}"})
    return root


def _source_voltages(root: Path, vid: str) -> np.ndarray:
    with open(root / "tactile" / f"{vid}.pkl", "rb") as fh:
        return np.asarray(pickle.load(fh), dtype=np.float64).reshape(-1, 20)


def _snapshot(root: Path) -> dict:
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(root.rglob("*"))}


def _tree_digest(root: Path) -> dict:
    return {
        str(p.relative_to(root)): (hashlib.sha256(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns)
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def packed(raw, tmp_path_factory):
    before = _snapshot(raw)
    dst = tmp_path_factory.mktemp("packed")
    summary = prepare(raw, dst, seed=0, shard_size=SHARD)
    assert _snapshot(raw) == before, "prepare must not touch the source folder"
    return dst, summary


# ----------------------------------------------------------------------------------------
# layout
# ----------------------------------------------------------------------------------------
def test_calibration():
    F = np.array([0.0, 0.05, 0.5, 1.0, 7.0])
    U = force_to_voltage(F)
    assert U.shape == F.shape
    assert U[0] == pytest.approx(CAL_C)
    assert U[3] == pytest.approx(0.7216 + 0.0398)
    np.testing.assert_allclose(voltage_to_force(U), F, rtol=1e-12, atol=1e-15)
    assert voltage_to_force(0.2) == pytest.approx(0.05, abs=1e-3)  # 0.2 V is about 0.05 N
    np.testing.assert_array_equal(voltage_to_force([-1.0, 0.0, 0.03, CAL_C]), 0.0)
    assert np.isnan(voltage_to_force(np.nan))
    assert voltage_to_force(np.ones((2, 4, 5))).shape == (2, 4, 5)


def test_scan_and_check_clean(raw):
    assert check_dataset(raw) == []
    ds = scan_dataset(raw)
    assert [t.vid for t in ds] == sorted(VIDS)
    for t in ds:
        assert t.n_frames == T and t.frame_idx == list(range(T))  # numeric, not lexical, order
        assert [p.name for p in t.frame_paths][10] == f"{t.vid}_idx=10.png"
        assert t.tactile.shape == (T, 4, 5)
        np.testing.assert_array_equal(t.tactile_flat, _source_voltages(raw, t.vid))
    assert ds.classes == {0: "pickup", 1: "bottlecap", 2: "reorient"}
    assert ds[VIDS[4]].cls == "bottlecap" and ds[VIDS[4]].class_id == 1


def _break_delete_frame(root):
    p = root / "videos" / VIDS[1] / f"{VIDS[1]}_idx=3.png"
    p.unlink()
    return "count_mismatch", f"{VIDS[1]}.pkl"


def _break_corrupt_png(root):
    p = root / "videos" / VIDS[3] / f"{VIDS[3]}_idx=7.png"
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    return "corrupt_image", p.name


def _break_garbage_png(root):
    p = root / "videos" / VIDS[3] / f"{VIDS[3]}_idx=0.png"
    p.write_bytes(b"not an image at all")
    return "corrupt_image", p.name


def _break_shape(root):
    p = root / "tactile" / f"{VIDS[4]}.pkl"
    v = [np.zeros((4, 5)) for _ in range(T)]
    v[6] = np.zeros((5, 4))
    p.write_bytes(pickle.dumps(v))
    return "bad_tactile_shape", p.name


def _break_nan(root):
    p = root / "tactile" / f"{VIDS[5]}.pkl"
    v = _source_voltages(root, VIDS[5]).reshape(T, 4, 5)
    v[2, 0, 0] = np.nan
    p.write_bytes(pickle.dumps(list(v)))
    return "nan_voltage", p.name


def _break_info(root):
    (root / "info" / f"{VIDS[0]}.json").unlink()
    return "missing_info", VIDS[0]


def _break_missing_tactile(root):
    (root / "tactile" / f"{VIDS[2]}.pkl").unlink()
    return "missing_tactile", f"{VIDS[2]}.pkl"


BREAKERS = [
    _break_delete_frame,
    _break_corrupt_png,
    _break_garbage_png,
    _break_shape,
    _break_nan,
    _break_info,
    _break_missing_tactile,
]


@pytest.mark.parametrize("breaker", BREAKERS, ids=[b.__name__[7:] for b in BREAKERS])
def test_check_reports_problem_with_file(raw, tmp_path, breaker):
    root = tmp_path / "copy"
    shutil.copytree(raw, root)
    kind, name = breaker(root)
    problems = check_dataset(root)
    hits = [p for p in problems if p.kind == kind]
    assert hits, problems
    assert any(name in p.path for p in hits), hits
    assert all(p.severity == "error" for p in hits)
    # the strict scan refuses, the lenient one drops exactly the broken trajectory
    # (a half-written PNG is only noticed when decoding)
    if kind != "corrupt_image":
        with pytest.raises(Exception, match="problem"):
            scan_dataset(root)
        assert len(scan_dataset(root, strict=False)) == len(VIDS) - 1
    assert len(scan_dataset(root, strict=False, decode_images=True)) == len(VIDS) - 1


def test_check_reports_every_problem_at_once(raw, tmp_path):
    root = tmp_path / "copy"
    shutil.copytree(raw, root)
    expected = [b(root) for b in BREAKERS if b is not _break_garbage_png]
    found = {p.kind for p in check_dataset(root)}
    assert {k for k, _ in expected} <= found


# ----------------------------------------------------------------------------------------
# prepare / PackedDataset
# ----------------------------------------------------------------------------------------
def _expected_selection(v: np.ndarray, thr: float) -> list[int]:
    n = len(v)
    k = int(0.1 * n)
    on = [i for i in range(n) if (v[i] >= thr).any()]
    mid = list(range(k, n - k))
    return on if len(on) > len(mid) else mid


def test_select_frames_rule():
    v = np.zeros((12, 20))
    assert select_frames(v, 0.2).tolist() == list(range(1, 11))  # int(1.2) = 1 dropped each end
    v[:, 3] = 1.0
    assert select_frames(v, 0.2).tolist() == list(range(12))  # 12 on-frames > 10 trimmed
    v = np.zeros((25, 20))
    assert select_frames(v, 0.2).tolist() == list(range(2, 23))


def test_prepare_split_crop_trim(raw, packed):
    dst, summary = packed
    s = summary["splits"]
    assert s["train"]["n_trajectories"] == 5 and s["val"]["n_trajectories"] == 1  # int(6 / 5) = 1
    splits = json.loads((dst / "splits.json").read_text())["splits"]
    assert sorted(splits["train"] + splits["val"]) == sorted(VIDS)
    assert not set(splits["train"]) & set(splits["val"])

    for split in ("train", "val"):
        ds = PackedDataset(dst, split, return_meta=True)
        idx = load_index(dst, split)
        assert [t["vid"] for t in idx["trajectories"]] == splits[split]
        assert len(ds) == s[split]["n_samples"] == idx["n_samples"]
        assert ds.image_array(0).shape == (240, 240, 3)
        img, tac, meta = ds[0]
        assert img.shape == (3, 240, 240) and str(img.dtype) == "torch.uint8"
        assert tac.shape == (20,) and str(tac.dtype) == "torch.float32"
        for t_id, t in enumerate(idx["trajectories"]):
            v = _source_voltages(raw, t["vid"])
            want = _expected_selection(v, 0.2)
            got = ds.frame[ds.traj == t_id].tolist()
            assert got == want, t["vid"]
            assert t["n_selected"] == len(want)
            if t["vid"] == ALL_ON_VID:
                assert got == list(range(T))
            else:
                assert got == list(range(1, T - 1))


def test_binarization_at_threshold(raw, packed):
    dst, _ = packed
    seen_exact = False
    for split in ("train", "val"):
        ds = PackedDataset(dst, split)
        for i in range(len(ds)):
            vid = ds.trajectories[ds.traj[i]]["vid"]
            v = _source_voltages(raw, vid)[ds.frame[i]]
            np.testing.assert_array_equal(ds.tactile[i], (v > 0.2).astype(np.float32))
            np.testing.assert_array_equal(ds.voltage[i], v.astype(np.float32))
            if vid == EXACT_VID and ds.frame[i] == 5:
                seen_exact = True
                assert ds.voltage[i][7] == np.float32(0.2) and ds.tactile[i][7] == 0.0
    assert seen_exact
    # exactly 0.2 V counts as an "on" frame (>=) but binarises to 0 (>): the original's rules
    stats_on = (_source_voltages(raw, EXACT_VID) >= 0.2).any(axis=1)
    assert stats_on[5]


def test_force_threshold_path(raw, tmp_path):
    F = 0.5
    U = float(force_to_voltage(F))
    assert 0.54 < U < 0.56
    dst = tmp_path / "force"
    summary = prepare(raw, dst, force_threshold=F, shard_size=64)
    assert summary["threshold"] == pytest.approx(U)
    assert load_index(dst, "train")["config"]["threshold"] == pytest.approx(U)
    n_ones = 0
    for split in ("train", "val"):
        ds = PackedDataset(dst, split)
        for t_id, t in enumerate(ds.trajectories):
            v = _source_voltages(raw, t["vid"])
            assert ds.frame[ds.traj == t_id].tolist() == _expected_selection(v, U)
            np.testing.assert_array_equal(ds.tactile[ds.traj == t_id], (v[ds.frame[ds.traj == t_id]] > U))
        n_ones += int(ds.tactile.sum())
    assert n_ones > 0
    # a voltage between 0.2 V and U is contact at the default threshold but not here
    v_all = np.concatenate([_source_voltages(raw, vid) for vid in VIDS])
    assert ((v_all > 0.2) & (v_all <= U)).any()


def _reference_crop(path: Path) -> np.ndarray:
    with Image.open(path) as im:
        im = im.convert("RGB")
        w, h = im.size
        nw = round(w * 240 / h)
        im = im.resize((nw, 240), Image.BILINEAR)
        left = round((nw - 240) / 2)
        return np.asarray(im.crop((left, 0, left + 240, 240)))


def test_packed_round_trip(raw, packed):
    import torch

    dst, _ = packed
    for split in ("train", "val"):
        ds = PackedDataset(dst, split, return_meta=True)
        for i in range(len(ds)):
            img, tac, meta = ds[i]
            src = raw / "videos" / meta["vid"] / f"{meta['vid']}_idx={meta['frame']}.png"
            ref = _reference_crop(src)
            assert np.array_equal(img.permute(1, 2, 0).numpy(), ref), (split, i)
            v = _source_voltages(raw, meta["vid"])[meta["frame"]]
            assert torch.equal(tac, torch.from_numpy((v > 0.2).astype(np.float32)))
            assert meta["class_id"] == dict((c, k) for c, k in CLASSES)[ds.trajectories[meta["traj"]]["class"]]
    # normalised variant
    dsn = PackedDataset(dst, "train", normalize=True)
    x, _ = dsn[3]
    raw_img = torch.from_numpy(dsn.image_array(3)).permute(2, 0, 1).float() / 255
    mean = torch.tensor(IMAGENET_MEAN).view(3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(3, 1, 1)
    assert x.dtype == torch.float32
    torch.testing.assert_close(x, (raw_img - mean) / std)
    # resized variant (what the original loader fed the model)
    y, _ = PackedDataset(dst, "train", normalize=True, resize=224)[0]
    assert y.shape == (3, 224, 224)
    # works in a DataLoader with worker processes (the maps are not pickled)
    loader = torch.utils.data.DataLoader(PackedDataset(dst, "val"), batch_size=4, num_workers=0)
    batch = next(iter(loader))
    assert batch[0].shape[1:] == (3, 240, 240)
    ds = PackedDataset(dst, "train")
    _ = ds[0]
    clone = pickle.loads(pickle.dumps(ds))
    assert torch.equal(clone[0][0], ds[0][0])


def test_prepare_is_idempotent(packed, raw):
    dst, first = packed
    before = _tree_digest(dst)
    again = prepare(raw, dst, seed=0, shard_size=SHARD)
    for split in ("train", "val"):
        assert again["splits"][split]["written"] == 0
        assert again["splits"][split]["skipped"] == first["splits"][split]["n_shards"]
    assert _tree_digest(dst) == before


def test_resume_after_interruption(raw, packed, tmp_path):
    dst0, _ = packed
    dst = tmp_path / "resume"
    shutil.copytree(dst0, dst)
    reference = {k: v[0] for k, v in _tree_digest(dst).items()}
    # simulate a crash: index not yet written, one shard never renamed into place, a temp folder left
    (dst / "train" / "index.json").unlink()
    shutil.rmtree(dst / "train" / "shard_00001")
    (dst / "train" / ".shard_00001.tmp-1-deadbeef").mkdir()
    (dst / "train" / ".shard_00001.tmp-1-deadbeef" / "images.npy").write_bytes(b"half")
    with pytest.raises(PackedDataError, match="index.json"):
        PackedDataset(dst, "train")
    out = prepare(raw, dst, seed=0, shard_size=SHARD)
    assert out["splits"]["train"]["written"] == 1
    assert out["splits"]["val"]["written"] == 0
    assert {k: v[0] for k, v in _tree_digest(dst).items()} == reference
    # other settings rebuild everything, and leave no stale shards behind
    out = prepare(raw, dst, seed=0, shard_size=1000)
    assert out["splits"]["train"]["n_shards"] == 1 and out["splits"]["train"]["written"] == 1
    assert sorted(p.name for p in (dst / "train").iterdir()) == ["index.json", "shard_00000"]


def test_truncated_shard_and_missing_index_errors(raw, packed, tmp_path):
    dst0, _ = packed
    dst = tmp_path / "broken"
    shutil.copytree(dst0, dst)
    with pytest.raises(PackedDataError, match=r"index\.json.*prepare"):
        PackedDataset(dst, "nosuchsplit")
    img = dst / "train" / "shard_00002" / "images.npy"
    with open(img, "r+b") as fh:
        fh.truncate(img.stat().st_size - 1000)
    with pytest.raises(PackedDataError) as err:
        PackedDataset(dst, "train")
    msg = str(err.value)
    assert "shard_00002" in msg and "truncated" in msg and "prepare" in msg
    # an unverified dataset still fails with a clear error when the bad shard is read
    ds = PackedDataset(dst, "train", verify=False)
    start = ds.index["shards"][2]["start"]
    with pytest.raises(PackedDataError, match="shard_00002"):
        ds[start]
    # a garbled header is reported too
    tac = dst / "train" / "shard_00000" / "tactile.npy"
    tac.write_bytes(b"garbage" * 10)
    with pytest.raises(PackedDataError, match="shard_00000"):
        PackedDataset(dst, "train")
    # the fix named in the message works
    out = prepare(raw, dst, seed=0, shard_size=SHARD)
    assert out["splits"]["train"]["written"] == 2
    assert len(PackedDataset(dst, "train")) == out["splits"]["train"]["n_samples"]


def test_split_is_seeded_by_trajectory():
    vids = [str(100 + i) for i in range(23)]
    a = split_vids(vids, seed=0)
    assert a == split_vids(list(reversed(vids)), seed=0)  # listing order does not matter
    assert len(a["val"]) == int(23 / 5) and len(a["train"]) == 23 - int(23 / 5)
    assert sorted(a["train"] + a["val"]) == sorted(vids)
    assert any(split_vids(vids, seed=s)["val"] != a["val"] for s in range(1, 5))


def test_prepare_with_workers_matches_and_reports_bad_frame(raw, packed, tmp_path):
    dst0, _ = packed
    dst = tmp_path / "workers"
    prepare(raw, dst, seed=0, shard_size=SHARD, workers=2)
    for split in ("train", "val"):
        a, b = PackedDataset(dst0, split), PackedDataset(dst, split)
        assert len(a) == len(b)
        assert all(np.array_equal(a.image_array(i), b.image_array(i)) for i in range(len(a)))
    # a frame that only fails when decoded stops prepare with its name, leaving no partial output
    src = tmp_path / "bad_src"
    shutil.copytree(raw, src)
    bad = src / "videos" / VIDS[1] / f"{VIDS[1]}_idx=6.png"
    bad.write_bytes(bad.read_bytes()[:200])
    out = tmp_path / "bad_out"
    with pytest.raises(PackedDataError, match=bad.name):
        prepare(src, out, seed=0, shard_size=SHARD)
    leftovers = [p.name for p in out.rglob("*") if p.name.startswith(".") or p.name == "index.json"]
    split_of_bad = "val" if VIDS[1] in split_vids(VIDS, 0)["val"] else "train"
    assert not [n for n in leftovers if n.startswith(".")]
    assert not (out / split_of_bad / "index.json").exists()


def test_writer_variants(tmp_path):
    rng = np.random.default_rng(0)
    root = tmp_path / "jpg"
    frames = [rng.integers(0, 256, size=(50, 70, 3), dtype=np.uint8) for _ in range(3)]
    write_raw_trajectory(root, "7", frames, rng.uniform(0, 1, (3, 4, 5)), "peg", 4, ext="jpg", tactile_as_list=False)
    write_raw_trajectory(root, "8", frames, rng.uniform(0, 1, (3, 20)), "peg", 4, ext="jpg")
    assert check_dataset(root) == []
    ds = scan_dataset(root)
    assert [t.vid for t in ds] == ["7", "8"] and ds["7"].frame_paths[0].suffix == ".jpg"
    with pytest.raises(ValueError):
        write_raw_trajectory(root, "9", frames, rng.uniform(0, 1, (2, 4, 5)), "peg", 4)
    # rewriting a trajectory replaces it
    write_raw_trajectory(root, "8", frames[:2], rng.uniform(0, 1, (2, 4, 5)), "peg", 4, ext="jpg")
    assert check_dataset(root) == [] and scan_dataset(root)["8"].n_frames == 2
    # pickles holding anything but numbers/arrays are refused unless trusted
    import fractions

    (root / "tactile" / "7.pkl").write_bytes(pickle.dumps([fractions.Fraction(1, 2)] * 3))
    (p,) = check_dataset(root)
    assert p.kind == "unreadable_tactile" and p.path.endswith("7.pkl") and "trust_pickles" in p.message
    (q,) = check_dataset(root, trust_pickles=True)
    assert q.kind == "bad_tactile_shape"


def test_prepare_rejects_dst_inside_src(raw):
    with pytest.raises(ValueError, match="inside"):
        prepare(raw, raw / "packed")
    assert not (raw / "packed").exists()


# ----------------------------------------------------------------------------------------
# analysis
# ----------------------------------------------------------------------------------------
def _png_ok(path) -> bool:
    p = Path(path)
    if not p.is_file() or p.stat().st_size < 1000:
        return False
    with Image.open(p) as im:
        im.verify()
        return im.format == "PNG"


def test_dataset_stats(raw, tmp_path):
    from vtdexmanip.data.analysis import dataset_stats

    res = dataset_stats(raw, tmp_path / "figs")
    assert res["classes"] == ["pickup", "bottlecap", "reorient"]
    assert res["trajectories_per_class"] == {"pickup": 2, "bottlecap": 2, "reorient": 2}
    assert res["objects_per_class"] == {"pickup": 2, "bottlecap": 2, "reorient": 2}
    assert res["frames_per_trajectory"] == {vid: T for vid in VIDS}
    want_on = {c: 0 for c, _ in CLASSES}
    for k, vid in enumerate(VIDS):
        want_on[CLASSES[k % 3][0]] += int((_source_voltages(raw, vid) >= 0.2).any(axis=1).sum())
    assert res["frames_on_per_class"] == want_on
    assert {c: res["frames_on_per_class"][c] + res["frames_off_per_class"][c] for c in want_on} == {
        c: 2 * T for c in want_on
    }
    assert len(res["figures"]) == 3
    assert all(_png_ok(p) for p in res["figures"].values())


def test_tsne_figure(raw, tmp_path):
    pytest.importorskip("sklearn")
    from vtdexmanip.data.analysis import contact_frequency, tsne_figure

    # looping / cutting to 500 frames
    v = np.zeros((10, 20))
    v[2, 0] = v[4, 0] = v[4, 1] = 1.0  # contact segment = frames 2..4 (3 frames)
    f = contact_frequency(v, 0.2, 500)
    seg0 = np.resize(np.array([1.0, 0.0, 1.0]), 500)  # looped pattern of sensor 0
    assert f[0] == pytest.approx(seg0.mean()) and f[1] == pytest.approx(np.resize([0.0, 0.0, 1.0], 500).mean())
    assert contact_frequency(np.zeros((5, 20))) is None
    long = np.zeros((800, 20))
    long[0, 0] = long[-1, 0] = 1.0
    long[600:, 5] = 1.0  # beyond the 500-frame cut
    f = contact_frequency(long, 0.2, 500)
    assert f[0] == pytest.approx(1 / 500) and f[5] == 0.0

    out = tmp_path / "tsne.png"
    res = tsne_figure(raw, out, seed=0)
    assert _png_ok(out)
    assert res["embedding"].shape == (len(VIDS), 2) and np.isfinite(res["embedding"]).all()
    assert res["features"].shape == (len(VIDS), 20)
    assert 0 < res["perplexity"] < len(VIDS)
    for vid, feat in zip(res["vids"], res["features"]):
        np.testing.assert_allclose(feat, contact_frequency(_source_voltages(raw, vid), 0.2, 500))
    res2 = tsne_figure(raw, tmp_path / "tsne2.png", seed=0)
    np.testing.assert_allclose(res2["embedding"], res["embedding"])
