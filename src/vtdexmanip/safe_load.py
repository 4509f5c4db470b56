"""Loading torch files without running code from them.

Every checkpoint and weight file of this package is read with :func:`safe_torch_load`:
``torch.load(weights_only=True)`` plus a short explicit allow-list (numpy arrays, dtypes and
scalars, which PPO checkpoints written before numpy state was stored as tensors contain). A
pickle that names anything else (a function such as ``os.system``, an arbitrary class) is
refused before any of it runs, with :class:`UnsafeFileError`; a truncated or corrupt file
raises :class:`UnreadableFileError`. Both are ``ValueError`` subclasses that name the file.

:func:`to_plain` / :func:`from_plain` turn numpy arrays and scalars into tensors (and back,
with the same dtypes and values), so that state saved from numpy needs no allow-list at all.

:func:`read_torchscript_state_dict` reads the parameters and buffers of a TorchScript archive (OpenAI's
CLIP file) without ``torch.jit.load``, which would compile and run the archive's code: its pickle
is read with a restricted unpickler that knows tensors and stands in inert attribute holders for
the scripted classes.
"""

from __future__ import annotations

import collections
import io
import os
import pickle
import pickletools
import re
import warnings
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

__all__ = ["UnsafeFileError", "UnreadableFileError", "allowed_globals", "safe_torch_load", "to_plain",
           "from_plain", "read_torchscript_state_dict"]


class UnsafeFileError(ValueError):
    """The file's pickle references code or classes outside the allow-list; nothing of it was run."""


class UnreadableFileError(ValueError):
    """The file is truncated, corrupt or not a torch/pickle file at all."""


def allowed_globals() -> list:
    """What a file may reference beyond torch's own weights-only set: numpy array reconstruction.

    ``(obj, name)`` pairs accept the pre-numpy-2 spelling ``numpy.core.multiarray`` of the same
    function. The dtype classes are those of numbers, booleans and strings (an unpickled dtype is
    an instance of one); ``bytes`` is how pickle protocol 2 spells an empty byte string (a 0-size
    array's data).
    """
    from numpy._core import multiarray

    dtype_classes = [type(np.dtype(code)) for code in "?bBhHiIlLqQefdgFDGUS"]
    return [
        multiarray._reconstruct, (multiarray._reconstruct, "numpy.core.multiarray._reconstruct"),
        multiarray.scalar, (multiarray.scalar, "numpy.core.multiarray.scalar"),
        np.ndarray, np.dtype, bytes, *dict.fromkeys(dtype_classes),
    ]


def _allowed_names() -> set[str]:
    names = set()
    for item in allowed_globals():
        if isinstance(item, tuple):
            names.add(item[1])
        else:
            names.add(f"{item.__module__}.{item.__qualname__}")
    try:  # torch's own weights-only set (tensors, storages, OrderedDict, ...); private, so optional
        from torch._weights_only_unpickler import _get_allowed_globals

        names.update(_get_allowed_globals())
    except Exception:  # noqa: BLE001
        pass
    return names


_NAME_IN_MESSAGE = re.compile(r"GLOBAL (\S+)|<class '([^']+)'>|function (\S+)")
_REFUSAL_MARKERS = ("was not an allowed global", "is blocked", "Trying to call reduce", "Can only create new object",
                    "Can only build", "Can only setstate")


def _pickle_streams(path: Path) -> list[bytes]:
    """The pickle byte streams of a file: each ``*.pkl`` member of a torch zip archive, else the file."""
    if zipfile.is_zipfile(path):
        with zipfile.ZipFile(path) as zf:
            return [zf.read(n) for n in zf.namelist() if n.endswith(".pkl")]
    return [path.read_bytes()]


def _referenced_globals(data: bytes) -> list[str]:
    """Names of the globals a pickle stream references, read statically (``pickletools``, nothing runs).

    A legacy torch file is several pickles in a row followed by raw storage bytes: scanning stops at
    the first thing that does not parse. A ``STACK_GLOBAL`` whose strings cannot be followed is
    reported as ``<unknown>``.
    """
    found: list[str] = []
    stream = io.BytesIO(data)
    while stream.tell() < len(data):
        strings: list[Any] = []  # the strings pushed so far (directly or from the memo), in order
        memo: dict[int, Any] = {}
        last: Any = None  # the string the last push put on the stack, if it was one
        try:
            for op, arg, _pos in pickletools.genops(stream):
                if op.name in ("GLOBAL", "INST"):
                    found.append(str(arg).replace(" ", "."))
                    last = None
                elif op.name == "STACK_GLOBAL":
                    mod, name = (strings[-2], strings[-1]) if len(strings) >= 2 else (None, None)
                    ok = isinstance(mod, str) and isinstance(name, str)
                    found.append(f"{mod}.{name}" if ok else "<unknown>")
                    last = None
                elif isinstance(arg, str) and ("UNICODE" in op.name or "STRING" in op.name):
                    strings.append(arg)
                    last = arg
                elif op.name == "MEMOIZE":
                    memo[len(memo)] = last
                elif op.name in ("PUT", "BINPUT", "LONG_BINPUT"):
                    memo[int(arg)] = last
                elif op.name in ("GET", "BINGET", "LONG_BINGET"):
                    last = memo.get(int(arg))
                    strings.append(last)
                elif op.name != "FRAME":
                    last = None
        except Exception:  # noqa: BLE001 -- the end of the pickles (raw storages) or a corrupt stream
            break
    return found


def _refused(err: Exception, path: Path) -> list[str]:
    """The globals that made weights-only loading refuse ``path``; empty if it failed for another reason."""
    message = str(err)
    if any(marker in message for marker in _REFUSAL_MARKERS):
        line = next(ln for ln in message.splitlines() if any(marker in ln for marker in _REFUSAL_MARKERS))
        names = ["".join(groups).rstrip(".,") for groups in _NAME_IN_MESSAGE.findall(line)]
        return names[:1] or [line.strip()[:200]]
    # e.g. "Unsupported operand": an opcode the weights-only unpickler lacks (protocol 4+ framing of a
    # plain pickle) or a corrupt byte; the file is unsafe if it names anything outside the allow-list
    try:
        streams = _pickle_streams(path)
    except Exception:  # noqa: BLE001
        return []
    allowed = _allowed_names()
    names: list[str] = []
    for data in streams:
        names += [n for n in _referenced_globals(data) if n not in allowed and n not in names]
    return names


def safe_torch_load(path: str | os.PathLike, map_location: Any = "cpu", *, what: str = "file",
                    hint: str = "") -> Any:
    """``torch.load(path, weights_only=True)`` with the allow-list of :func:`allowed_globals`.

    Raises :class:`UnsafeFileError` naming the file and what it references when it holds pickled
    code or objects beyond the allow-list, and :class:`UnreadableFileError` (``"<what> <path> is
    unreadable (...)<hint>"``) when it is truncated or corrupt. ``FileNotFoundError`` passes through.
    """
    path = Path(path)
    try:
        with torch.serialization.safe_globals(allowed_globals()), warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Detected pickle protocol")  # refused or read all the same
            return torch.load(path, map_location=map_location, weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as err:  # noqa: BLE001 -- re-raised with the file name
        refused = _refused(err, path) if isinstance(err, pickle.UnpicklingError) else []
        if refused:
            raise UnsafeFileError(
                f"refused to load {path}: it contains pickled code/objects outside the allow-list (unsafe): "
                f"{', '.join(refused[:5])}. Only tensors, numbers, strings, containers and numpy arrays are "
                "loaded; nothing from the file was run. If you trust its source, re-save it as a plain state "
                "dict (torch.save(model.state_dict(), PATH))."
            ) from None
        text = str(err).split("WeightsUnpickler error:", 1)[-1].split("Check the documentation of torch.load")[0]
        detail = " ".join(text.split())[:300] or "the file ends early"
        raise UnreadableFileError(f"{what} {path} is unreadable ({type(err).__name__}: {detail}){hint}") from err


# -- numpy state as tensors ---------------------------------------------------------------------------------------
_TAG = "__numpy__"


def to_plain(obj: Any) -> Any:
    """``obj`` with every numpy array / scalar replaced by a tagged tensor (or list, for strings).

    Dicts, lists and tuples are walked; everything else is returned as is. :func:`from_plain` undoes
    it exactly (dtype, shape, values), so a state saved this way loads with ``weights_only`` alone.
    """
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind in "US":
            return {_TAG: "strings", "data": obj.tolist(), "dtype": obj.dtype.str, "shape": list(obj.shape)}
        if obj.dtype.kind not in "biufc":
            raise TypeError(f"cannot store a numpy array of dtype {obj.dtype} as tensors")
        return {_TAG: "array", "data": torch.from_numpy(np.array(obj, copy=True, order="C"))}
    if isinstance(obj, np.generic):
        if isinstance(obj, (np.str_, np.bytes_)):
            return {_TAG: "strings", "data": obj.item(), "dtype": obj.dtype.str, "shape": None}
        return {_TAG: "scalar", "data": torch.from_numpy(np.array(obj))}
    if isinstance(obj, dict):
        return {k: to_plain(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [to_plain(v) for v in obj]
    if isinstance(obj, tuple):
        return tuple(to_plain(v) for v in obj)
    return obj


def from_plain(obj: Any) -> Any:
    """Undo :func:`to_plain` (objects without tags, e.g. numpy arrays of older files, pass through)."""
    if isinstance(obj, dict):
        kind = obj.get(_TAG)
        if kind == "array":
            return obj["data"].numpy().copy()
        if kind == "scalar":
            return obj["data"].numpy()[()]
        if kind == "strings":
            if obj["shape"] is None:
                return np.array(obj["data"], dtype=obj["dtype"])[()]
            return np.array(obj["data"], dtype=obj["dtype"]).reshape(obj["shape"])
        return {k: from_plain(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [from_plain(v) for v in obj]
    if isinstance(obj, tuple):
        return tuple(from_plain(v) for v in obj)
    return obj


# -- TorchScript archives without running their code ------------------------------------------------------------
_STORAGE_DTYPES = {
    "FloatStorage": torch.float32, "DoubleStorage": torch.float64, "HalfStorage": torch.float16,
    "BFloat16Storage": torch.bfloat16, "LongStorage": torch.int64, "IntStorage": torch.int32,
    "ShortStorage": torch.int16, "CharStorage": torch.int8, "ByteStorage": torch.uint8, "BoolStorage": torch.bool,
    "ComplexFloatStorage": torch.complex64, "ComplexDoubleStorage": torch.complex128,
}


class _ScriptObject:
    """Stands in for a scripted class (``__torch__.*``): a bag of attributes, nothing runs."""

    def __setstate__(self, state):
        if not isinstance(state, dict):
            raise pickle.UnpicklingError(f"{type(self).__name__}: a scripted object with a custom state is not "
                                         "supported")
        self.__dict__.update(state)


class _StorageType:
    def __init__(self, dtype: torch.dtype):
        self.dtype = dtype


def _rebuild_tensor(storage, storage_offset, size, stride, requires_grad=False, backward_hooks=None, metadata=None):
    if not (isinstance(storage, tuple) and len(storage) == 2 and isinstance(storage[0], torch.UntypedStorage)):
        raise pickle.UnpicklingError("a tensor without its storage record")
    data, dtype = storage
    return torch.empty((0,), dtype=dtype).set_(data, int(storage_offset), tuple(size), tuple(stride))


class _TorchScriptUnpickler(pickle.Unpickler):
    def __init__(self, data: bytes, archive: zipfile.ZipFile, prefix: str):
        super().__init__(io.BytesIO(data))
        self.archive, self.prefix = archive, prefix
        self.classes: dict[str, type] = {}

    def find_class(self, module: str, name: str):
        if module == "__torch__" or module.startswith("__torch__."):
            key = f"{module}.{name}"
            if key not in self.classes:
                self.classes[key] = type(name, (_ScriptObject,), {"__qualname__": key})
            return self.classes[key]
        if (module, name) == ("torch._utils", "_rebuild_tensor_v2"):
            return _rebuild_tensor
        if (module, name) == ("collections", "OrderedDict"):
            return collections.OrderedDict
        if module == "torch" and name in _STORAGE_DTYPES:
            return _StorageType(_STORAGE_DTYPES[name])
        raise pickle.UnpicklingError(f"Unsupported global: GLOBAL {module}.{name} was not an allowed global")

    def persistent_load(self, pid):
        if not (isinstance(pid, tuple) and len(pid) == 5 and pid[0] == "storage"
                and isinstance(pid[1], _StorageType)):
            raise pickle.UnpicklingError(f"unsupported persistent id {pid!r}")
        raw = self.archive.read(f"{self.prefix}/data/{pid[2]}")
        storage = torch.UntypedStorage.from_buffer(bytearray(raw), dtype=torch.uint8) if raw else \
            torch.UntypedStorage(0)
        return storage, pid[1].dtype


def _flatten_script_object(obj: _ScriptObject, prefix: str, out: dict, seen: set) -> None:
    seen.add(id(obj))
    for key, value in vars(obj).items():
        if isinstance(value, torch.Tensor):
            out[prefix + key] = value
        elif isinstance(value, _ScriptObject) and id(value) not in seen:
            _flatten_script_object(value, f"{prefix}{key}.", out, seen)


def read_torchscript_state_dict(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """The tensors of a TorchScript archive's module tree, keyed like ``torch.jit.load(path).state_dict()``.

    Only the archive's ``data.pkl`` is read, with an unpickler that rebuilds tensors and replaces
    each scripted class by an inert attribute holder; the archive's code is never compiled or run.
    Every tensor attribute counts (a scripted module's plain tensor attributes too). Raises
    :class:`UnsafeFileError` if the pickle names anything else and :class:`UnreadableFileError` for a
    corrupt archive.
    """
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as archive:
            names = [n for n in archive.namelist() if n.count("/") == 1 and n.endswith("/data.pkl")]
            if len(names) != 1:
                raise ValueError(f"expected one <archive>/data.pkl, found {len(names)}")
            prefix = names[0].split("/")[0]
            order = f"{prefix}/byteorder"
            if order in archive.namelist() and archive.read(order).strip() not in (b"", b"little"):
                raise ValueError(f"byte order {archive.read(order).strip().decode()!r} is not supported")
            root = _TorchScriptUnpickler(archive.read(names[0]), archive, prefix).load()
    except pickle.UnpicklingError as err:
        if "was not an allowed global" in str(err):
            name = _NAME_IN_MESSAGE.search(str(err))
            raise UnsafeFileError(
                f"refused to load {path}: it contains pickled code/objects outside the allow-list (unsafe): "
                f"{''.join(g or '' for g in name.groups()) if name else err}; nothing from the file was run."
            ) from None
        raise UnreadableFileError(f"TorchScript archive {path} is unreadable ({err})") from err
    except Exception as err:  # noqa: BLE001 -- zip errors, truncated storages, out-of-range tensors
        raise UnreadableFileError(f"TorchScript archive {path} is unreadable ({type(err).__name__}: {err})") from err
    if not isinstance(root, _ScriptObject):
        raise UnreadableFileError(f"TorchScript archive {path} holds a {type(root).__name__}, not a module")
    out: dict[str, torch.Tensor] = {}
    _flatten_script_object(root, "", out, set())
    return out
