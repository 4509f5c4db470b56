"""Frozen public vision backbones of the VTDexManip benchmark (facts §3, §5), built from code with random
weights and filled from local files (nothing is ever downloaded): ``resnet18`` (torchvision ResNet-18,
512), ``clip`` (CLIP ViT-B/16 image tower, 512), ``r3m`` (R3M ResNet-18, 512), ``mvp`` (MVP ViT-B/16 MAE
encoder, CLS, 768) and ``voltron`` (V-Cond ViT-S, visual mode, 196×384 patch tokens).

``build_backbone(name, weights=None | "default" | PATH, frozen=True, input_size=None)`` returns a
:class:`VisionBackbone` with ``.preprocess`` (ImageNet normalisation for every model) and
``.feature_dim``. The architectures are in `vision_backbones.py`. Loaders read the original checkpoint
formats and ours strictly (`models/checkpoints.py`); the ``_map_*`` functions translate each original
format's key names to ours.
"""

from __future__ import annotations

import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple, Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..atomic import atomic_torch_save
from ..constants import IMAGENET_MEAN, IMAGENET_STD
from ..safe_load import read_torchscript_state_dict
from .checkpoints import DEFAULT_WEIGHTS_ROOT, WEIGHTS_ENV, extract_state_dict, fmt_shape, mismatch_lines
from .checkpoints import VISION_FORMAT as CHECKPOINT_FORMAT
from .checkpoints import origin_namer, read_weights_file, weights_root
from .mae_blocks import sincos_2d
from .mae_io import map_original_state_dict
from .vision_backbones import (CLIP_MEAN, CLIP_STD, CLIPImageEncoder, ImagePreprocess, MAPBlock, R3MEncoder,
                               VoltronVCondEncoder, _mvp_vit, _pair, _resnet18_trunk, distilbert_null_language,
                               resample_pos_embed)

__all__ = [
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "CLIP_MEAN",
    "CLIP_STD",
    "WEIGHTS_ENV",
    "DEFAULT_WEIGHTS_ROOT",
    "CHECKPOINT_FORMAT",
    "weights_root",
    "ImagePreprocess",
    "resample_pos_embed",
    "R3MEncoder",
    "CLIPImageEncoder",
    "VoltronVCondEncoder",
    "MAPBlock",
    "distilbert_null_language",
    "BackboneSpec",
    "VisionBackbone",
    "BACKBONES",
    "get_backbone_spec",
    "list_backbones",
    "make_preprocess",
    "build_backbone",
    "save_backbone_weights",
]

# =====================================================================================
# Reading checkpoints
# =====================================================================================

_CONTAINER_KEYS = ("state_dict", "model_state_dict", "model", "r3m")
_fmt_shape = fmt_shape


def _is_torchscript(path: Path) -> bool:
    if not zipfile.is_zipfile(path):
        return False
    with zipfile.ZipFile(path) as zf:
        return any(n.endswith("/constants.pkl") or "/code/" in n for n in zf.namelist())


def _read_payload(path: Path) -> Any:
    """The file's contents, read without running code from it (weights-only, see ``safe_load``)."""
    if _is_torchscript(path):  # OpenAI's CLIP file: its tensors, never its code (no torch.jit.load)
        return read_torchscript_state_dict(path)
    return read_weights_file(path, "cpu")


def _extract_state_dict(payload: Any, path: Path) -> dict[str, torch.Tensor]:
    """The state dict inside ``payload``: a plain one, one under a known container key, or the first
    state dict of a tuple/list (Voltron stores ``(model_state, optimizer_state)``)."""
    return extract_state_dict(payload, path, _CONTAINER_KEYS)


def _guess_architecture(keys: Sequence[str]) -> str:
    ks = set(keys)
    if any(k.startswith("convnet.") for k in ks):
        return "an R3M ResNet"
    if any(k.startswith("visual.") for k in ks) or "class_embedding" in ks:
        return "a CLIP / open_clip image tower"
    if any(k.startswith(("patch2embed.", "encoder_blocks.", "patch_embed.weight")) for k in ks):
        return "a Voltron-style (RMSNorm/SwishGLU) ViT"
    if "cls_token" in ks and any(k.startswith("blocks.") for k in ks):
        return "a timm / MAE ViT"
    if "layer1.0.conv3.weight" in ks:
        return "a bottleneck ResNet (e.g. ResNet-50)"
    if "layer1.0.conv1.weight" in ks:
        return "a torchvision basic-block ResNet"
    return "an unrecognised"


class _Mapped(NamedTuple):
    state: dict[str, torch.Tensor]  # our key -> tensor
    origin: dict[str, str]  # our key -> key in the file (for messages)
    unexpected: list[tuple[str, tuple[int, ...]]]  # file keys no rule accepts


def _strict_check(
    spec: "BackboneSpec", encoder: nn.Module, mapped: _Mapped, path: Path, limit: int = 5
) -> dict[str, torch.Tensor]:
    """Validate ``mapped`` against ``encoder``'s state dict; returns the state to load (BatchNorm
    counters filled in where the file has none) or raises ``ValueError``."""
    expected = encoder.state_dict()
    state, origin = dict(mapped.state), mapped.origin
    show = origin_namer(origin)
    for k in expected:
        if k.endswith("num_batches_tracked") and k not in state:
            state[k] = torch.zeros_like(expected[k])
    unexpected = [f"{show(k)} {_fmt_shape(v.shape)}" for k, v in state.items() if k not in expected]
    unexpected += [f"{k!r} {_fmt_shape(s)}" for k, s in mapped.unexpected]
    problems = mismatch_lines(expected, state, unexpected, show, limit)
    if not problems:
        return state
    lines = [f"Checkpoint {path} does not match backbone {spec.name!r} ({spec.title}):", *problems]
    file_keys = [origin.get(k, k) for k in mapped.state] + [k for k, _ in mapped.unexpected]
    lines.append(
        f"  The file looks like {_guess_architecture(file_keys)} checkpoint; expected {spec.title} "
        f"({spec.original_format})."
    )
    raise ValueError("\n".join(lines))


def _passthrough(state: Mapping[str, torch.Tensor], drop: Callable[[str], bool]) -> _Mapped:
    kept = {k: v for k, v in state.items() if not drop(k)}
    return _Mapped(kept, {}, [])


def _map_resnet18(state: dict[str, torch.Tensor], path: Path, encoder: nn.Module) -> _Mapped:
    return _passthrough(state, lambda k: k in ("fc.weight", "fc.bias"))


def _map_r3m(state: dict[str, torch.Tensor], path: Path, encoder: nn.Module) -> _Mapped:
    return _passthrough(state, lambda k: k.startswith(("lang_enc.", "lang_rew.", "convnet.fc.")))


def _map_clip(state: dict[str, torch.Tensor], path: Path, encoder: nn.Module) -> _Mapped:
    if any(k.startswith("visual.") for k in state):
        return _passthrough(state, lambda k: not k.startswith("visual."))
    # a bare image-tower state dict (open_clip ``model.visual.state_dict()``)
    return _Mapped({f"visual.{k}": v for k, v in state.items()}, {f"visual.{k}": k for k in state}, [])


def _map_mvp(state: dict[str, torch.Tensor], path: Path, encoder: nn.Module) -> _Mapped:
    return _passthrough(state, lambda k: k == "mask_token" or k.startswith("decoder_"))


_VOLTRON_DROPPED_MAPPED = ("decoder_blocks.", "decoder_norm.", "dec_proj_img.", "img_head.")
_VOLTRON_LANGUAGE = ("lang2encoder.weight", "lang2encoder.bias", "lang_token")


def _map_voltron(state: dict[str, torch.Tensor], path: Path, encoder: nn.Module) -> _Mapped:
    original = any(k.startswith(("patch2embed.", "lm.")) or k == "encoder_pe" for k in state) or any(
        ".pre_norm_attn.g" in k for k in state
    )
    if not original:
        return _Mapped(dict(state), {}, [])
    lm = {k[3:]: v for k, v in state.items() if k.startswith("lm.")}
    lang = {k: state[k] for k in _VOLTRON_LANGUAGE if k in state}
    rest = {k: v for k, v in state.items() if not k.startswith("lm.") and k not in _VOLTRON_LANGUAGE}
    mapped, origin, fixed, unknown = map_original_state_dict(rest)
    unexpected = [(k, tuple(rest[k].shape)) for k in unknown]
    for k in list(mapped):
        if k == "mask_token" or k.startswith(_VOLTRON_DROPPED_MAPPED):
            del mapped[k], origin[k]
    dim = encoder.dim
    problems: list[str] = []
    # fixed sin-cos table of the 224 model (no CLS row): check, then drop
    if "encoder_pe" in fixed:
        want = sincos_2d(dim, 224 // encoder.patch_size)[None]
        got = fixed["encoder_pe"].float()
        if tuple(got.shape) != tuple(want.shape):
            problems.append(f"'encoder_pe' is {_fmt_shape(got.shape)} in the file, expected {_fmt_shape(want.shape)}")
        elif not torch.allclose(got, want, atol=1e-4, rtol=0):
            problems.append("stored 'encoder_pe' differs from the 2-D sin-cos table we compute")
    for k in ("encoder_pe_tac", "decoder_pe_tac"):
        if k in fixed:
            unexpected.append((k, tuple(fixed[k].shape)))
    # the constant language context of visual mode
    need = {"lang2encoder.weight": None, "lang2encoder.bias": (dim,), "lang_token": (1, 1, dim)}
    absent = [k for k in need if k not in lang] + ([] if lm else ["lm.* (the frozen DistilBERT)"])
    if absent:
        problems.append(
            "Voltron's visual mode needs the language parts of the checkpoint to build its constant "
            f"20-token language context; missing: {', '.join(absent)}"
        )
    else:
        try:
            hidden = distilbert_null_language(lm)
        except KeyError as err:
            problems.append(f"'lm.*' entries are not a DistilBERT: {err.args[0]}")
        else:
            w, b, tok = lang["lang2encoder.weight"], lang["lang2encoder.bias"], lang["lang_token"]
            if tuple(w.shape) != (dim, hidden.shape[1]) or tuple(b.shape) != (dim,) or tuple(tok.shape) != (1, 1, dim):
                problems.append(
                    f"language projection shapes: 'lang2encoder.weight' {_fmt_shape(w.shape)}, "
                    f"'lang2encoder.bias' {_fmt_shape(b.shape)}, 'lang_token' {_fmt_shape(tok.shape)}; expected "
                    f"({dim}, {hidden.shape[1]}), ({dim},), (1, 1, {dim})"
                )
            else:
                ctx = F.linear(hidden, w.float(), b.float()) + tok.float()[0]
                mapped["lang_context"] = ctx[None]
                origin["lang_context"] = "lm.* + lang2encoder + lang_token"
    if problems:
        head = f"Checkpoint {path} does not match backbone 'voltron' (Voltron V-Cond ViT-S):"
        raise ValueError("\n  ".join([head, *problems]))
    return _Mapped(mapped, origin, unexpected)


# =====================================================================================
# Registry
# =====================================================================================


@dataclass(frozen=True)
class BackboneSpec:
    """One public vision backbone: architecture, feature size, preprocessing and weight file."""

    name: str
    title: str
    feature_dim: int
    builder: Callable[[tuple[int, int]], nn.Module] = field(repr=False)
    mapper: Callable[[dict[str, torch.Tensor], Path, nn.Module], _Mapped] = field(repr=False)
    weights_file: str
    url: str
    original_format: str
    input_size: int = 224
    patch_size: int | None = None  # ViTs: input sides must be multiples of it
    tokens: bool = False  # features are patch tokens (N×feature_dim) rather than one vector
    mean: tuple[float, float, float] | None = IMAGENET_MEAN
    std: tuple[float, float, float] | None = IMAGENET_STD
    scale_255: bool = False
    alt_files: tuple[str, ...] = ()

    # ----- files -----------------------------------------------------------------------

    def weights_dir(self, root: str | os.PathLike | None = None) -> Path:
        return (Path(root).expanduser() if root is not None else weights_root()) / self.name

    def default_weights_path(self, root: str | os.PathLike | None = None) -> Path:
        """The first existing of ``<root>/<name>/<weights_file>`` and the alternative names, else the
        primary path (which does not exist)."""
        folder = self.weights_dir(root)
        for fname in (self.weights_file, *self.alt_files):
            if (folder / fname).is_file():
                return folder / fname
        return folder / self.weights_file

    def weights_present(self, root: str | os.PathLike | None = None) -> bool:
        return self.default_weights_path(root).is_file()

    def missing_weights_error(self, path: Path) -> FileNotFoundError:
        primary = self.weights_dir() / self.weights_file
        return FileNotFoundError(
            f"No weights for backbone {self.name!r} ({self.title}) at '{path}'. Put {self.weights_file} at "
            f"{DEFAULT_WEIGHTS_ROOT}/{self.name}/{self.weights_file} (here: {primary}; set {WEIGHTS_ENV} to "
            f"change the root) or pass --weights PATH. It is published at {self.url} "
            f"(nothing is downloaded automatically)."
        )

    def resolve_weights(self, weights: str | os.PathLike | bool) -> Path:
        """``True``/``"default"`` -> the default local file; a directory -> the expected file in it;
        otherwise the path itself. Raises ``FileNotFoundError`` when nothing is there."""
        if weights is True or (isinstance(weights, str) and weights in ("default", "auto")):
            path = self.default_weights_path()
        else:
            path = Path(weights).expanduser()
            if path.is_dir():
                for fname in (self.weights_file, *self.alt_files):
                    if (path / fname).is_file():
                        return path / fname
                path = path / self.weights_file
        if not path.is_file():
            raise self.missing_weights_error(path)
        return path

    # ----- building and loading ----------------------------------------------------------

    def check_input_size(self, input_size: int | Sequence[int] | None) -> tuple[int, int]:
        size = _pair(input_size if input_size is not None else self.input_size)
        if min(size) < 32:
            raise ValueError(f"{self.name}: input size {size} is too small (at least 32 pixels)")
        if self.patch_size and (size[0] % self.patch_size or size[1] % self.patch_size):
            raise ValueError(f"{self.name}: input size {size} must be a multiple of the patch size {self.patch_size}")
        return size

    def feature_shape(self, input_size: int | Sequence[int] | None = None) -> tuple[int, ...]:
        h, w = self.check_input_size(input_size)
        if self.tokens:
            return ((h // self.patch_size) * (w // self.patch_size), self.feature_dim)
        return (self.feature_dim,)

    def read_state_dict(
        self, path: str | os.PathLike, encoder: nn.Module
    ) -> dict[str, torch.Tensor]:
        """Read ``path`` (original or our format), map it to ``encoder``'s key names and check it
        strictly against ``encoder``. Returns the state dict to load."""
        path = Path(path).expanduser()
        if not path.is_file():
            raise self.missing_weights_error(path)
        payload = _read_payload(path)
        if isinstance(payload, Mapping) and payload.get("format") == CHECKPOINT_FORMAT:
            if payload.get("name") != self.name:
                raise ValueError(f"{path} holds weights of backbone {payload.get('name')!r}, not {self.name!r}")
        state = _extract_state_dict(payload, path)
        return _strict_check(self, encoder, self.mapper(state, path, encoder), path)

    def build(self, **kwargs: Any) -> "VisionBackbone":
        return build_backbone(self.name, **kwargs)

    def load(self, path: str | os.PathLike, **kwargs: Any) -> "VisionBackbone":
        """Build this backbone and fill it from ``path`` (original format or ours)."""
        return build_backbone(self.name, weights=path, **kwargs)


def _build_voltron(size: tuple[int, int]) -> nn.Module:
    return VoltronVCondEncoder(img_size=size)


BACKBONES: dict[str, BackboneSpec] = {
    spec.name: spec
    for spec in (
        BackboneSpec(
            name="resnet18",
            title="torchvision ResNet-18 trunk, fc removed, 512-d",
            feature_dim=512,
            builder=lambda size: _resnet18_trunk(),
            mapper=_map_resnet18,
            weights_file="resnet18-5c106cde.pth",
            alt_files=("resnet18-f37072fd.pth",),
            url="https://download.pytorch.org/models/resnet18-5c106cde.pth "
            "(or the newer https://download.pytorch.org/models/resnet18-f37072fd.pth)",
            original_format="torchvision plain state dict; fc.* dropped",
        ),
        BackboneSpec(
            name="clip",
            title="CLIP ViT-B/16 image tower (open_clip, QuickGELU), 512-d",
            feature_dim=512,
            builder=lambda size: CLIPImageEncoder(),
            mapper=_map_clip,
            weights_file="ViT-B-16.pt",
            url="https://openaipublic.azureedge.net/clip/models/"
            "5806e77cd80f8b59890b7e101eabd078d9fb84e6937f9e85e4ecb61988df416f/ViT-B-16.pt",
            original_format="OpenAI TorchScript archive or open_clip state dict; visual.* kept",
            patch_size=16,
        ),
        BackboneSpec(
            name="r3m",
            title="R3M ResNet-18 (input 0-255, ImageNet-normalised inside), 512-d",
            feature_dim=512,
            builder=lambda size: R3MEncoder(),
            mapper=_map_r3m,
            weights_file="model.pt",
            alt_files=("r3m_18/model.pt",),
            url="https://github.com/facebookresearch/r3m (load_r3m('resnet18') fetches r3m_18/model.pt)",
            original_format="{'r3m': state dict} with module.convnet.* keys; language parts dropped",
            mean=None,
            std=None,
            scale_255=True,
        ),
        BackboneSpec(
            name="mvp",
            title="MVP ViT-B/16 MAE encoder (timm vit_base_patch16_224), CLS 768-d",
            feature_dim=768,
            builder=lambda size: _mvp_vit(),
            mapper=_map_mvp,
            weights_file="mae_pretrain_egosoup_vit_base.pth",
            url="https://github.com/ir413/mvp (model 'vitb-mae-egosoup', file mae_pretrain_egosoup_vit_base.pth)",
            original_format="{'model': MAE state dict}; decoder_* and mask_token dropped",
            patch_size=16,
        ),
        BackboneSpec(
            name="voltron",
            title="Voltron V-Cond ViT-S visual mode, 196×384 patch tokens at 224",
            feature_dim=384,
            builder=_build_voltron,
            mapper=_map_voltron,
            weights_file="v-cond+vit-small+sth-sth+epoch-400.pt",
            alt_files=("v-cond.pt",),
            url="https://github.com/siddk/voltron-robotics (model 'v-cond'; "
            "https://drive.google.com/uc?id=12g5QckQSMKqrfr4lFY3UPdy7oLw4APpG)",
            original_format="(state dict, optimizer) or {'model': state dict} with Voltron V-Cond keys incl. lm.*",
            patch_size=16,
            tokens=True,
        ),
    )
}


def get_backbone_spec(name: str) -> BackboneSpec:
    key = str(name).lower().replace("-", "_")
    if key not in BACKBONES:
        raise ValueError(f"unknown vision backbone {name!r}; available: {', '.join(BACKBONES)}")
    return BACKBONES[key]


def list_backbones(root: str | os.PathLike | None = None) -> list[dict[str, Any]]:
    """One row per backbone: name, title, feature_dim, feature_shape (at 224), input_size,
    weights_file, weights_path (local), present (whether that file exists) and url."""
    rows = []
    for spec in BACKBONES.values():
        path = spec.default_weights_path(root)
        rows.append(
            {
                "name": spec.name,
                "title": spec.title,
                "feature_dim": spec.feature_dim,
                "feature_shape": spec.feature_shape(),
                "input_size": spec.input_size,
                "weights_file": spec.weights_file,
                "weights_path": str(path),
                "present": path.is_file(),
                "url": spec.url,
            }
        )
    return rows


# =====================================================================================
# The backbone module
# =====================================================================================


class VisionBackbone(nn.Module):
    """``forward(images) = encoder(preprocess(images))``.

    ``images``: ``uint8`` ``N×H×W×3`` or ``N×3×H×W`` (see :class:`ImagePreprocess`). Output
    ``N×feature_dim``, or ``N×tokens×feature_dim`` for Voltron. When ``frozen``, parameters have
    ``requires_grad=False``, the encoder runs under ``torch.no_grad`` and stays in eval mode even
    after ``.train()``.
    """

    def __init__(
        self, spec: BackboneSpec, encoder: nn.Module, preprocess: ImagePreprocess, frozen: bool = True
    ) -> None:
        super().__init__()
        self.spec = spec
        self.name = spec.name
        self.feature_dim = spec.feature_dim
        self.input_size = preprocess.size
        self.feature_shape = spec.feature_shape(self.input_size)
        self.preprocess = preprocess
        self.encoder = encoder
        self.weights_path: str | None = None
        self.frozen = False
        if frozen:
            self.freeze()

    def freeze(self) -> "VisionBackbone":
        self.frozen = True
        self.encoder.requires_grad_(False)
        self.encoder.eval()
        return self

    def train(self, mode: bool = True) -> "VisionBackbone":
        super().train(mode)
        if self.frozen:
            self.encoder.eval()
        return self

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """Run the encoder on already preprocessed float images."""
        if self.frozen:
            with torch.no_grad():
                return self.encoder(x)
        return self.encoder(x)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.encode(self.preprocess(images))

    def load_weights(self, path: str | os.PathLike | bool) -> "VisionBackbone":
        """Fill the encoder from ``path`` (original format or ours; ``"default"`` = the local store)."""
        file = self.spec.resolve_weights(path)
        state = self.spec.read_state_dict(file, self.encoder)
        self.encoder.load_state_dict(state, strict=True)
        self.weights_path = str(file)
        return self

    def extra_repr(self) -> str:
        return f"name={self.name!r}, feature_shape={self.feature_shape}, frozen={self.frozen}"


def make_preprocess(
    spec: BackboneSpec | str, input_size: int | Sequence[int] | None = None, clip_norm: bool = False
) -> ImagePreprocess:
    """The :class:`ImagePreprocess` of a backbone: ImageNet statistics (the benchmark's choice for
    every model, CLIP included), CLIP's own with ``clip_norm=True`` (CLIP only), 0-255 for R3M."""
    spec = get_backbone_spec(spec) if isinstance(spec, str) else spec
    if clip_norm and spec.name != "clip":
        raise ValueError("clip_norm applies to the 'clip' backbone only")
    mean, std = (CLIP_MEAN, CLIP_STD) if clip_norm else (spec.mean, spec.std)
    return ImagePreprocess(mean, std, spec.check_input_size(input_size), scale_255=spec.scale_255)


def build_backbone(
    name: str,
    weights: str | os.PathLike | bool | None = None,
    frozen: bool = True,
    input_size: int | Sequence[int] | None = None,
    *,
    clip_norm: bool = False,
) -> VisionBackbone:
    """Build a registered backbone.

    ``weights``: ``None`` keeps the random initialisation; ``"default"`` (or ``True``) reads
    ``$VTDEX_WEIGHTS_DIR/<name>/<file>``; a path reads that file (a directory: the expected file in
    it). The file is checked for existence before the model is built. ``input_size`` defaults to
    224 (ViTs: a multiple of 16). ``clip_norm=True`` (CLIP only) uses CLIP's mean/std instead of the
    benchmark's ImageNet statistics.
    """
    spec = get_backbone_spec(name)
    size = spec.check_input_size(input_size)
    file = spec.resolve_weights(weights) if weights is not None and weights is not False else None
    preprocess = make_preprocess(spec, size, clip_norm=clip_norm)
    backbone = VisionBackbone(spec, spec.builder(size), preprocess, frozen=frozen)
    if file is not None:
        backbone.load_weights(file)
    return backbone


def save_backbone_weights(backbone: VisionBackbone, path: str | os.PathLike) -> Path:
    """Write ``{"format", "name", "state_dict"}`` (our format) atomically; returns the path."""
    path = Path(path).expanduser()
    payload = {
        "format": CHECKPOINT_FORMAT,
        "name": backbone.name,
        "state_dict": {k: v.detach().cpu() for k, v in backbone.encoder.state_dict().items()},
    }
    atomic_torch_save(payload, path)
    return path
