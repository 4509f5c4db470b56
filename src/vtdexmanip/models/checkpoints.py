"""What the model checkpoint readers share: the local weight store, the format tags, weights-only reading,
finding the state dict inside a file, and the strict key / shape check with an error that names the file.

`mae_io.py` (our MAEs and the released VTDexManip files) and `vision.py` (the public backbones) build their
loaders from these pieces. Nothing here is ever downloaded.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import torch

from ..safe_load import safe_torch_load

WEIGHTS_ENV = "VTDEX_WEIGHTS_DIR"
DEFAULT_WEIGHTS_ROOT = Path("~/.cache/vtdexmanip/weights")
MAE_FORMAT = "vtdexmanip.mae/v1"
"""Format tag of our MAE checkpoints (`mae_io.save_checkpoint`)."""
VISION_FORMAT = "vtdexmanip.vision/v1"
"""Format tag of our backbone weight files (`vision.save_backbone_weights`)."""

WRAPPER_PREFIXES = ("module.", "_orig_mod.")
"""Key prefixes of DataParallel / DistributedDataParallel and `torch.compile`."""


def weights_root() -> Path:
    """Root of the local weight store: ``$VTDEX_WEIGHTS_DIR`` or ``~/.cache/vtdexmanip/weights``."""
    env = os.environ.get(WEIGHTS_ENV)
    return Path(env).expanduser() if env else DEFAULT_WEIGHTS_ROOT.expanduser()


def read_weights_file(path: str | os.PathLike, map_location: Any = "cpu") -> Any:
    """The file's contents, read weights-only (`safe_load`): pickled code or objects are refused, nothing runs."""
    return safe_torch_load(path, map_location, what="checkpoint")


def strip_wrappers(key: str) -> str:
    """``key`` without any leading wrapper prefixes (``module.``, ``_orig_mod.``, in any order)."""
    changed = True
    while changed:
        changed = False
        for prefix in WRAPPER_PREFIXES:
            if key.startswith(prefix):
                key, changed = key[len(prefix):], True
    return key


def is_state_dict(obj: Any) -> bool:
    return isinstance(obj, Mapping) and bool(obj) and all(isinstance(v, torch.Tensor) for v in obj.values())


def extract_state_dict(payload: Any, path: Path, containers: Sequence[str]) -> dict[str, torch.Tensor]:
    """The state dict inside ``payload`` (wrapper prefixes stripped): a plain one, one under the first of
    ``containers`` that holds a mapping, or the first state dict of a tuple/list (Voltron stores
    ``(model_state, optimizer_state)``). Raises ``ValueError`` naming ``path`` otherwise."""
    if is_state_dict(payload):
        return {strip_wrappers(k): v for k, v in payload.items()}
    if isinstance(payload, (tuple, list)):
        for item in payload:
            if is_state_dict(item):
                return {strip_wrappers(k): v for k, v in item.items()}
    if isinstance(payload, Mapping):
        for key in containers:
            inner = payload.get(key)
            if isinstance(inner, Mapping):
                return extract_state_dict(dict(inner), path, containers)
        found = sorted(str(k) for k in payload)[:8]
        raise ValueError(
            f"{path}: no state dict found (looked for a plain state dict or one under "
            f"{', '.join(repr(k) for k in containers)}; top-level keys: {found})"
        )
    raise ValueError(f"{path}: no state dict found (the file holds a {type(payload).__name__})")


def fmt_shape(shape: Sequence[int]) -> str:
    return str(tuple(int(s) for s in shape))


def mismatch_lines(expected: Mapping[str, torch.Tensor], state: Mapping[str, torch.Tensor], unexpected: list[str],
                   show: Callable[[str], str], limit: int = 5) -> list[str]:
    """The strict check of ``state`` against a model's ``expected`` state dict: one line each for shape
    mismatches, missing keys and ``unexpected`` (already formatted) keys, the first ``limit`` of each
    named; empty when everything fits."""
    missing = [k for k in expected if k not in state]
    shapes = [
        (k, tuple(state[k].shape), tuple(expected[k].shape))
        for k in expected
        if k in state and tuple(state[k].shape) != tuple(expected[k].shape)
    ]
    lines = []
    if shapes:
        lines.append(
            f"  {len(shapes)} shape mismatch(es), first: "
            + "; ".join(f"{show(k)} is {fmt_shape(got)} in the file, expected {fmt_shape(want)}"
                        for k, got, want in shapes[:limit])
        )
    if missing:
        lines.append(
            f"  {len(missing)} expected key(s) missing from the file, first: "
            + ", ".join(f"{k!r} {fmt_shape(expected[k].shape)}" for k in missing[:limit])
        )
    if unexpected:
        lines.append(f"  {len(unexpected)} unexpected key(s) in the file, first: " + ", ".join(unexpected[:limit]))
    return lines


def origin_namer(origin: Mapping[str, str]) -> Callable[[str], str]:
    """A key as messages show it: the file's name, with ours after it when the two differ."""
    def show(k: str) -> str:
        return f"{origin[k]!r} (ours {k!r})" if origin.get(k, k) != k else repr(k)

    return show
