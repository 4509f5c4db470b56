"""Turn the released dataset layout into a packed, memory-mappable training format.

:func:`prepare` follows the preprocessing of the original pretraining code
(facts 6.1): a seeded split by trajectory, frames scaled to height ``size``
and centre-cropped to ``size x size``, tactile voltages binarised at a
threshold, and the first/last ``int(trim * n)`` frames of each trajectory
dropped unless the trajectory has more "on" frames than the trimmed length, in
which case exactly its on-frames are used.

Instead of one JPEG and two pickles per frame, samples are written as
uncompressed ``.npy`` shards::

    <dst>/<split>/shard_00000/images.npy    uint8   (N, size, size, 3)   HWC, RGB
                              tactile.npy   float32 (N, 20)   binary 0/1
                              voltage.npy   float32 (N, 20)   raw volts
                              traj.npy      int32   (N,)      row in index.json "trajectories"
                              frame.npy     int32   (N,)      frame idx from the file name
                              class_id.npy  int32   (N,)
                              shard.json    fingerprint, count and exact file sizes
    <dst>/<split>/index.json                shard list, counts, trajectories, config
    <dst>/splits.json                       vids per split and the config (written last)

Crash safety: a shard is assembled in a hidden temporary folder and renamed
into place only when complete; ``index.json`` is written (atomically) after
all of its shards, and removed first whenever a run is going to change
shards, so a reader never sees an index that points at half-written data.
Re-running with the same sources and settings skips every finished shard and
leaves the output byte-identical.

Kept from the original: binarisation is strict (``v > threshold``) while a
frame counts as "on" when any channel is ``>= threshold``; val gets
``int(N * val_fraction)`` trajectories.

Deviations from the original: no JPEG re-encoding (lossless uint8 frames); the
default seed is 0 and the shuffle runs over the sorted vids, so which
trajectories land in val differs from the original's seed-42 split; a portrait
frame (H > W) is scaled on its short side so that a square crop exists.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import shutil
import uuid
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from ..atomic import atomic_write_text
from ..constants import IMAGENET_MEAN, IMAGENET_STD
from .layout import N_SENSORS, Trajectory, _check_image, _crop_job, force_to_voltage, scaled_center_crop, scan_dataset
from .packed import (_ARRAYS, FORMAT_NAME, FORMAT_VERSION, PackedDataError, PackedDataset, _npy_header, _verify_shard,
                     load_index)

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "PackedDataError",
    "binarize",
    "on_frames",
    "select_frames",
    "split_vids",
    "load_frame",
    "effective_threshold",
    "prepare",
    "load_index",
    "PackedDataset",
]

# --------------------------------------------------------------------------------------
# Tactile rules
# --------------------------------------------------------------------------------------
def effective_threshold(voltage_threshold: float = 0.2, force_threshold: float | None = None) -> float:
    """The voltage threshold in use: ``force_threshold`` (newtons) converted through the
    glove calibration when given, else ``voltage_threshold``."""
    if force_threshold is not None:
        return float(force_to_voltage(float(force_threshold)))
    return float(voltage_threshold)


def binarize(voltages: Any, threshold: float) -> np.ndarray:
    """1.0 where a voltage is strictly above ``threshold``, else 0.0 (float32).

    Strict ``>`` like the original ``binary_0_2`` variant.
    """
    return (np.asarray(voltages, dtype=np.float64) > threshold).astype(np.float32)


def on_frames(voltages: Any, threshold: float) -> np.ndarray:
    """Boolean per frame: any channel ``>= threshold`` (the original trigger rule).

    ``voltages`` is (T, 20) or (T, 4, 5).
    """
    v = np.asarray(voltages, dtype=np.float64)
    return (v.reshape(len(v), -1) >= threshold).any(axis=1)


def select_frames(voltages: Any, threshold: float, trim: float = 0.1) -> np.ndarray:
    """Positions (into the sorted frame list) of the frames that become samples.

    Drop the first and last ``int(trim * n)`` frames; but if the number of
    on-frames is larger than what remains, use exactly the on-frames.
    """
    v = np.asarray(voltages)
    n = len(v)
    k = int(trim * n)
    trimmed = np.arange(k, n - k, dtype=np.int64)
    on = np.nonzero(on_frames(v, threshold))[0].astype(np.int64)
    return on if len(on) > len(trimmed) else trimmed


def split_vids(vids: Sequence[str], seed: int = 0, val_fraction: float = 0.2) -> dict[str, list[str]]:
    """Seeded split by trajectory: ``int(N * val_fraction)`` go to val, the rest to train.

    The vids are sorted before shuffling so the result does not depend on the
    order the file system lists them in; each split is returned sorted.
    """
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError("val_fraction must be in [0, 1)")
    order = sorted(str(v) for v in vids)
    random.Random(seed).shuffle(order)
    n_val = int(len(order) * val_fraction + 1e-9)
    return {"train": sorted(order[n_val:]), "val": sorted(order[:n_val])}


# --------------------------------------------------------------------------------------
# Frames
# --------------------------------------------------------------------------------------
def load_frame(path: str | os.PathLike, size: int = 240) -> np.ndarray:
    """Decode a frame, scale it to height ``size`` (bilinear, antialiased) keeping the
    aspect ratio, and centre-crop ``size x size``. Returns uint8 (size, size, 3).

    Raises :class:`PackedDataError` naming the file when it cannot be decoded."""
    try:
        return scaled_center_crop(path, size)
    except ValueError as exc:
        raise PackedDataError(f"{exc}; run `vtdex data check DIR` on the dataset folder to list every broken file") from exc


# --------------------------------------------------------------------------------------
# Small file helpers
# --------------------------------------------------------------------------------------
def _atomic_write_json(path: Path, obj: Any) -> None:
    """Our JSON layout (indent 1, sorted keys, no final newline), written atomically."""
    atomic_write_text(path, json.dumps(obj, indent=1, sort_keys=True))


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


# --------------------------------------------------------------------------------------
# prepare
# --------------------------------------------------------------------------------------
def _shard_name(k: int) -> str:
    return f"shard_{k:05d}"


def _is_relative_to(a: Path, b: Path) -> bool:
    try:
        a.relative_to(b)
        return True
    except ValueError:
        return False


def _plan_split(trajs: list[Trajectory], thr: float, trim: float):
    rows_traj, rows_pos = [], []
    traj_info = []
    for t_id, t in enumerate(trajs):
        sel = select_frames(t.tactile_flat, thr, trim)
        rows_traj.append(np.full(len(sel), t_id, dtype=np.int32))
        rows_pos.append(sel.astype(np.int64))
        info = {
            "vid": t.vid,
            "class": t.cls,
            "class_id": t.class_id,
            "n_frames": t.n_frames,
            "n_selected": int(len(sel)),
            "n_on": int(on_frames(t.tactile_flat, thr).sum()),
        }
        if t.object_name is not None:
            info["object"] = t.object_name
        traj_info.append(info)
    traj_col = np.concatenate(rows_traj) if rows_traj else np.zeros(0, np.int32)
    pos_col = np.concatenate(rows_pos) if rows_pos else np.zeros(0, np.int64)
    return traj_col, pos_col, traj_info


def _shard_fingerprint(config: dict, trajs, traj_col, pos_col, start, stop) -> str:
    h = hashlib.sha256()
    h.update(json.dumps({"format": FORMAT_NAME, "version": FORMAT_VERSION, **config}, sort_keys=True).encode())
    for r in range(start, stop):
        t = trajs[traj_col[r]]
        p = int(pos_col[r])
        fp = t.frame_paths[p]
        st = fp.stat()
        h.update(f"{traj_col[r]}|{t.vid}|{t.class_id}|{fp.name}|{t.frame_idx[p]}|{st.st_size}|{st.st_mtime_ns}|".encode())
        h.update(np.ascontiguousarray(t.tactile_flat[p], dtype=np.float64).tobytes())
    return h.hexdigest()


def _write_shard(
    split_dir: Path,
    name: str,
    fingerprint: str,
    trajs: list[Trajectory],
    rows: np.ndarray,
    traj_col: np.ndarray,
    pos_col: np.ndarray,
    size: int,
    thr: float,
    pool,
    src: Path | None = None,
) -> None:
    n = len(rows)
    tmp = split_dir / f".{name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    try:
        volts = np.stack([trajs[traj_col[r]].tactile_flat[pos_col[r]] for r in rows]).astype(np.float64) if n else np.zeros((0, N_SENSORS))
        arrays = {
            "tactile": binarize(volts, thr).reshape(n, N_SENSORS),
            "voltage": volts.astype(np.float32).reshape(n, N_SENSORS),
            "traj": traj_col[rows].astype(np.int32),
            "frame": np.array([trajs[traj_col[r]].frame_idx[pos_col[r]] for r in rows], dtype=np.int32),
            "class_id": np.array([trajs[traj_col[r]].class_id for r in rows], dtype=np.int32),
        }
        img_path = tmp / "images.npy"
        images = np.lib.format.open_memmap(img_path, mode="w+", dtype=np.uint8, shape=(n, size, size, 3))
        jobs = [(str(trajs[traj_col[r]].frame_paths[pos_col[r]]), size) for r in rows]
        frames = pool.imap(_crop_job, jobs, chunksize=8) if pool is not None else map(_crop_job, jobs)
        try:
            for k, fr in enumerate(frames):
                images[k] = fr
        except ValueError as exc:  # raised by scaled_center_crop, names the frame
            raise PackedDataError(
                f"{exc}; run `vtdex data check {src or 'DIR'}` to list every broken file, or "
                "`vtdex data prepare --skip-broken` to leave their trajectories out"
            ) from exc
        images.flush()
        del images
        for key, arr in arrays.items():
            np.save(tmp / f"{key}.npy", arr, allow_pickle=False)
        files = {}
        for key in _ARRAYS:
            p = tmp / f"{key}.npy"
            _fsync(p)
            shape, dtype, _ = _npy_header(p)
            files[key] = {"shape": list(shape), "dtype": str(dtype), "bytes": p.stat().st_size}
        _atomic_write_json(tmp / "shard.json", {"fingerprint": fingerprint, "n": n, "files": files})

        final = split_dir / name
        old = None
        if final.exists():
            old = split_dir / f".{name}.old-{uuid.uuid4().hex[:8]}"
            os.rename(final, old)
        os.rename(tmp, final)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _drop_undecodable(trajectories: list[Trajectory], thr: float, trim: float,
                      workers: int = 0) -> tuple[list[Trajectory], list[dict]]:
    """Leave out the trajectories with a frame that would become a sample but does not decode."""
    jobs = [(k, t.frame_paths[p]) for k, t in enumerate(trajectories) for p in select_frames(t.tactile_flat, thr, trim)]
    if workers and workers > 0 and jobs:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(workers) as pool:
            errors = pool.map(_check_image, [path for _, path in jobs], chunksize=16)
    else:
        errors = [_check_image(path) for _, path in jobs]
    bad: dict[int, dict] = {}
    for (k, path), err in zip(jobs, errors):
        if err is not None and k not in bad:
            bad[k] = {"vid": trajectories[k].vid, "path": str(path), "reason": f"cannot decode image ({err})"}
    return [t for k, t in enumerate(trajectories) if k not in bad], list(bad.values())


def prepare(
    src: str | os.PathLike,
    dst: str | os.PathLike,
    seed: int = 0,
    val_fraction: float = 0.2,
    size: int = 240,
    voltage_threshold: float = 0.2,
    force_threshold: float | None = None,
    trim: float = 0.1,
    *,
    shard_size: int = 512,
    workers: int = 0,
    strict: bool = True,
    trust_pickles: bool = False,
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Preprocess the released dataset at ``src`` into the packed format at ``dst``.

    ``force_threshold`` (newtons), when given, replaces ``voltage_threshold``
    through the glove calibration; the same threshold drives binarisation and
    the on-frame rule.  ``shard_size`` is the number of samples per shard and
    ``workers`` > 0 decodes frames in that many processes.  With ``strict`` any
    problem found by the (non-decoding) scan aborts; otherwise broken
    trajectories are skipped: those the scan finds broken and those with a
    frame that becomes a sample but does not decode (only these frames are
    decoded up front, in ``workers`` processes if given); ``trust_pickles``
    allows arbitrary objects in the tactile pickles.  ``progress`` receives one
    line per shard written and per trajectory skipped.  ``src`` is only read.

    Returns a summary ``{"threshold", "splits": {split: {"n_trajectories",
    "n_samples", "n_shards", "written", "skipped"}}, "broken": [{"vid", "path",
    "reason"}]}`` (``broken``: the trajectories left out, empty when strict).
    """
    src_p, dst_p = Path(src).resolve(), Path(dst).resolve()
    if dst_p == src_p or _is_relative_to(dst_p, src_p):
        raise ValueError(f"dst {dst_p} must not be inside the source folder {src_p}")
    if shard_size < 1:
        raise ValueError("shard_size must be >= 1")
    say = progress or (lambda msg: None)

    ds = scan_dataset(src_p, strict=strict, trust_pickles=trust_pickles)
    thr = effective_threshold(voltage_threshold, force_threshold)
    broken_by_vid: dict[str, dict] = {}  # what the scan left out (non-strict), one problem per trajectory
    for p in ds.problems:
        if p.severity == "error" and p.vid is not None:
            broken_by_vid.setdefault(p.vid, {"vid": p.vid, "path": p.path, "reason": f"{p.kind}: {p.message}"})
    broken = list(broken_by_vid.values())
    trajectories = list(ds)
    if not strict:
        trajectories, undecodable = _drop_undecodable(trajectories, thr, trim, workers)
        broken += undecodable
        for b in broken:
            say(f"skipping trajectory {b['vid']}: {b['path']}: {b['reason']}")
    if not trajectories:
        raise PackedDataError(f"no usable trajectories in {src_p}; run `vtdex data check {src_p}` to see why")
    config = {
        "seed": int(seed),
        "val_fraction": float(val_fraction),
        "size": int(size),
        "voltage_threshold": float(voltage_threshold),
        "force_threshold": None if force_threshold is None else float(force_threshold),
        "threshold": thr,
        "trim": float(trim),
        "shard_size": int(shard_size),
    }
    by_vid = {t.vid: t for t in trajectories}
    splits = split_vids(list(by_vid), seed, val_fraction)
    dst_p.mkdir(parents=True, exist_ok=True)

    pool = None
    if workers and workers > 0:
        import multiprocessing as mp

        pool = mp.get_context("spawn").Pool(workers)
    summary: dict[str, Any] = {"threshold": thr, "splits": {}, "broken": broken}
    try:
        for split, vids in splits.items():
            trajs = [by_vid[v] for v in vids]
            split_dir = dst_p / split
            split_dir.mkdir(exist_ok=True)
            traj_col, pos_col, traj_info = _plan_split(trajs, thr, trim)
            n = len(traj_col)
            bounds = [(s, min(s + shard_size, n)) for s in range(0, n, shard_size)]
            prints = [_shard_fingerprint(config, trajs, traj_col, pos_col, a, b) for a, b in bounds]
            split_print = hashlib.sha256("".join(prints).encode() + json.dumps(traj_info, sort_keys=True).encode()).hexdigest()

            index_path = split_dir / "index.json"
            if index_path.exists():
                try:
                    old_print = json.loads(index_path.read_text(encoding="utf-8")).get("fingerprint")
                except (OSError, ValueError):
                    old_print = None
                if old_print != split_print:
                    index_path.unlink()  # the index must never describe shards that are being replaced

            written = skipped = 0
            for k, ((a, b), fp) in enumerate(zip(bounds, prints)):
                name = _shard_name(k)
                if _verify_shard(split_dir / name, fp) is None:
                    skipped += 1
                    continue
                if index_path.exists():  # a shard went bad under an otherwise current index
                    index_path.unlink()
                say(f"{split}: writing {name} ({b - a} samples)")
                _write_shard(split_dir, name, fp, trajs, np.arange(a, b), traj_col, pos_col, size, thr, pool,
                             src=src_p)
                written += 1

            classes = {str(t.class_id): t.cls for t in sorted(trajectories, key=lambda t: t.class_id)}
            index = {
                "format": FORMAT_NAME,
                "version": FORMAT_VERSION,
                "split": split,
                "fingerprint": split_print,
                "config": config,
                "n_samples": int(n),
                "image_shape": [int(size), int(size), 3],
                "shards": [
                    {"name": _shard_name(k), "n": b - a, "start": a, "fingerprint": fp}
                    for k, ((a, b), fp) in enumerate(zip(bounds, prints))
                ],
                "trajectories": traj_info,
                "classes": classes,
            }
            if written or not index_path.exists():
                _atomic_write_json(index_path, index)
            # leftovers: shards beyond the current count, temp/old folders of interrupted runs
            for p in split_dir.iterdir():
                stale_shard = p.name.startswith("shard_") and p.name not in {s["name"] for s in index["shards"]}
                if p.is_dir() and (stale_shard or p.name.startswith((".shard_",))):
                    shutil.rmtree(p, ignore_errors=True)
            summary["splits"][split] = {
                "n_trajectories": len(trajs),
                "n_samples": int(n),
                "n_shards": len(bounds),
                "written": written,
                "skipped": skipped,
            }
    finally:
        if pool is not None:
            pool.close()
            pool.join()

    manifest = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "config": config, "splits": splits}
    mpath = dst_p / "splits.json"
    try:
        unchanged = json.loads(mpath.read_text(encoding="utf-8")) == json.loads(json.dumps(manifest))
    except (OSError, ValueError):
        unchanged = False
    if not unchanged:
        _atomic_write_json(mpath, manifest)
    return summary
