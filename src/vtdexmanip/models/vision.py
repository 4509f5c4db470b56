"""Frozen public vision backbones of the VTDexManip benchmark (facts §3, §5), built from code with random
weights and filled from local files (nothing is ever downloaded): ``resnet18`` (torchvision ResNet-18,
512), ``clip`` (CLIP ViT-B/16 image tower, 512), ``r3m`` (R3M ResNet-18, 512), ``mvp`` (MVP ViT-B/16 MAE
encoder, CLS, 768) and ``voltron`` (V-Cond ViT-S, visual mode, 196×384 patch tokens).

``build_backbone(name, weights=None | "default" | PATH, frozen=True, input_size=None)`` returns a
:class:`VisionBackbone` with ``.preprocess`` (ImageNet normalisation for every model) and
``.feature_dim``. Loaders read the original checkpoint formats and ours strictly (`models/checkpoints.py`);
the ``_map_*`` functions translate each original format's key names to ours.
"""

from __future__ import annotations

from ..atomic import atomic_torch_save
from ..constants import IMAGENET_MEAN, IMAGENET_STD
from ..safe_load import read_torchscript_state_dict

import math
import os
import re
import warnings
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple, Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from .checkpoints import DEFAULT_WEIGHTS_ROOT, WEIGHTS_ENV, extract_state_dict, fmt_shape, mismatch_lines
from .checkpoints import VISION_FORMAT as CHECKPOINT_FORMAT
from .checkpoints import origin_namer, read_weights_file, weights_root
from .vt_mae import Block, RMSNorm, SwishGLU, map_original_state_dict, sincos_2d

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

CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)


# Tokens of Voltron's "no language" input (distilbert-base-uncased ids, max length 20).
_VOLTRON_N_LANG = 20
_DISTILBERT_CLS_ID = 101
_DISTILBERT_PAD_ID = 0


def _pair(size: int | Sequence[int]) -> tuple[int, int]:
    if isinstance(size, int):
        return size, size
    h, w = size
    return int(h), int(w)


# =====================================================================================
# Preprocessing
# =====================================================================================


class ImagePreprocess(nn.Module):
    """Batched image preprocessing: ``uint8`` images -> normalised float ``N×3×H×W``.

    Accepts ``N×H×W×3`` (channels last, as rendered) or ``N×3×H×W`` tensors, or a single image
    without the batch dimension. ``uint8`` values (or floats already in 0-255) are converted to
    float32, resized with antialiased bilinear interpolation only when ``H×W`` differs from
    ``input_size``, then mapped to ``(x·s - mean) / std`` with ``s = 1/255`` (``scale_255=False``) or
    ``s = 1`` (``scale_255=True``: values stay in 0-255, e.g. for R3M). ``mean=None`` skips the
    normalisation. Everything runs as whole-batch tensor ops on the device of the module.
    """

    def __init__(
        self,
        mean: Sequence[float] | None = IMAGENET_MEAN,
        std: Sequence[float] | None = IMAGENET_STD,
        input_size: int | Sequence[int] = 224,
        scale_255: bool = False,
    ) -> None:
        super().__init__()
        if (mean is None) != (std is None):
            raise ValueError("give both mean and std, or neither")
        self.size = _pair(input_size)
        self.scale_255 = bool(scale_255)
        self.mean = None if mean is None else tuple(float(m) for m in mean)
        self.std = None if std is None else tuple(float(s) for s in std)
        m = torch.tensor(self.mean or (0.0, 0.0, 0.0), dtype=torch.float64)
        s = torch.tensor(self.std or (1.0, 1.0, 1.0), dtype=torch.float64)
        if len(m) != 3 or len(s) != 3 or bool((s <= 0).any()):
            raise ValueError(f"mean/std must be 3 values with std > 0, got {mean} / {std}")
        scale = 1.0 if scale_255 else 1.0 / 255.0
        # one fused affine map per channel: x * gain + offset
        self.register_buffer("gain", (scale / s).float().view(1, 3, 1, 1), persistent=False)
        self.register_buffer("offset", (-m / s).float().view(1, 3, 1, 1), persistent=False)
        self._identity = mean is None

    def _to_nchw(self, images: torch.Tensor) -> torch.Tensor:
        x = images
        if x.ndim == 3:
            x = x.unsqueeze(0)
        if x.ndim != 4:
            raise ValueError(f"expected images N×H×W×3 or N×3×H×W, got shape {tuple(images.shape)}")
        if x.shape[-1] == 3 and x.shape[1] != 3:
            return x.permute(0, 3, 1, 2)
        if x.shape[1] == 3:
            return x
        if x.shape[-1] == 3:  # 3×3-pixel images; channels last is the observation layout
            return x.permute(0, 3, 1, 2)
        raise ValueError(f"expected 3 colour channels first or last, got shape {tuple(images.shape)}")

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        if images.dtype == torch.bool or images.is_complex():
            raise TypeError(f"images must be uint8 or 0-255 floats, got {images.dtype}")
        x = self._to_nchw(images).to(self.gain.device, non_blocking=True)
        x = x.to(dtype=torch.float32, memory_format=torch.contiguous_format)
        if tuple(x.shape[-2:]) != self.size:
            x = F.interpolate(x, size=self.size, mode="bilinear", align_corners=False, antialias=True)
        if self._identity and self.scale_255:
            return x
        return torch.addcmul(self.offset, x, self.gain)

    def extra_repr(self) -> str:
        norm = "none" if self._identity else f"mean={self.mean}, std={self.std}"
        return f"input_size={self.size}, scale_255={self.scale_255}, normalise={norm}"


# =====================================================================================
# Position embeddings for smaller grids
# =====================================================================================


def resample_pos_embed(
    pos_embed: torch.Tensor, new_grid: Sequence[int], old_grid: Sequence[int], n_prefix: int = 1
) -> torch.Tensor:
    """Bicubic (antialiased) resampling of a learned ``1×(n_prefix + gh·gw)×C`` position table.

    Prefix rows (CLS) are kept as they are; the grid rows are treated as a ``gh×gw`` image.
    """
    (nh, nw), (oh, ow) = _pair(tuple(new_grid)), _pair(tuple(old_grid))
    if (nh, nw) == (oh, ow):
        return pos_embed
    squeeze = pos_embed.ndim == 2
    pe = pos_embed[None] if squeeze else pos_embed
    prefix, grid = pe[:, :n_prefix], pe[:, n_prefix:]
    if grid.shape[1] != oh * ow:
        raise ValueError(f"position table has {grid.shape[1]} grid rows, expected {oh}×{ow}")
    c = grid.shape[-1]
    img = grid.reshape(pe.shape[0], oh, ow, c).permute(0, 3, 1, 2).float()
    img = F.interpolate(img, size=(nh, nw), mode="bicubic", align_corners=False, antialias=True)
    grid = img.permute(0, 2, 3, 1).reshape(pe.shape[0], nh * nw, c).to(pe.dtype)
    out = torch.cat([prefix, grid], dim=1)
    return out[0] if squeeze else out


# =====================================================================================
# Encoders (normalised float N×3×H×W -> features)
# =====================================================================================


def _resnet18_trunk() -> nn.Module:
    import torchvision

    net = torchvision.models.resnet18(weights=None)
    net.fc = nn.Identity()
    return net


class R3MEncoder(nn.Module):
    """R3M's ResNet-18: takes float pixels in 0-255, applies ``/255`` and ImageNet normalisation
    inside (as ``R3M.forward`` does), returns the 512-d pooled trunk output."""

    def __init__(self) -> None:
        super().__init__()
        self.convnet = _resnet18_trunk()
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.convnet((x / 255.0 - self.mean) / self.std)


class CLIPImageEncoder(nn.Module):
    """open_clip's ViT-B/16 image tower (``encode_image`` without normalisation): 512-d.

    The weights keep the 224-pixel position table; other multiples of the patch size use a bicubic
    resampling of it, applied functionally per call so the stored parameter never changes.
    """

    def __init__(self, model_name: str = "ViT-B-16", quick_gelu: bool = True) -> None:
        super().__init__()
        import open_clip

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            full = open_clip.create_model(model_name, pretrained=None, force_quick_gelu=quick_gelu)
        self.visual = full.visual
        del full
        self.patch_size = _pair(self.visual.conv1.kernel_size)
        self.native_grid = _pair(tuple(self.visual.grid_size))
        self.output_dim = int(self.visual.output_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        grid = (x.shape[-2] // self.patch_size[0], x.shape[-1] // self.patch_size[1])
        if grid == self.native_grid:
            return self.visual(x)
        pe = resample_pos_embed(self.visual.positional_embedding, grid, self.native_grid, n_prefix=1)
        return torch.func.functional_call(self.visual, {"positional_embedding": pe}, (x,))


def _mvp_vit() -> nn.Module:
    import timm

    # dynamic_img_size: the 14×14 table is kept and bicubically resampled for other input sizes
    return timm.create_model("vit_base_patch16_224", pretrained=False, num_classes=0, dynamic_img_size=True)


def _vcond_block(block: Block, x: torch.Tensor, n_live: int) -> torch.Tensor:
    """One :class:`~vtdexmanip.models.vt_mae.Block` with Voltron's query-row mask.

    Queries ``>= n_live`` (language padding) get uniform attention over all positions, which is
    what filling their score rows with the dtype minimum does; keys are never masked.
    """
    b, n, c = x.shape
    if n_live >= n:
        return block(x)
    attn = block.attn
    heads = attn.n_heads
    qkv = attn.qkv(block.attn_norm(x)).reshape(b, n, 3, heads, c // heads).permute(2, 0, 3, 1, 4)
    q, k, v = qkv.unbind(0)
    live = F.scaled_dot_product_attention(q[:, :, :n_live], k, v)
    padded = v.mean(dim=2, keepdim=True).expand(-1, -1, n - n_live, -1).to(live.dtype)
    out = torch.cat([live, padded], dim=2).transpose(1, 2).reshape(b, n, c)
    x = x + block.attn_scale(attn.proj(out))
    return x + block.mlp_scale(block.mlp(block.mlp_norm(x)))


class VoltronVCondEncoder(nn.Module):
    """Voltron V-Cond ViT-S in visual mode: ``N×3×H×W`` -> patch tokens ``N×(H/16·W/16)×384``.

    Patch conv (16×16) + fixed 2-D sin-cos position embedding + ``img_token``; the constant
    20-token language context (see the module docstring) is appended; 12 pre-RMSNorm blocks with
    SwishGLU and LayerScale (:class:`~vtdexmanip.models.vt_mae.Block`), final RMSNorm; the image
    positions are returned.
    """

    def __init__(
        self,
        img_size: int | Sequence[int] = 224,
        patch_size: int = 16,
        dim: int = 384,
        depth: int = 12,
        n_heads: int = 6,
        mlp_ratio: float = 4.0,
        n_lang_tokens: int = _VOLTRON_N_LANG,
    ) -> None:
        super().__init__()
        h, w = _pair(img_size)
        if h % patch_size or w % patch_size:
            raise ValueError(f"input size {h}×{w} is not a multiple of the patch size {patch_size}")
        self.patch_size, self.dim, self.embed_dim, self.n_heads = patch_size, dim, dim, n_heads
        self.grid = (h // patch_size, w // patch_size)
        self.patch_embed = nn.Conv2d(3, dim, kernel_size=patch_size, stride=patch_size)
        self.img_token = nn.Parameter(torch.zeros(1, 1, dim))
        self.encoder_blocks = nn.ModuleList(Block(dim, n_heads, mlp_ratio) for _ in range(depth))
        self.encoder_norm = RMSNorm(dim)
        self.register_buffer("lang_context", torch.zeros(1, n_lang_tokens, dim))
        self.register_buffer("pos_embed", sincos_2d(dim, self.grid)[None], persistent=False)
        self._init_weights()

    def _init_weights(self) -> None:
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
        w = self.patch_embed.weight
        nn.init.xavier_uniform_(w.data.view(w.shape[0], -1))
        nn.init.zeros_(self.patch_embed.bias)
        nn.init.normal_(self.img_token, std=0.02)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        grid = (x.shape[-2] // self.patch_size, x.shape[-1] // self.patch_size)
        pe = self.pos_embed if grid == self.grid else sincos_2d(self.dim, grid)[None].to(self.pos_embed.device)
        tokens = self.patch_embed(x).flatten(2).transpose(1, 2) + pe + self.img_token
        n_img = tokens.shape[1]
        ctx = self.lang_context.expand(x.shape[0], -1, -1).to(tokens.dtype)
        h = torch.cat([tokens, ctx], dim=1)
        n_live = n_img + min(1, ctx.shape[1])  # image patches + the language [CLS] position
        for block in self.encoder_blocks:
            h = _vcond_block(block, h, n_live)
        return self.encoder_norm(h[:, :n_img])


# =====================================================================================
# MAP pooling (trainable, used on top of Voltron's patch tokens)
# =====================================================================================


class _PoolingAttention(nn.Module):
    """Cross-attention from learned latents to a token set; q and kv without bias."""

    def __init__(self, dim: int, n_heads: int) -> None:
        super().__init__()
        if dim % n_heads:
            raise ValueError(f"dim {dim} is not divisible by {n_heads} heads")
        self.n_heads = n_heads
        self.q = nn.Linear(dim, dim, bias=False)
        self.kv = nn.Linear(dim, 2 * dim, bias=False)
        self.proj = nn.Linear(dim, dim)

    def forward(self, latents: torch.Tensor, tokens: torch.Tensor) -> torch.Tensor:
        b, k, c = latents.shape
        n = tokens.shape[1]
        hd = c // self.n_heads
        q = self.q(latents).reshape(b, k, self.n_heads, hd).transpose(1, 2)
        kv = self.kv(tokens).reshape(b, n, 2, self.n_heads, hd).permute(2, 0, 3, 1, 4)
        out = F.scaled_dot_product_attention(q, kv[0], kv[1])
        return self.proj(out.transpose(1, 2).reshape(b, k, c))


class MAPBlock(nn.Module):
    """Multi-head attention pooling of a token set into ``n_latents`` vectors (Set-Transformer style).

    As the benchmark's Voltron head (facts §5): learned latents (N(0, 0.02)), an input projection
    ``Linear(dim, dim)``, cross-attention with ``2·n_heads`` heads (12 for ViT-S), post-norm
    residuals ``lat = norm(lat + attn)``, ``lat = norm(lat + SwishGLU-MLP)`` with RMSNorm, hidden
    ``mlp_ratio·dim``. ``B×N×dim -> B×dim`` for one latent (``B×K×dim`` otherwise). Trainable.
    """

    def __init__(self, dim: int = 384, n_heads: int = 6, mlp_ratio: float = 4.0, n_latents: int = 1) -> None:
        super().__init__()
        self.dim, self.n_latents = dim, n_latents
        self.n_heads = 2 * n_heads
        self.latents = nn.Parameter(torch.randn(n_latents, dim) * 0.02)
        self.projection = nn.Linear(dim, dim)
        self.attn_norm = RMSNorm(dim)
        self.attn = _PoolingAttention(dim, self.n_heads)
        self.mlp_norm = RMSNorm(dim)
        self.mlp = SwishGLU(dim, int(mlp_ratio * dim))

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        if tokens.ndim != 3 or tokens.shape[-1] != self.dim:
            raise ValueError(f"MAPBlock expects B×N×{self.dim} tokens, got {tuple(tokens.shape)}")
        lat = self.latents.unsqueeze(0).expand(tokens.shape[0], -1, -1).to(tokens.dtype)
        lat = self.attn_norm(lat + self.attn(lat, self.projection(tokens)))
        lat = self.mlp_norm(lat + self.mlp(lat))
        return lat[:, 0] if self.n_latents == 1 else lat


# =====================================================================================
# DistilBERT forward for Voltron's constant "no language" context
# =====================================================================================


def _distilbert_keys(n_layers: int) -> list[str]:
    keys = [
        "embeddings.word_embeddings.weight",
        "embeddings.position_embeddings.weight",
        "embeddings.LayerNorm.weight",
        "embeddings.LayerNorm.bias",
    ]
    for i in range(n_layers):
        p = f"transformer.layer.{i}."
        for lin in ("q_lin", "k_lin", "v_lin", "out_lin"):
            keys += [f"{p}attention.{lin}.weight", f"{p}attention.{lin}.bias"]
        for lin in ("lin1", "lin2"):
            keys += [f"{p}ffn.{lin}.weight", f"{p}ffn.{lin}.bias"]
        for ln in ("sa_layer_norm", "output_layer_norm"):
            keys += [f"{p}{ln}.weight", f"{p}{ln}.bias"]
    return keys


def distilbert_null_language(
    lm: Mapping[str, torch.Tensor],
    n_tokens: int = _VOLTRON_N_LANG,
    cls_id: int = _DISTILBERT_CLS_ID,
    pad_id: int = _DISTILBERT_PAD_ID,
    n_heads: int | None = None,
) -> torch.Tensor:
    """``last_hidden_state`` of a DistilBERT (state dict without the ``lm.`` prefix) for the input
    ``[cls_id, pad_id × (n_tokens-1)]`` with attention mask ``[1, 0, ...]``: ``n_tokens×dim``.

    Post-LayerNorm layers (eps 1e-12), exact GELU, keys masked where the mask is 0. The head count
    defaults to ``dim // 64`` (12 for distilbert-base). Raises ``KeyError`` listing missing or
    unknown entries.
    """
    layer_ids = {int(m.group(1)) for k in lm if (m := re.match(r"transformer\.layer\.(\d+)\.", k))}
    n_layers = max(layer_ids) + 1 if layer_ids else 0
    expected = _distilbert_keys(n_layers)
    missing = [k for k in expected if k not in lm]
    unknown = [k for k in lm if k not in expected and k != "embeddings.position_ids"]
    if missing or unknown or n_layers == 0:
        raise KeyError(f"not a DistilBERT state dict: missing {missing[:5]}, unknown {unknown[:5]}")
    word = lm["embeddings.word_embeddings.weight"].float()
    pos = lm["embeddings.position_embeddings.weight"].float()
    dim = word.shape[1]
    heads = n_heads or max(1, dim // 64)
    if dim % heads or word.shape[0] <= max(cls_id, pad_id) or pos.shape[0] < n_tokens:
        raise KeyError(f"DistilBERT tables too small or dim {dim} not divisible by {heads} heads")

    def ln(x: torch.Tensor, name: str) -> torch.Tensor:
        return F.layer_norm(x, (dim,), lm[f"{name}.weight"].float(), lm[f"{name}.bias"].float(), eps=1e-12)

    def lin(x: torch.Tensor, name: str) -> torch.Tensor:
        return F.linear(x, lm[f"{name}.weight"].float(), lm[f"{name}.bias"].float())

    ids = torch.full((n_tokens,), pad_id, dtype=torch.long)
    ids[0] = cls_id
    keep = torch.zeros(n_tokens, dtype=torch.bool)
    keep[0] = True
    x = ln(word[ids] + pos[:n_tokens], "embeddings.LayerNorm")[None]  # 1×n×dim
    hd = dim // heads
    for i in range(n_layers):
        p = f"transformer.layer.{i}."
        q, k, v = (lin(x, f"{p}attention.{n}_lin").view(1, n_tokens, heads, hd).transpose(1, 2) for n in "qkv")
        scores = (q / math.sqrt(hd)) @ k.transpose(-2, -1)
        scores = scores.masked_fill(~keep.view(1, 1, 1, n_tokens), torch.finfo(scores.dtype).min)
        ctx = (scores.softmax(dim=-1) @ v).transpose(1, 2).reshape(1, n_tokens, dim)
        x = ln(lin(ctx, f"{p}attention.out_lin") + x, f"{p}sa_layer_norm")
        ff = lin(F.gelu(lin(x, f"{p}ffn.lin1")), f"{p}ffn.lin2")
        x = ln(ff + x, f"{p}output_layer_norm")
    return x[0]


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
