"""The packed training folder written by `preprocess.prepare`: its format tag, its error, and the reader
(`load_index`, `PackedDataset`)."""

from __future__ import annotations

import bisect
import json
import os
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset as _TorchDataset

from ..constants import IMAGENET_MEAN, IMAGENET_STD
from .layout import N_SENSORS


FORMAT_NAME = "vtdexmanip-packed"
FORMAT_VERSION = 1
_ARRAYS = ("images", "tactile", "voltage", "traj", "frame", "class_id")


class PackedDataError(RuntimeError):
    """The packed folder is missing, incomplete or corrupt; the message says how to fix it."""


# --------------------------------------------------------------------------------------
# Shards
# --------------------------------------------------------------------------------------
def _npy_header(path: Path) -> tuple[tuple[int, ...], np.dtype, int]:
    """(shape, dtype, data offset) of a .npy file, reading only its header."""
    with open(path, "rb") as fh:
        version = np.lib.format.read_magic(fh)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
        elif version == (2, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
        else:
            raise ValueError(f"unsupported .npy version {version}")
        if fortran:
            raise ValueError("Fortran-ordered array")
        return tuple(shape), dtype, fh.tell()


def _verify_shard(shard_dir: Path, fingerprint: str | None = None) -> str | None:
    """None if the shard folder is complete and consistent, else a description of the defect."""
    meta_path = shard_dir / "shard.json"
    if not meta_path.is_file():
        return f"{meta_path} is missing"
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        return f"{meta_path} is unreadable ({exc})"
    if fingerprint is not None and meta.get("fingerprint") != fingerprint:
        return f"{shard_dir} was built from other sources or settings"
    n = meta.get("n")
    for name in _ARRAYS:
        p = shard_dir / f"{name}.npy"
        spec = meta.get("files", {}).get(name)
        if not p.is_file():
            return f"{p} is missing"
        if spec is None:
            return f"{meta_path} does not describe {p.name}"
        try:
            shape, dtype, offset = _npy_header(p)
        except Exception as exc:
            return f"{p} has a corrupt .npy header ({exc})"
        if list(shape) != spec["shape"] or str(dtype) != spec["dtype"] or shape[0] != n:
            return f"{p} holds {dtype}{list(shape)}, expected {spec['dtype']}{spec['shape']}"
        expected = offset + int(np.prod(shape)) * dtype.itemsize
        actual = p.stat().st_size
        if actual != expected or actual != spec["bytes"]:
            return f"{p} is truncated or corrupt ({actual} bytes, expected {expected})"
    return None


# --------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------
def load_index(dst: str | os.PathLike, split: str) -> dict:
    """The parsed ``<dst>/<split>/index.json``; a :class:`PackedDataError` explains how
    to (re)build it when it is missing or unreadable."""
    path = Path(dst) / split / "index.json"
    fix = f"run `vtdex data prepare SRC {dst}` (it resumes an interrupted run)"
    if not path.is_file():
        raise PackedDataError(f"packed index {path} not found: the folder was never prepared or the run did not finish; {fix}")
    try:
        index = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise PackedDataError(f"packed index {path} is unreadable ({exc}); delete it and {fix}") from exc
    if index.get("format") != FORMAT_NAME or index.get("version") != FORMAT_VERSION:
        raise PackedDataError(
            f"{path} is not a {FORMAT_NAME} v{FORMAT_VERSION} index; delete {path.parent} and {fix}"
        )
    return index


class PackedDataset(_TorchDataset):
    """Samples of one split of a :func:`prepare` output.

    ``ds[i]`` returns ``(image, tactile)``: the image is a uint8 tensor
    (3, H, W), or, with ``normalize=True``, float32 scaled to [0, 1] and
    normalised with the ImageNet mean/std; ``resize`` (e.g. 224, as in the
    original loader) resizes bilinearly with antialiasing first.  ``tactile``
    is the float32 binary vector (20,).  With ``return_meta=True`` a third
    element ``{"traj", "vid", "frame", "class_id", "voltage"}`` is added.

    Images are memory-mapped (one contiguous read per sample); the small
    per-sample arrays are loaded into memory.  The object pickles without its
    open maps, so it works with multi-process DataLoaders.  All shards are
    checked against their headers and sizes on construction (``verify``).
    """

    def __init__(
        self,
        dst: str | os.PathLike,
        split: str = "train",
        normalize: bool = False,
        resize: int | None = None,
        return_meta: bool = False,
        verify: bool = True,
    ):
        self.root = Path(dst)
        self.split = split
        self.normalize = normalize
        self.resize = resize
        self.return_meta = return_meta
        self.index = load_index(dst, split)
        self.trajectories = self.index["trajectories"]
        self._shards = self.index["shards"]
        self._starts = [s["start"] for s in self._shards]
        if verify:
            for s in self._shards:
                err = _verify_shard(self._dir(s), s["fingerprint"])
                if err is not None:
                    raise self._shard_error(s, err)
        cols = {k: [] for k in _ARRAYS if k != "images"}
        for s in self._shards:
            for k in cols:
                cols[k].append(self._load(s, k, mmap=False))
        empty = {"tactile": (0, N_SENSORS), "voltage": (0, N_SENSORS)}
        cat = {k: (np.concatenate(v) if v else np.zeros(empty.get(k, (0,)), np.float32)) for k, v in cols.items()}
        self.tactile: np.ndarray = cat["tactile"]
        self.voltage: np.ndarray = cat["voltage"]
        self.traj: np.ndarray = cat["traj"]
        self.frame: np.ndarray = cat["frame"]
        self.class_id: np.ndarray = cat["class_id"]
        if len(self.tactile) != self.index["n_samples"]:
            raise PackedDataError(
                f"{self.root / split / 'index.json'} lists {self.index['n_samples']} samples but the shards hold "
                f"{len(self.tactile)}; re-run prepare(<raw dataset folder>, {str(dst)!r})"
            )
        self._maps: dict[int, np.ndarray] = {}
        mean = torch.tensor(IMAGENET_MEAN, dtype=torch.float32).view(3, 1, 1)
        std = torch.tensor(IMAGENET_STD, dtype=torch.float32).view(3, 1, 1)
        self._mean, self._std = mean, std

    # -- helpers -------------------------------------------------------------------
    def _dir(self, shard: dict) -> Path:
        return self.root / self.split / shard["name"]

    def _shard_error(self, shard: dict, detail: str) -> PackedDataError:
        return PackedDataError(
            f"packed shard {self._dir(shard)} is unusable: {detail}. Delete that folder and re-run "
            f"vtdexmanip.data.preprocess.prepare(<raw dataset folder>, {str(self.root)!r}) to rebuild it"
        )

    def _load(self, shard: dict, key: str, mmap: bool) -> np.ndarray:
        path = self._dir(shard) / f"{key}.npy"
        try:
            arr = np.load(path, mmap_mode="r" if mmap else None, allow_pickle=False)
        except Exception as exc:
            raise self._shard_error(shard, f"cannot load {path.name} ({type(exc).__name__}: {exc})") from exc
        if len(arr) != shard["n"]:
            raise self._shard_error(shard, f"{path.name} holds {len(arr)} rows, expected {shard['n']}")
        return arr

    def _images(self, k: int) -> np.ndarray:
        m = self._maps.get(k)
        if m is None:
            m = self._maps[k] = self._load(self._shards[k], "images", mmap=True)
        return m

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_maps"] = {}
        return state

    # -- Dataset API ---------------------------------------------------------------
    def __len__(self) -> int:
        return int(self.index["n_samples"])

    def image_array(self, i: int) -> np.ndarray:
        """The stored uint8 (H, W, 3) frame of sample ``i`` (a copy)."""
        if i < 0:
            i += len(self)
        if not 0 <= i < len(self):
            raise IndexError(i)
        k = bisect.bisect_right(self._starts, i) - 1
        return np.array(self._images(k)[i - self._starts[k]])

    def __getitem__(self, i: int):
        i = int(i)
        if i < 0:
            i += len(self)
        img = torch.from_numpy(np.ascontiguousarray(self.image_array(i).transpose(2, 0, 1)))
        if self.resize is not None and tuple(img.shape[1:]) != (self.resize, self.resize):
            x = torch.nn.functional.interpolate(
                img[None].float(), size=(self.resize, self.resize), mode="bilinear", align_corners=False, antialias=True
            )[0]
            img = x if self.normalize else x.round().clamp_(0, 255).to(torch.uint8)
        if self.normalize:
            img = (img.float() / 255.0 - self._mean) / self._std
        tac = torch.from_numpy(self.tactile[i].copy())
        if not self.return_meta:
            return img, tac
        t = int(self.traj[i])
        meta = {
            "traj": t,
            "vid": self.trajectories[t]["vid"],
            "frame": int(self.frame[i]),
            "class_id": int(self.class_id[i]),
            "voltage": torch.from_numpy(self.voltage[i].copy()),
        }
        return img, tac, meta
