"""Reader, checker and writer for the released VTDexManip human-demonstration layout.

The released (extracted) dataset looks like this::

    <root>/videos/<vid>/<anything>_idx=<i>.png   (or .jpg) one image per frame
    <root>/tactile/<vid>.pkl                      pickled list/array, one 4x5 voltage array per frame
    <root>/info/*.json                            list of records {"id", "class", "class_id", ...}

Frames are ordered by the integer after the last ``=`` of the file stem, and
the k-th tactile entry belongs to the k-th frame in that order.  The 4x5
tactile array has rows distal, middle, proximal, knuckle/palm and columns
little, ring, middle, index, thumb; flattening it row-major gives the 20-sensor
order used everywhere else in this package.

Nothing in this module writes into a dataset folder except
:func:`write_raw_trajectory`, which exists to *create* datasets (tests,
synthetic data).
"""

from __future__ import annotations

import json
import os
import pickle
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

__all__ = [
    "CAL_A",
    "CAL_B",
    "CAL_C",
    "TACTILE_SHAPE",
    "N_SENSORS",
    "SENSOR_NAMES",
    "IMAGE_EXTENSIONS",
    "Problem",
    "Trajectory",
    "Dataset",
    "DatasetError",
    "force_to_voltage",
    "voltage_to_force",
    "frame_index",
    "list_frames",
    "load_tactile",
    "read_info_records",
    "scan_dataset",
    "check_dataset",
    "write_raw_trajectory",
    "scaled_center_crop",
]

# --------------------------------------------------------------------------------------
# Glove calibration: U = A * F**B + C   (U in volts, F in newtons)
# --------------------------------------------------------------------------------------
# The glove calibration lives with the tactile model; re-exported here for dataset code.
from ..atomic import atomic_path, atomic_write_bytes  # noqa: E402
from ..tactile import CAL_A, CAL_B, CAL_C, force_to_voltage, voltage_to_force  # noqa: E402


# --------------------------------------------------------------------------------------
# Tactile layout
# --------------------------------------------------------------------------------------
TACTILE_SHAPE = (4, 5)
N_SENSORS = 20
_ROWS = ("distal", "middle", "proximal")
_COLS = ("little", "ring", "middle", "index", "thumb")
SENSOR_NAMES: tuple[str, ...] = tuple(
    [f"{c}_{r}" for r in _ROWS for c in _COLS]
    + ["little_knuckle", "ring_knuckle", "middle_knuckle", "index_knuckle", "palm"]
)

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg")
_IDX_RE = re.compile(r"=(-?\d+)$")


# --------------------------------------------------------------------------------------
# Data classes
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Problem:
    """One defect found in a dataset folder.

    ``path`` is the file (or folder) the problem is about, ``kind`` a short
    machine-readable tag, ``message`` a human-readable explanation and
    ``severity`` either ``"error"`` (the trajectory cannot be used) or
    ``"warning"`` (suspicious but usable).
    """

    kind: str
    path: str
    message: str
    severity: str = "error"
    vid: str | None = None

    def __str__(self) -> str:  # pragma: no cover - cosmetic
        return f"[{self.severity}] {self.kind}: {self.path}: {self.message}"


@dataclass
class Trajectory:
    """One demonstration: ordered frame files, per-frame voltages and its class."""

    vid: str
    frame_paths: list[Path]
    frame_idx: list[int]
    tactile: np.ndarray  # float64, (T, 4, 5) raw voltages as stored
    cls: str
    class_id: int
    record: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return len(self.frame_paths)

    @property
    def tactile_flat(self) -> np.ndarray:
        """Voltages as (T, 20) in the sensor order of :data:`SENSOR_NAMES`."""
        return self.tactile.reshape(len(self.tactile), N_SENSORS)

    @property
    def object_name(self) -> str | None:
        for key in ("object", "object_id", "obj"):
            if key in self.record:
                return str(self.record[key])
        return None


@dataclass
class Dataset:
    root: Path
    trajectories: list[Trajectory]
    problems: list[Problem] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.trajectories)

    def __iter__(self):
        return iter(self.trajectories)

    def __getitem__(self, key: int | str) -> Trajectory:
        if isinstance(key, str):
            for t in self.trajectories:
                if t.vid == key:
                    return t
            raise KeyError(key)
        return self.trajectories[key]

    @property
    def classes(self) -> dict[int, str]:
        """class_id -> class name."""
        return {t.class_id: t.cls for t in sorted(self.trajectories, key=lambda t: t.class_id)}

    @property
    def n_frames(self) -> int:
        return sum(t.n_frames for t in self.trajectories)


class DatasetError(RuntimeError):
    """Raised when a dataset folder cannot be used; carries the problem list."""

    def __init__(self, message: str, problems: Sequence[Problem] = ()):
        self.problems = list(problems)
        if self.problems:
            shown = "\n  ".join(str(p) for p in self.problems[:20])
            more = "" if len(self.problems) <= 20 else f"\n  ... and {len(self.problems) - 20} more"
            message = f"{message}\n  {shown}{more}"
        super().__init__(message)


# --------------------------------------------------------------------------------------
# Low-level readers
# --------------------------------------------------------------------------------------
def frame_index(path: str | os.PathLike) -> int | None:
    """The integer after the last '=' in the file stem, or None if there is none."""
    m = _IDX_RE.search(Path(path).stem)
    return int(m.group(1)) if m else None


def list_frames(video_dir: Path) -> tuple[list[Path], list[int], list[Path]]:
    """(frame paths sorted by idx, their idx, image files without an idx)."""
    items: list[tuple[int, str, Path]] = []
    unnamed: list[Path] = []
    for p in video_dir.iterdir():
        if not p.is_file() or p.suffix.lower() not in IMAGE_EXTENSIONS:
            continue
        i = frame_index(p)
        if i is None:
            unnamed.append(p)
        else:
            items.append((i, p.name, p))
    items.sort()
    return [p for _, _, p in items], [i for i, _, _ in items], sorted(unnamed)


class _SafeUnpickler(pickle.Unpickler):
    """Unpickler that only rebuilds plain containers and numpy arrays/scalars."""

    _ALLOWED = {
        ("numpy", "ndarray"),
        ("numpy", "dtype"),
        ("numpy.core.multiarray", "_reconstruct"),
        ("numpy.core.multiarray", "scalar"),
        ("numpy._core.multiarray", "_reconstruct"),
        ("numpy._core.multiarray", "scalar"),
        ("numpy.core.numeric", "_frombuffer"),
        ("numpy._core.numeric", "_frombuffer"),
        ("collections", "OrderedDict"),
        ("_codecs", "encode"),  # how protocol 0-2 pickles spell bytes objects
        ("builtins", "list"),
        ("builtins", "tuple"),
        ("builtins", "float"),
        ("builtins", "int"),
    }

    def find_class(self, module: str, name: str):
        if (module, name) in self._ALLOWED:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"refusing to load {module}.{name} from a tactile pickle")


def load_tactile(path: str | os.PathLike, trusted: bool = False) -> np.ndarray:
    """Load ``tactile/<vid>.pkl`` as a float array of shape (T, 4, 5).

    By default a restricted unpickler is used that only accepts lists, tuples,
    numbers and numpy arrays; pass ``trusted=True`` to allow arbitrary objects.
    Raises ValueError if the entries do not form a (T, 4, 5) array.
    """
    with open(path, "rb") as fh:
        obj = pickle.load(fh) if trusted else _SafeUnpickler(fh).load()
    return _as_tactile_array(obj)


def _as_tactile_array(obj: Any) -> np.ndarray:
    if isinstance(obj, np.ndarray):
        arr = obj.astype(np.float64, copy=False)
        if arr.ndim == 3 and arr.shape[1:] == TACTILE_SHAPE:
            return arr
        raise ValueError(f"tactile array has shape {arr.shape}, expected (T, 4, 5)")
    if not isinstance(obj, (list, tuple)):
        raise ValueError(f"tactile pickle holds a {type(obj).__name__}, expected a list of 4x5 arrays")
    out = np.empty((len(obj),) + TACTILE_SHAPE, dtype=np.float64)
    for k, entry in enumerate(obj):
        try:
            a = np.asarray(entry, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"tactile entry {k} is not numeric ({exc})") from None
        if a.shape != TACTILE_SHAPE:
            raise ValueError(f"tactile entry {k} has shape {a.shape}, expected (4, 5)")
        out[k] = a
    return out


def read_info_records(info_dir: Path) -> tuple[dict[str, tuple[dict, Path]], list[Problem]]:
    """All records of ``info/*.json`` keyed by ``str(id)``, plus problems found."""
    records: dict[str, tuple[dict, Path]] = {}
    problems: list[Problem] = []
    if not info_dir.is_dir():
        problems.append(Problem("missing_info_dir", str(info_dir), "info folder not found"))
        return records, problems
    for jp in sorted(info_dir.glob("*.json")):
        try:
            with open(jp, "r", encoding="utf-8") as fh:
                data = json.load(fh)
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            problems.append(Problem("unreadable_info", str(jp), f"cannot parse JSON ({exc})"))
            continue
        if isinstance(data, dict):
            data = data.get("records", [data]) if "id" not in data else [data]
        if not isinstance(data, list):
            problems.append(Problem("bad_info", str(jp), "expected a list of records"))
            continue
        for k, rec in enumerate(data):
            if not isinstance(rec, dict) or not {"id", "class", "class_id"} <= set(rec):
                problems.append(
                    Problem("bad_info", str(jp), f"record {k} lacks one of 'id', 'class', 'class_id'")
                )
                continue
            try:
                int(rec["class_id"])
            except (TypeError, ValueError):
                problems.append(Problem("bad_info", str(jp), f"record {k}: class_id {rec['class_id']!r} is not an integer"))
                continue
            key = str(rec["id"])
            if key in records:
                problems.append(
                    Problem(
                        "duplicate_info",
                        str(jp),
                        f"id {key} also defined in {records[key][1].name}; keeping the first",
                        vid=key,
                    )
                )
                continue
            records[key] = (rec, jp)
    return records, problems


def _check_image(path: Path) -> str | None:
    """None if the image decodes completely, else the error text."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            im.verify()
        with Image.open(path) as im:  # verify() leaves the image unusable; decode for real
            im.load()
            if im.width <= 0 or im.height <= 0:
                return "image has zero size"
    except Exception as exc:  # PIL raises many different types for bad files
        return f"{type(exc).__name__}: {exc}"
    return None


def scaled_center_crop(path: str | os.PathLike, size: int = 240) -> np.ndarray:
    """Decode a frame, scale it to height ``size`` keeping the aspect ratio (PIL
    bilinear, which antialiases when shrinking) and cut the centred ``size x size``
    square.  Returns uint8 (size, size, 3) RGB.

    Frames are expected to be landscape (W >= H), as in the released data; a
    portrait frame is scaled on its short side instead so that the square exists.
    Raises ValueError naming the file if it cannot be decoded.
    """
    from PIL import Image

    try:
        with Image.open(path) as im:
            im = im.convert("RGB")
            w, h = im.size
            scale = size / min(w, h)  # == size / h for landscape frames
            nw, nh = max(size, int(round(w * scale))), max(size, int(round(h * scale)))
            im = im.resize((nw, nh), Image.BILINEAR)
            left, top = int(round((nw - size) / 2.0)), int(round((nh - size) / 2.0))
            im = im.crop((left, top, left + size, top + size))
            return np.asarray(im, dtype=np.uint8)
    except Exception as exc:  # PIL raises many types for broken files
        raise ValueError(f"cannot decode frame {path} ({type(exc).__name__}: {exc})") from None


def _crop_job(args: tuple[str, int]) -> np.ndarray:
    """Picklable worker for process pools (this module does not import torch)."""
    return scaled_center_crop(args[0], args[1])


# --------------------------------------------------------------------------------------
# Scan and check
# --------------------------------------------------------------------------------------
def _scan(root: Path, decode_images: bool, trust_pickles: bool = False) -> tuple[list[Trajectory], list[Problem]]:
    problems: list[Problem] = []
    videos_dir, tactile_dir, info_dir = root / "videos", root / "tactile", root / "info"
    if not root.is_dir():
        return [], [Problem("missing_root", str(root), "dataset folder not found")]
    for d in (videos_dir, tactile_dir):
        if not d.is_dir():
            problems.append(Problem(f"missing_{d.name}_dir", str(d), f"{d.name} folder not found"))
    records, info_problems = read_info_records(info_dir)
    problems += info_problems

    vids = sorted(p.name for p in videos_dir.iterdir() if p.is_dir()) if videos_dir.is_dir() else []
    seen_vids = set(vids)
    trajectories: list[Trajectory] = []

    for vid in vids:
        vdir = videos_dir / vid
        bad = False
        paths, idx, unnamed = list_frames(vdir)
        for p in unnamed:
            problems.append(
                Problem("unindexed_frame", str(p), "image name has no '=<idx>' suffix; ignored", "warning", vid)
            )
        if not paths:
            problems.append(Problem("no_frames", str(vdir), "video folder holds no indexed frames", vid=vid))
            bad = True
        dups = sorted({i for i in idx if idx.count(i) > 1}) if len(set(idx)) != len(idx) else []
        if dups:
            problems.append(
                Problem("duplicate_frame_idx", str(vdir), f"frame indices appear more than once: {dups[:10]}", vid=vid)
            )
            bad = True
        elif paths and idx != list(range(idx[0], idx[0] + len(idx))):
            missing = sorted(set(range(idx[0], idx[-1] + 1)) - set(idx))
            problems.append(
                Problem(
                    "frame_gap",
                    str(vdir),
                    f"frame indices are not contiguous (missing {missing[:10]}{'...' if len(missing) > 10 else ''})",
                    "warning",
                    vid,
                )
            )
        if decode_images:
            for p in paths:
                err = _check_image(p)
                if err is not None:
                    problems.append(Problem("corrupt_image", str(p), f"cannot decode image ({err})", vid=vid))
                    bad = True

        rec_entry = records.get(vid)
        if rec_entry is None:
            problems.append(
                Problem("missing_info", str(vdir), f"no record with id {vid!r} in {info_dir}/*.json", vid=vid)
            )
            bad = True

        tpath = tactile_dir / f"{vid}.pkl"
        tac = None
        if not tpath.is_file():
            problems.append(Problem("missing_tactile", str(tpath), "tactile file not found", vid=vid))
            bad = True
        else:
            try:
                tac = load_tactile(tpath, trusted=trust_pickles)
            except ValueError as exc:
                problems.append(Problem("bad_tactile_shape", str(tpath), str(exc), vid=vid))
                bad = True
            except Exception as exc:  # unpickling errors, EOF, ...
                hint = "; pass trust_pickles=True if the file is trusted" if isinstance(exc, pickle.UnpicklingError) else ""
                problems.append(
                    Problem(
                        "unreadable_tactile", str(tpath), f"cannot unpickle ({type(exc).__name__}: {exc}){hint}", vid=vid
                    )
                )
                bad = True
        if tac is not None:
            nonfinite = ~np.isfinite(tac)
            if nonfinite.any():
                frames = sorted(set(np.nonzero(nonfinite)[0].tolist()))
                kind = "nan_voltage" if np.isnan(tac).any() else "nonfinite_voltage"
                problems.append(
                    Problem(
                        kind,
                        str(tpath),
                        f"{int(nonfinite.sum())} non-finite voltages in frames {frames[:10]}"
                        f"{'...' if len(frames) > 10 else ''}",
                        vid=vid,
                    )
                )
                bad = True
            if paths and len(tac) != len(paths):
                problems.append(
                    Problem(
                        "count_mismatch",
                        str(tpath),
                        f"{len(tac)} tactile entries but {len(paths)} frames in {vdir}",
                        vid=vid,
                    )
                )
                bad = True
        if not bad:
            rec = rec_entry[0]
            trajectories.append(
                Trajectory(
                    vid=vid,
                    frame_paths=paths,
                    frame_idx=idx,
                    tactile=tac,
                    cls=str(rec["class"]),
                    class_id=int(rec["class_id"]),
                    record=dict(rec),
                )
            )

    for key, (rec, jp) in sorted(records.items()):
        if key not in seen_vids:
            problems.append(
                Problem("info_without_video", str(jp), f"record id {key} has no folder videos/{key}", "warning", key)
            )
    if tactile_dir.is_dir():
        for tp in sorted(tactile_dir.glob("*.pkl")):
            if tp.stem not in seen_vids:
                problems.append(
                    Problem("tactile_without_video", str(tp), f"no folder videos/{tp.stem}", "warning", tp.stem)
                )
    return trajectories, problems


def check_dataset(root: str | os.PathLike, decode_images: bool = True, trust_pickles: bool = False) -> list[Problem]:
    """Every problem found in a released-layout folder (an empty list means clean).

    Checks folder structure, info records (missing, malformed, duplicate),
    frame naming, that every frame decodes completely (``decode_images``),
    tactile files (missing, unreadable, wrong entry shape, NaN/inf voltages)
    and that the number of tactile entries equals the number of frames.
    Each problem names the offending file.  The folder is only read.
    Tactile pickles are loaded with a restricted unpickler (lists, numbers,
    numpy arrays) unless ``trust_pickles``.
    """
    _, problems = _scan(Path(root), decode_images, trust_pickles)
    return problems


def scan_dataset(
    root: str | os.PathLike, strict: bool = True, decode_images: bool = False, trust_pickles: bool = False
) -> Dataset:
    """Read the released layout into a :class:`Dataset` (trajectories sorted by vid).

    Frames are not decoded unless ``decode_images``.  With ``strict`` (default)
    any error-level problem raises :class:`DatasetError`; otherwise broken
    trajectories are left out and the problems are kept in ``Dataset.problems``.
    """
    root = Path(root)
    trajectories, problems = _scan(root, decode_images, trust_pickles)
    errors = [p for p in problems if p.severity == "error"]
    if strict and errors:
        raise DatasetError(
            f"dataset at {root} has {len(errors)} problem(s); run `vtdex data check {root}` to list them, then fix "
            "them or leave the broken trajectories out (`vtdex data prepare --skip-broken`, strict=False)",
            errors,
        )
    return Dataset(root=root, trajectories=trajectories, problems=problems)


# --------------------------------------------------------------------------------------
# Writer
# --------------------------------------------------------------------------------------
def write_raw_trajectory(
    root: str | os.PathLike,
    vid: str,
    frames_uint8_list: Iterable[np.ndarray],
    voltages_Tx4x5: Any,
    cls: str,
    class_id: int,
    *,
    ext: str = "png",
    extra: dict | None = None,
    tactile_as_list: bool = True,
) -> Path:
    """Write one trajectory into ``root`` in the released layout.

    Creates ``videos/<vid>/<vid>_idx=<i>.<ext>`` for each HxWx3 uint8 frame,
    ``tactile/<vid>.pkl`` (a list of 4x5 float64 arrays, or one array if
    ``tactile_as_list`` is False) and ``info/<vid>.json`` (a one-record list
    with ``id``, ``class``, ``class_id`` plus ``extra`` fields such as
    ``{"object": "mug_3"}``).  Returns the trajectory's video folder.
    Rewriting an existing ``vid`` replaces it (stale frames are removed).
    The number of frames must equal the number of voltage arrays.
    """
    from PIL import Image

    root = Path(root)
    vid = str(vid)
    frames = list(frames_uint8_list)
    volts = np.asarray(voltages_Tx4x5, dtype=np.float64)
    if volts.ndim == 2 and volts.shape[1] == N_SENSORS:
        volts = volts.reshape(-1, *TACTILE_SHAPE)
    if volts.ndim != 3 or volts.shape[1:] != TACTILE_SHAPE:
        raise ValueError(f"voltages must have shape (T, 4, 5), got {volts.shape}")
    if len(frames) != len(volts):
        raise ValueError(f"{len(frames)} frames but {len(volts)} voltage arrays")
    ext = ext.lower().lstrip(".")
    if "." + ext not in IMAGE_EXTENSIONS:
        raise ValueError(f"unsupported image extension {ext!r}")

    vdir = root / "videos" / vid
    vdir.mkdir(parents=True, exist_ok=True)
    names = {f"{vid}_idx={i}.{ext}" for i in range(len(frames))}
    for old in vdir.iterdir():  # rewriting a trajectory: drop frames of the previous version
        if old.is_file() and old.suffix.lower() in IMAGE_EXTENSIONS and old.name not in names:
            old.unlink()
    for i, fr in enumerate(frames):
        arr = np.asarray(fr)
        if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[2] != 3:
            raise ValueError(f"frame {i} must be an HxWx3 uint8 array, got {arr.dtype} {arr.shape}")
        out = vdir / f"{vid}_idx={i}.{ext}"
        with atomic_path(out) as tmp:
            Image.fromarray(arr).save(tmp, format="PNG" if ext == "png" else "JPEG",
                                      **({"quality": 95} if ext != "png" else {}))

    payload = [v.copy() for v in volts] if tactile_as_list else volts
    atomic_write_bytes(root / "tactile" / f"{vid}.pkl", pickle.dumps(payload, protocol=4))

    record = {"id": vid, "class": str(cls), "class_id": int(class_id)}
    if extra:
        record.update(extra)
    atomic_write_bytes(root / "info" / f"{vid}.json", json.dumps([record], indent=1).encode("utf-8"))
    return vdir
