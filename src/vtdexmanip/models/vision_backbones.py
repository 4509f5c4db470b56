"""The public vision encoders' architectures, as code with random weights (`vision.py` registers,
builds and fills them): batched image preprocessing, position-embedding resampling for smaller inputs,
the R3M, CLIP, MVP and Voltron V-Cond encoders, the trainable MAP pooling used on Voltron's patch tokens,
and the compact DistilBERT forward that gives Voltron its constant "no language" context.

Voltron's *visual* mode is not an image-only encoder: ``get_representations(img, mode="visual")``
appends a 20-token "empty" language sequence (``[CLS]`` id 101 then 19 padding ids) encoded by the
frozen DistilBERT, projected by ``lang2encoder`` and offset by ``lang_token``, runs the joint encoder
and returns the 196 image positions; its attention mask applies to query rows, not keys. We reproduce
this exactly; the language sequence does not depend on the image, so it is computed once at load time
and kept as the buffer ``lang_context`` (1×20×384).
"""

from __future__ import annotations

import math
import re
import warnings
from typing import Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..constants import IMAGENET_MEAN, IMAGENET_STD
from .mae_blocks import Block, RMSNorm, SwishGLU, init_linear_layers, sincos_2d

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
    """One :class:`~vtdexmanip.models.mae_blocks.Block` with Voltron's query-row mask.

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
    SwishGLU and LayerScale (:class:`~vtdexmanip.models.mae_blocks.Block`), final RMSNorm; the image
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
        init_linear_layers(self)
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
