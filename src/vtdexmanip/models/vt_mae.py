"""Masked autoencoders of the VTDexManip pretraining stage (ViTac MAE), in plain PyTorch.

Three models share one set of transformer building blocks:

* :class:`VTMAE` -- VT-JointPretrain: image patches and 20 tactile tokens go through one joint
  encoder and one joint decoder.
* :class:`VMAE`  -- V-Pretrain: image-only MAE.
* :class:`TMAE`  -- T-Pretrain: tactile-only MAE.

Architecture (facts 6.2): pre-RMSNorm blocks with multi-head self-attention (qkv bias), SwishGLU
feed-forward (hidden = 4·d) and LayerScale (0.1) on both residual branches; fixed sin-cos position
embeddings; learned CLS / modality / mask tokens initialised N(0, 0.02); xavier-uniform Linear
layers with zero bias. The loss covers *all* patches and sensors, not just the masked ones.

Tensor conventions
------------------
* images: float ``B×3×H×W``, already ImageNet-normalised, ``H == W == config.img_size``;
* tactile: float ``B×n_tactile`` (binary 0/1 readings in the original data);
* masks returned by :meth:`forward`: ``1`` = hidden from the encoder, ``0`` = visible (MAE convention);
* image predictions live in *normalised-pixel* space (per-patch zero mean / unit variance);
  :func:`denormalize_pixel_predictions` maps them back to an image for reconstruction figures.

Loss reduction
--------------
The original code reduces differently per model: VT uses means (per-patch mean, then mean over
patches and batch; tactile mean over everything), V and T sum the per-patch / per-sample means over
the batch. ``loss_reduction`` reproduces this by default (``"mean"`` for VT, ``"sum"`` for V and T);
set ``loss_reduction="mean"`` to make V/T batch-size independent. Under Adam(W) the two only differ
by a constant factor on the gradient, which Adam largely normalises away.

Original-format checkpoints
---------------------------
:func:`load_mae` also reads the files released with VTDexManip: a ``.json`` holding
``{encoder_decoder_cfg, train_cfg, input_cfg, dataset_cfg}`` and a ``.pt`` whose dict has
``model_state_dict`` (keys optionally prefixed ``module.`` by DDP). Parameter names are translated by
:data:`ORIGINAL_KEY_MAP` (original name -> our name). The assumed original names are those of the
public pretraining code (Voltron-style ``patch2embed.proj``, ``encoder_blocks.N.pre_norm_attn.g``,
``mlp.0.project`` / ``mlp.2``, ``layer_scale_*.gamma``, ``encoder_tactile.fingers.N``,
``decoder_prediction_tactile.fingers.N`` ...). The original stores its fixed position embeddings
(``encoder_pe``, ``decoder_pe``, ``encoder_pe_tac``, ``decoder_pe_tac``) as frozen parameters; we
recompute them, so those entries are only checked (shape and value) and then dropped. Loading is
strict: any missing / unexpected key or wrong shape raises ``ValueError`` naming the file.
"""

from __future__ import annotations

from ..atomic import atomic_torch_save

import json
import math
import os
import re
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, ClassVar, Mapping, Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from .checkpoints import DEFAULT_WEIGHTS_ROOT as DEFAULT_WEIGHTS_DIR
from .checkpoints import MAE_FORMAT as CHECKPOINT_FORMAT
from .checkpoints import extract_state_dict, fmt_shape, mismatch_lines, origin_namer, read_weights_file
from .checkpoints import strip_wrappers as _strip_wrappers
from .checkpoints import weights_root

__all__ = [
    "RMSNorm",
    "LayerScale",
    "SwishGLU",
    "Attention",
    "Block",
    "SensorwiseLinear",
    "sincos_1d",
    "sincos_2d",
    "tactile_sincos",
    "patchify",
    "unpatchify",
    "normalized_pixel_targets",
    "denormalize_pixel_predictions",
    "random_masking",
    "VTMAEConfig",
    "VMAEConfig",
    "TMAEConfig",
    "MAEOutput",
    "VTMAE",
    "VMAE",
    "TMAE",
    "MODEL_CLASSES",
    "build_mae",
    "config_to_dict",
    "config_from_dict",
    "config_from_original_json",
    "map_original_state_dict",
    "ORIGINAL_KEY_MAP",
    "ORIGINAL_FIXED_BUFFERS",
    "adamw_param_groups",
    "save_checkpoint",
    "load_mae",
    "CHECKPOINT_FORMAT",
    "DEFAULT_WEIGHTS_DIR",
]


# =====================================================================================
# Building blocks
# =====================================================================================


class RMSNorm(nn.Module):
    """``x / max(||x||·d^-1/2, eps) · g`` over the last dimension."""

    def __init__(self, dim: int, eps: float = 1e-8) -> None:
        super().__init__()
        self.eps = eps
        self.scale = dim**-0.5
        self.weight = nn.Parameter(torch.ones(dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        rms = x.norm(dim=-1, keepdim=True) * self.scale
        return x / rms.clamp(min=self.eps) * self.weight


class LayerScale(nn.Module):
    """Learned per-channel scaling of a residual branch (CaiT), initialised to ``init_value``."""

    def __init__(self, dim: int, init_value: float = 0.1) -> None:
        super().__init__()
        self.gamma = nn.Parameter(torch.full((dim,), float(init_value)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.gamma


class SwishGLU(nn.Module):
    """Gated MLP: ``fc_out(value · silu(gate))`` with ``[value, gate] = fc_in(x)``.

    ``fc_in`` is one ``Linear(dim, 2·hidden)``; its first half of outputs is the value, the second
    half the gate (the order the original weights use).
    """

    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc_in = nn.Linear(dim, 2 * hidden)
        self.fc_out = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        value, gate = self.fc_in(x).chunk(2, dim=-1)
        return self.fc_out(value * F.silu(gate))


class Attention(nn.Module):
    """Multi-head self-attention with a biased fused qkv projection."""

    def __init__(self, dim: int, n_heads: int) -> None:
        super().__init__()
        if dim % n_heads:
            raise ValueError(f"dim {dim} is not divisible by n_heads {n_heads}")
        self.n_heads = n_heads
        self.qkv = nn.Linear(dim, 3 * dim, bias=True)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, c = x.shape
        qkv = self.qkv(x).reshape(b, n, 3, self.n_heads, c // self.n_heads).permute(2, 0, 3, 1, 4)
        q, k, v = qkv.unbind(0)  # each B×heads×N×head_dim
        out = F.scaled_dot_product_attention(q, k, v)  # scale = head_dim^-0.5
        return self.proj(out.transpose(1, 2).reshape(b, n, c))


class Block(nn.Module):
    """Pre-norm transformer block: ``x + s1·attn(norm(x))``, then ``x + s2·mlp(norm(x))``."""

    def __init__(self, dim: int, n_heads: int, mlp_ratio: float = 4.0, layer_scale_init: float = 0.1) -> None:
        super().__init__()
        self.attn_norm = RMSNorm(dim)
        self.attn = Attention(dim, n_heads)
        self.attn_scale = LayerScale(dim, layer_scale_init)
        self.mlp_norm = RMSNorm(dim)
        self.mlp = SwishGLU(dim, int(mlp_ratio * dim))
        self.mlp_scale = LayerScale(dim, layer_scale_init)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn_scale(self.attn(self.attn_norm(x)))
        x = x + self.mlp_scale(self.mlp(self.mlp_norm(x)))
        return x


class SensorwiseLinear(nn.Module):
    """One independent ``Linear(in_features, out_features)`` per sensor: ``B×n×in -> B×n×out``."""

    def __init__(self, n_sensors: int, in_features: int, out_features: int) -> None:
        super().__init__()
        self.sensors = nn.ModuleList(nn.Linear(in_features, out_features) for _ in range(n_sensors))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[1] != len(self.sensors):
            raise ValueError(f"expected {len(self.sensors)} sensors on dim 1, got shape {tuple(x.shape)}")
        return torch.stack([layer(x[:, i]) for i, layer in enumerate(self.sensors)], dim=1)


# =====================================================================================
# Position embeddings (fixed, MAE convention)
# =====================================================================================


def sincos_1d(dim: int, positions: torch.Tensor | Sequence[float] | int) -> torch.Tensor:
    """Sin-cos embedding of 1-D positions: ``len(positions)×dim``, ``[sin(p·ω), cos(p·ω)]``.

    ``ω_i = 10000^(-i/(dim/2))`` for ``i < dim/2``. An int ``positions`` means ``0..positions-1``.
    """
    if dim % 2:
        raise ValueError(f"sin-cos embedding needs an even dim, got {dim}")
    if isinstance(positions, int):
        positions = torch.arange(positions)
    pos = torch.as_tensor(positions, dtype=torch.float64).reshape(-1)
    omega = 1.0 / 10000 ** (torch.arange(dim // 2, dtype=torch.float64) / (dim / 2.0))
    angles = pos[:, None] * omega[None, :]
    return torch.cat([angles.sin(), angles.cos()], dim=1).float()


def sincos_2d(dim: int, grid_size: int | tuple[int, int]) -> torch.Tensor:
    """2-D sin-cos embedding of a patch grid: ``(gh·gw)×dim``, tokens in row-major order.

    MAE convention: the first half of the channels encodes the column (w) index, the second half the
    row (h) index. No CLS row (the CLS token gets a zero position embedding).
    """
    gh, gw = (grid_size, grid_size) if isinstance(grid_size, int) else grid_size
    if dim % 4:
        raise ValueError(f"2-D sin-cos embedding needs dim divisible by 4, got {dim}")
    rows, cols = torch.meshgrid(torch.arange(gh), torch.arange(gw), indexing="ij")
    emb_w = sincos_1d(dim // 2, cols.reshape(-1))
    emb_h = sincos_1d(dim // 2, rows.reshape(-1))
    return torch.cat([emb_w, emb_h], dim=1)


def tactile_sincos(dim: int, n_sensors: int) -> torch.Tensor:
    """Tactile position embedding: rows 1..n of an (n+1)-long 1-D table (row 0 would be CLS)."""
    return sincos_1d(dim, torch.arange(1, n_sensors + 1))


# =====================================================================================
# Patches, pixel targets and masking
# =====================================================================================


def patchify(imgs: torch.Tensor, patch_size: int) -> torch.Tensor:
    """``B×C×H×W -> B×(H/p·W/p)×(p·p·C)``; a patch vector is ordered (row in patch, col in patch, channel)."""
    b, c, h, w = imgs.shape
    p = patch_size
    if h % p or w % p:
        raise ValueError(f"image size {h}×{w} is not divisible by patch size {p}")
    x = imgs.reshape(b, c, h // p, p, w // p, p).permute(0, 2, 4, 3, 5, 1)
    return x.reshape(b, (h // p) * (w // p), p * p * c)


def unpatchify(
    patches: torch.Tensor, patch_size: int, grid_size: int | tuple[int, int] | None = None, channels: int = 3
) -> torch.Tensor:
    """Inverse of :func:`patchify`. ``grid_size`` defaults to a square grid."""
    b, n, length = patches.shape
    p = patch_size
    if length != p * p * channels:
        raise ValueError(f"patch vectors of length {length} do not match patch {p} with {channels} channels")
    if grid_size is None:
        side = math.isqrt(n)
        if side * side != n:
            raise ValueError(f"{n} patches do not form a square grid; pass grid_size")
        grid_size = side
    gh, gw = (grid_size, grid_size) if isinstance(grid_size, int) else grid_size
    if gh * gw != n:
        raise ValueError(f"grid {gh}×{gw} does not hold {n} patches")
    x = patches.reshape(b, gh, gw, p, p, channels).permute(0, 5, 1, 3, 2, 4)
    return x.reshape(b, channels, gh * p, gw * p)


def normalized_pixel_targets(patches: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """Per-patch standardisation ``(x - μ) / sqrt(var_unbiased + eps)`` over the last dimension."""
    mu = patches.mean(dim=-1, keepdim=True)
    var = patches.var(dim=-1, unbiased=True, keepdim=True)
    return (patches - mu) / (var + eps).sqrt()


def denormalize_pixel_predictions(
    pred: torch.Tensor, imgs: torch.Tensor, patch_size: int, eps: float = 1e-6
) -> torch.Tensor:
    """Map normalised-pixel predictions ``B×N×(p·p·C)`` back to images, using each patch's own μ/σ
    from ``imgs`` (this is how MAE reconstruction figures are drawn)."""
    target = patchify(imgs, patch_size)
    mu = target.mean(dim=-1, keepdim=True)
    var = target.var(dim=-1, unbiased=True, keepdim=True)
    grid = (imgs.shape[-2] // patch_size, imgs.shape[-1] // patch_size)
    return unpatchify(pred * (var + eps).sqrt() + mu, patch_size, grid, imgs.shape[1])


def random_masking(
    tokens: torch.Tensor, mask_ratio: float, generator: torch.Generator | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-sample random masking by argsort of uniform noise.

    Keeps ``int(n·(1 - mask_ratio))`` tokens. Returns ``(visible B×n_keep×D, mask B×n with 1 = hidden,
    restore_idx B×n)``; ``restore_idx`` puts ``[visible, hidden]`` back into the original order.
    """
    b, n, d = tokens.shape
    n_keep = int(n * (1 - mask_ratio))
    noise = torch.rand(b, n, device=tokens.device, generator=generator)
    shuffle = noise.argsort(dim=1)
    restore = shuffle.argsort(dim=1)
    visible = tokens.gather(1, shuffle[:, :n_keep, None].expand(-1, -1, d))
    mask = torch.ones(b, n, device=tokens.device, dtype=tokens.dtype)
    mask[:, :n_keep] = 0
    mask = mask.gather(1, restore)
    return visible, mask, restore


def _unshuffle(visible: torch.Tensor, restore: torch.Tensor, mask_token: torch.Tensor) -> torch.Tensor:
    """Append mask tokens for the hidden positions and undo the masking shuffle."""
    b, n_vis, d = visible.shape
    fill = mask_token.expand(b, restore.shape[1] - n_vis, d).to(visible.dtype)
    full = torch.cat([visible, fill], dim=1)
    return full.gather(1, restore[..., None].expand(-1, -1, d))


# =====================================================================================
# Configs
# =====================================================================================


@dataclass
class _BackboneConfig:
    """Transformer sizes shared by all three models (defaults: ViT-S encoder, 6×192 decoder)."""

    encoder_depth: int = 12
    encoder_dim: int = 384
    encoder_heads: int = 6
    decoder_depth: int = 6
    decoder_dim: int = 192
    decoder_heads: int = 6
    mlp_ratio: float = 4.0

    kind: ClassVar[str] = ""

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        for name in ("encoder", "decoder"):
            dim, heads, depth = (getattr(self, f"{name}_{k}") for k in ("dim", "heads", "depth"))
            if depth < 1 or heads < 1 or dim < 1:
                raise ValueError(f"{name}: depth, dim and heads must be positive")
            if dim % heads:
                raise ValueError(f"{name}_dim {dim} is not divisible by {name}_heads {heads}")
            if dim % 4:
                raise ValueError(f"{name}_dim {dim} must be divisible by 4 (2-D sin-cos embedding)")
        if getattr(self, "loss_reduction", "mean") not in ("mean", "sum"):
            raise ValueError(f"loss_reduction must be 'mean' or 'sum', got {self.loss_reduction!r}")

    def _validate_image(self) -> None:
        if self.img_size % self.patch_size:
            raise ValueError(f"img_size {self.img_size} is not divisible by patch_size {self.patch_size}")
        n = (self.img_size // self.patch_size) ** 2
        if not 0.0 <= self.mask_ratio < 1.0 or int(n * (1 - self.mask_ratio)) < 1:
            raise ValueError(f"mask_ratio {self.mask_ratio} leaves no visible patch out of {n}")

    def _validate_tactile(self) -> None:
        if self.n_tactile < 1:
            raise ValueError("n_tactile must be positive")
        if not 0.0 <= self.tactile_mask_ratio < 1.0 or int(self.n_tactile * (1 - self.tactile_mask_ratio)) < 1:
            raise ValueError(
                f"tactile_mask_ratio {self.tactile_mask_ratio} leaves no visible sensor out of {self.n_tactile}"
            )

    @property
    def grid_size(self) -> int:
        return self.img_size // self.patch_size

    @property
    def num_patches(self) -> int:
        return self.grid_size**2


@dataclass
class VMAEConfig(_BackboneConfig):
    """V-Pretrain (image-only MAE)."""

    img_size: int = 224
    patch_size: int = 16
    in_chans: int = 3
    mask_ratio: float = 0.75
    loss_reduction: str = "sum"  # original V_RePic sums per-patch means over patches and batch
    loss_on_masked_only: bool = False  # original: loss on all patches
    norm_pix_eps: float = 1e-6

    kind: ClassVar[str] = "v"

    def validate(self) -> None:
        super().validate()
        self._validate_image()


@dataclass
class TMAEConfig(_BackboneConfig):
    """T-Pretrain (tactile-only MAE): 20 × Linear(1, tactile_embed_dim) then Linear(., encoder_dim)."""

    n_tactile: int = 20
    tactile_embed_dim: int = 384
    tactile_mask_ratio: float = 0.5
    loss_reduction: str = "sum"  # original T_ReTac sums per-sample means over the batch
    loss_on_masked_only: bool = False

    kind: ClassVar[str] = "t"

    def validate(self) -> None:
        super().validate()
        self._validate_tactile()


@dataclass
class VTMAEConfig(_BackboneConfig):
    """VT-JointPretrain: joint image + tactile MAE. Total loss = img_weight·img + tac_weight·tac."""

    img_size: int = 224
    patch_size: int = 16
    in_chans: int = 3
    n_tactile: int = 20
    tactile_embed_dim: int = 768
    mask_ratio: float = 0.75
    tactile_mask_ratio: float = 0.5
    img_weight: float = 1.0
    tac_weight: float = 10.0
    loss_reduction: str = "mean"  # original VTT_ReAll averages
    loss_on_masked_only: bool = False
    norm_pix_eps: float = 1e-6

    kind: ClassVar[str] = "vt"

    def validate(self) -> None:
        super().validate()
        self._validate_image()
        self._validate_tactile()


# =====================================================================================
# Models
# =====================================================================================


@dataclass
class MAEOutput:
    """Result of an MAE forward pass. Fields of an absent modality are ``None``.

    Also readable like a dict: ``out["loss"]``, ``out.keys()``, ``out.as_dict()``.
    """

    loss: torch.Tensor
    img_loss: torch.Tensor | None = None
    tac_loss: torch.Tensor | None = None
    img_pred: torch.Tensor | None = None  # B×N×(p·p·C), normalised-pixel space
    tac_pred: torch.Tensor | None = None  # B×n_tactile
    img_mask: torch.Tensor | None = None  # B×N, 1 = hidden from the encoder
    tac_mask: torch.Tensor | None = None  # B×n_tactile, 1 = hidden

    def __getitem__(self, key: str) -> Any:
        if key not in self.keys():
            raise KeyError(key)
        return getattr(self, key)

    def keys(self) -> list[str]:
        return [f.name for f in fields(self)]

    def as_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.keys()}


_MASK_ALIASES = {
    "vis": "vis", "v": "vis", "image": "vis", "img": "vis", "visual": "vis", "maskv": "vis", "mv": "vis",
    "tac": "tac", "t": "tac", "tactile": "tac", "touch": "tac", "maskt": "tac", "mt": "tac",
}


def _normalize_mask_modality(value: str | None) -> str | None:
    if value is None or value == "" or str(value).lower() == "none":
        return None
    key = str(value).lower().replace("_", "").replace("-", "")
    if key not in _MASK_ALIASES:
        raise ValueError(f"mask_modality must be 'vis', 'tac' or None, got {value!r}")
    return _MASK_ALIASES[key]


class _MAEBase(nn.Module):
    """Shared pieces: CLS / mask tokens, encoder and decoder stacks, stems, heads, losses, init."""

    kind: ClassVar[str] = ""
    has_image: ClassVar[bool] = False
    has_tactile: ClassVar[bool] = False

    def __init__(self, config: _BackboneConfig) -> None:
        super().__init__()
        self.config = config
        c = config
        self.feature_dim = c.encoder_dim
        self.cls_token = nn.Parameter(torch.zeros(1, 1, c.encoder_dim))
        self.mask_token = nn.Parameter(torch.zeros(1, 1, c.decoder_dim))
        self.encoder_blocks = nn.ModuleList(
            Block(c.encoder_dim, c.encoder_heads, c.mlp_ratio) for _ in range(c.encoder_depth)
        )
        self.encoder_norm = RMSNorm(c.encoder_dim)
        self.decoder_blocks = nn.ModuleList(
            Block(c.decoder_dim, c.decoder_heads, c.mlp_ratio) for _ in range(c.decoder_depth)
        )
        self.decoder_norm = RMSNorm(c.decoder_dim)
        if self.has_image:
            self._build_image_parts()
        if self.has_tactile:
            self._build_tactile_parts()
        self._init_weights()

    # ----- construction -------------------------------------------------------------

    def _build_image_parts(self) -> None:
        c = self.config
        p = c.patch_size
        self.patch_embed = nn.Conv2d(c.in_chans, c.encoder_dim, kernel_size=p, stride=p)
        self.img_token = nn.Parameter(torch.zeros(1, 1, c.encoder_dim))
        self.dec_proj_img = nn.Linear(c.encoder_dim, c.decoder_dim)
        self.img_head = nn.Linear(c.decoder_dim, p * p * c.in_chans)
        # fixed (not learnable, not saved) sin-cos tables, recomputed from the config
        self.register_buffer("enc_pe_img", sincos_2d(c.encoder_dim, c.grid_size)[None], persistent=False)
        self.register_buffer("dec_pe_img", sincos_2d(c.decoder_dim, c.grid_size)[None], persistent=False)

    def _build_tactile_parts(self) -> None:
        c = self.config
        self.tac_embed = SensorwiseLinear(c.n_tactile, 1, c.tactile_embed_dim)
        self.tac_proj = nn.Linear(c.tactile_embed_dim, c.encoder_dim)
        self.tactile_token = nn.Parameter(torch.zeros(1, 1, c.encoder_dim))
        self.dec_proj_tac = nn.Linear(c.encoder_dim, c.decoder_dim)
        self.tac_head = SensorwiseLinear(c.n_tactile, c.decoder_dim, 1)
        self.register_buffer("enc_pe_tac", tactile_sincos(c.encoder_dim, c.n_tactile)[None], persistent=False)
        self.register_buffer("dec_pe_tac", tactile_sincos(c.decoder_dim, c.n_tactile)[None], persistent=False)

    def _init_weights(self) -> None:
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
        if self.has_image:
            w = self.patch_embed.weight
            nn.init.xavier_uniform_(w.data.view(w.shape[0], -1))  # as if it were Linear(p·p·C, D)
            nn.init.zeros_(self.patch_embed.bias)
            nn.init.normal_(self.img_token, std=0.02)
        if self.has_tactile:
            nn.init.normal_(self.tactile_token, std=0.02)
        nn.init.normal_(self.cls_token, std=0.02)
        nn.init.normal_(self.mask_token, std=0.02)

    # ----- properties -----------------------------------------------------------------

    @property
    def num_patches(self) -> int:
        return self.config.num_patches if self.has_image else 0

    @property
    def num_tokens(self) -> int:
        """Tokens seen by the unmasked encoder: CLS + image patches + tactile sensors."""
        return 1 + self.num_patches + (self.config.n_tactile if self.has_tactile else 0)

    # ----- input checks and tokenisation ------------------------------------------------

    def _check_image(self, img: torch.Tensor | None) -> torch.Tensor:
        c = self.config
        if img is None:
            raise ValueError(f"{type(self).__name__} needs an image batch B×{c.in_chans}×{c.img_size}×{c.img_size}")
        if img.ndim != 4 or img.shape[1] != c.in_chans or img.shape[2] != c.img_size or img.shape[3] != c.img_size:
            raise ValueError(
                f"{type(self).__name__} expects images B×{c.in_chans}×{c.img_size}×{c.img_size}, "
                f"got {tuple(img.shape)} (set img_size in the config for another resolution)"
            )
        return img

    def _check_tactile(self, tac: torch.Tensor | None) -> torch.Tensor:
        n = self.config.n_tactile
        if tac is None:
            raise ValueError(f"{type(self).__name__} needs a tactile batch B×{n}")
        if tac.ndim == 3 and tac.shape[-1] == 1:
            tac = tac.squeeze(-1)
        if tac.ndim != 2 or tac.shape[1] != n:
            raise ValueError(f"{type(self).__name__} expects tactile B×{n}, got {tuple(tac.shape)}")
        return tac

    def _image_tokens(self, img: torch.Tensor) -> torch.Tensor:
        """Patch embedding + 2-D position embedding + image modality token: B×N×D."""
        x = self.patch_embed(img).flatten(2).transpose(1, 2)
        return x + self.enc_pe_img + self.img_token

    def _tactile_tokens(self, tac: torch.Tensor) -> torch.Tensor:
        """Per-sensor embedding, shared projection, 1-D position embedding, tactile token: B×n×D."""
        x = self.tac_proj(self.tac_embed(tac.unsqueeze(-1).to(self.cls_token.dtype)))
        return x + self.enc_pe_tac + self.tactile_token

    def _cls(self, batch: int) -> torch.Tensor:
        """CLS token (zero position embedding) plus the modality token of the model's first modality."""
        modality = self.img_token if self.has_image else self.tactile_token
        return (self.cls_token + modality).expand(batch, -1, -1)

    def _encode(self, x: torch.Tensor) -> torch.Tensor:
        for block in self.encoder_blocks:
            x = block(x)
        return self.encoder_norm(x)

    def _decode(self, x: torch.Tensor) -> torch.Tensor:
        for block in self.decoder_blocks:
            x = block(x)
        return self.decoder_norm(x)

    # ----- losses -------------------------------------------------------------------

    def _image_loss(self, img: torch.Tensor, pred: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        c = self.config
        target = normalized_pixel_targets(patchify(img, c.patch_size), c.norm_pix_eps)
        per_patch = ((pred - target) ** 2).mean(dim=-1)  # B×N
        if c.loss_on_masked_only:
            total = (per_patch * mask).sum()
            return total if c.loss_reduction == "sum" else total / mask.sum().clamp(min=1)
        return per_patch.sum() if c.loss_reduction == "sum" else per_patch.mean()

    def _tactile_loss(self, tac: torch.Tensor, pred: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        c = self.config
        sq = (pred - tac.to(pred.dtype)) ** 2  # B×n
        if c.loss_on_masked_only:
            per_sample = (sq * mask).sum(dim=-1) / mask.sum(dim=-1).clamp(min=1)
        else:
            per_sample = sq.mean(dim=-1)
        return per_sample.sum() if c.loss_reduction == "sum" else per_sample.mean()

    # ----- representation -----------------------------------------------------------

    def representation(
        self,
        image: torch.Tensor | None = None,
        tactile: torch.Tensor | None = None,
        mode: str = "cls",
        mask_modality: str | None = None,
    ) -> torch.Tensor:
        """Run the *unmasked* encoder over all tokens (after the final RMSNorm).

        ``mode="cls"`` returns the CLS output ``B×feature_dim``; ``mode="patch"`` returns every token
        ``B×num_tokens×feature_dim`` in the order [CLS, image patches, tactile sensors] (slice ``[:, 1:]``
        for the original's CLS-free patch output). ``mask_modality="vis"`` (MaskV) / ``"tac"`` (MaskT)
        replaces that modality's input with zeros (in the model's input space, i.e. after image
        normalisation); the input may then be omitted. Inputs of a modality the model does not
        have are ignored.
        """
        if mode not in ("cls", "patch"):
            raise ValueError(f"mode must be 'cls' or 'patch', got {mode!r}")
        masked = _normalize_mask_modality(mask_modality)
        c = self.config
        ref = image if image is not None else tactile
        if ref is None:
            raise ValueError("representation() needs at least one input tensor")
        batch, device, dtype = ref.shape[0], ref.device, self.cls_token.dtype

        parts = [self._cls(batch)]
        if self.has_image:
            if masked == "vis":
                image = torch.zeros(batch, c.in_chans, c.img_size, c.img_size, device=device, dtype=dtype)
            parts.append(self._image_tokens(self._check_image(image)))
        if self.has_tactile:
            if masked == "tac":
                tactile = torch.zeros(batch, c.n_tactile, device=device, dtype=dtype)
            parts.append(self._tactile_tokens(self._check_tactile(tactile)))
        tokens = self._encode(torch.cat(parts, dim=1))
        return tokens[:, 0] if mode == "cls" else tokens

    # ----- original-format support ----------------------------------------------------

    def _original_fixed_buffers(self) -> dict[str, torch.Tensor]:
        """The fixed position-embedding tensors an original checkpoint of this model stores."""
        raise NotImplementedError

    def extra_repr(self) -> str:
        return f"kind={self.kind!r}, feature_dim={self.feature_dim}, num_tokens={self.num_tokens}"


def _with_zero_row(pe: torch.Tensor) -> torch.Tensor:
    return torch.cat([torch.zeros_like(pe[:, :1]), pe], dim=1)


class VTMAE(_MAEBase):
    """VT-JointPretrain: masked autoencoder over [CLS, image patches, tactile sensors]."""

    kind = "vt"
    has_image = True
    has_tactile = True

    def __init__(self, config: VTMAEConfig | None = None) -> None:
        super().__init__(config or VTMAEConfig())

    def forward(
        self,
        img: torch.Tensor | None = None,
        tac: torch.Tensor | None = None,
        *,
        generator: torch.Generator | None = None,
    ) -> MAEOutput:
        c = self.config
        img, tac = self._check_image(img), self._check_tactile(tac)
        if img.shape[0] != tac.shape[0]:
            raise ValueError(f"batch sizes differ: images {img.shape[0]}, tactile {tac.shape[0]}")
        b = img.shape[0]

        vis_img, img_mask, img_restore = random_masking(self._image_tokens(img), c.mask_ratio, generator)
        vis_tac, tac_mask, tac_restore = random_masking(self._tactile_tokens(tac), c.tactile_mask_ratio, generator)
        n_img = vis_img.shape[1]
        h = self._encode(torch.cat([self._cls(b), vis_img, vis_tac], dim=1))  # B×(1+49+10)×D at full size

        # image stream (CLS rides with it): project, fill with mask tokens, unshuffle, add PE
        h_img = self.dec_proj_img(h[:, : 1 + n_img])
        d_img = _unshuffle(h_img[:, 1:], img_restore, self.mask_token) + self.dec_pe_img
        # tactile stream
        h_tac = self.dec_proj_tac(h[:, 1 + n_img :])
        d_tac = _unshuffle(h_tac, tac_restore, self.mask_token) + self.dec_pe_tac

        d = self._decode(torch.cat([h_img[:, :1], d_img, d_tac], dim=1))
        n = c.num_patches
        img_pred = self.img_head(d[:, 1 : 1 + n])
        tac_pred = self.tac_head(d[:, 1 + n :]).squeeze(-1)

        img_loss = self._image_loss(img, img_pred, img_mask)
        tac_loss = self._tactile_loss(tac, tac_pred, tac_mask)
        loss = c.img_weight * img_loss + c.tac_weight * tac_loss
        return MAEOutput(loss, img_loss, tac_loss, img_pred, tac_pred, img_mask, tac_mask)

    def _original_fixed_buffers(self) -> dict[str, torch.Tensor]:
        return {
            "encoder_pe": _with_zero_row(self.enc_pe_img),
            "decoder_pe": _with_zero_row(self.dec_pe_img),
            "encoder_pe_tac": self.enc_pe_tac,
            "decoder_pe_tac": self.dec_pe_tac,
        }


class VMAE(_MAEBase):
    """V-Pretrain: image-only masked autoencoder over [CLS, image patches]."""

    kind = "v"
    has_image = True

    def __init__(self, config: VMAEConfig | None = None) -> None:
        super().__init__(config or VMAEConfig())

    def forward(
        self,
        img: torch.Tensor | None = None,
        tac: torch.Tensor | None = None,  # accepted and ignored, so (img, tac) batches can be passed as-is
        *,
        generator: torch.Generator | None = None,
    ) -> MAEOutput:
        c = self.config
        img = self._check_image(img)
        vis, mask, restore = random_masking(self._image_tokens(img), c.mask_ratio, generator)
        h = self.dec_proj_img(self._encode(torch.cat([self._cls(img.shape[0]), vis], dim=1)))
        d = _unshuffle(h[:, 1:], restore, self.mask_token) + self.dec_pe_img
        d = self._decode(torch.cat([h[:, :1], d], dim=1))
        pred = self.img_head(d[:, 1:])
        img_loss = self._image_loss(img, pred, mask)
        return MAEOutput(img_loss, img_loss=img_loss, img_pred=pred, img_mask=mask)

    def _original_fixed_buffers(self) -> dict[str, torch.Tensor]:
        return {"encoder_pe": _with_zero_row(self.enc_pe_img), "decoder_pe": _with_zero_row(self.dec_pe_img)}


class TMAE(_MAEBase):
    """T-Pretrain: tactile-only masked autoencoder over [CLS, tactile sensors]."""

    kind = "t"
    has_tactile = True

    def __init__(self, config: TMAEConfig | None = None) -> None:
        super().__init__(config or TMAEConfig())

    def forward(
        self,
        img: torch.Tensor | None = None,  # accepted and ignored, so (img, tac) batches can be passed as-is
        tac: torch.Tensor | None = None,
        *,
        generator: torch.Generator | None = None,
    ) -> MAEOutput:
        c = self.config
        tac = self._check_tactile(tac)
        vis, mask, restore = random_masking(self._tactile_tokens(tac), c.tactile_mask_ratio, generator)
        h = self.dec_proj_tac(self._encode(torch.cat([self._cls(tac.shape[0]), vis], dim=1)))
        d = _unshuffle(h[:, 1:], restore, self.mask_token) + self.dec_pe_tac
        d = self._decode(torch.cat([h[:, :1], d], dim=1))
        pred = self.tac_head(d[:, 1:]).squeeze(-1)
        tac_loss = self._tactile_loss(tac, pred, mask)
        return MAEOutput(tac_loss, tac_loss=tac_loss, tac_pred=pred, tac_mask=mask)

    def _original_fixed_buffers(self) -> dict[str, torch.Tensor]:
        return {"encoder_pe_tac": _with_zero_row(self.enc_pe_tac), "decoder_pe_tac": _with_zero_row(self.dec_pe_tac)}


MODEL_CLASSES: dict[str, type[_MAEBase]] = {"vt": VTMAE, "v": VMAE, "t": TMAE}
CONFIG_CLASSES: dict[str, type[_BackboneConfig]] = {"vt": VTMAEConfig, "v": VMAEConfig, "t": TMAEConfig}


def _kind_key(kind: str) -> str:
    key = str(kind).lower()
    if key not in MODEL_CLASSES:
        raise ValueError(f"unknown MAE kind {kind!r}; use one of {sorted(MODEL_CLASSES)}")
    return key


def _make_config(kind: str, values: Mapping[str, Any]) -> _BackboneConfig:
    cls = CONFIG_CLASSES[_kind_key(kind)]
    valid = {f.name for f in fields(cls)}
    unknown = sorted(set(values) - valid)
    if unknown:
        raise ValueError(f"unknown {cls.__name__} field(s) {unknown}; valid fields: {sorted(valid)}")
    return cls(**values)


def build_mae(kind: str, **overrides: Any) -> _MAEBase:
    """Build a freshly initialised ``VTMAE`` ("vt"), ``VMAE`` ("v") or ``TMAE`` ("t").

    Keyword overrides replace config defaults, e.g. ``build_mae("vt", img_size=112, encoder_depth=2)``.
    """
    key = _kind_key(kind)
    return MODEL_CLASSES[key](_make_config(key, overrides))


def config_to_dict(model_or_config: _MAEBase | _BackboneConfig) -> dict[str, Any]:
    """Plain-dict config with a ``kind`` entry (what :func:`save_checkpoint` stores)."""
    cfg = model_or_config.config if isinstance(model_or_config, nn.Module) else model_or_config
    return {"kind": cfg.kind, **asdict(cfg)}


def config_from_dict(data: Mapping[str, Any]) -> _BackboneConfig:
    """Inverse of :func:`config_to_dict`."""
    values = dict(data)
    if "kind" not in values:
        raise ValueError("config dict has no 'kind' entry")
    return _make_config(values.pop("kind"), values)


def adamw_param_groups(model: nn.Module, weight_decay: float = 0.05) -> list[dict[str, Any]]:
    """AdamW groups as in the original: decay on trainable params with ndim >= 2 that are not biases."""
    decay, no_decay = [], []
    for name, p in model.named_parameters():
        if not p.requires_grad:
            continue
        (no_decay if p.ndim <= 1 or name.endswith(".bias") else decay).append(p)
    return [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]


# =====================================================================================
# Original VTDexManip checkpoint format
# =====================================================================================

#: Original parameter name (after stripping ``module.``) -> our name. Ordered regex rules; the first
#: matching rule wins. Names assumed from the public pretraining code (VTT_ReAll / V_RePic / T_ReTac,
#: Voltron-style transformer utilities).
ORIGINAL_KEY_MAP: tuple[tuple[str, str], ...] = (
    # image stem / head
    (r"^patch2embed\.proj\.(weight|bias)$", r"patch_embed.\1"),
    (r"^encoder2decoder\.(weight|bias)$", r"dec_proj_img.\1"),
    (r"^decoder_prediction\.(weight|bias)$", r"img_head.\1"),
    # tactile stem / head (TacFC20_Enc / TacFC20_Dec: 20 independent Linear layers)
    (r"^encoder_tactile\.fingers\.(\d+)\.(weight|bias)$", r"tac_embed.sensors.\1.\2"),
    (r"^tactile2encoder\.(weight|bias)$", r"tac_proj.\1"),
    (r"^encoder2decoder_tac\.(weight|bias)$", r"dec_proj_tac.\1"),
    (r"^decoder_prediction_tactile\.fingers\.(\d+)\.(weight|bias)$", r"tac_head.sensors.\1.\2"),
    # learned tokens (T_ReTac calls its mask token `tac_mask_token`)
    (r"^(cls_token|img_token|tactile_token|mask_token)$", r"\1"),
    (r"^tac_mask_token$", "mask_token"),
    # final norms
    (r"^(encoder|decoder)_norm\.g$", r"\1_norm.weight"),
    # transformer blocks
    (r"^(encoder|decoder)_blocks\.(\d+)\.pre_norm_attn\.g$", r"\1_blocks.\2.attn_norm.weight"),
    (r"^(encoder|decoder)_blocks\.(\d+)\.attn\.(qkv|proj)\.(weight|bias)$", r"\1_blocks.\2.attn.\3.\4"),
    (r"^(encoder|decoder)_blocks\.(\d+)\.layer_scale_attn\.gamma$", r"\1_blocks.\2.attn_scale.gamma"),
    (r"^(encoder|decoder)_blocks\.(\d+)\.pre_norm_mlp\.g$", r"\1_blocks.\2.mlp_norm.weight"),
    (r"^(encoder|decoder)_blocks\.(\d+)\.mlp\.0\.project\.(weight|bias)$", r"\1_blocks.\2.mlp.fc_in.\3"),
    (r"^(encoder|decoder)_blocks\.(\d+)\.mlp\.2\.(weight|bias)$", r"\1_blocks.\2.mlp.fc_out.\3"),
    (r"^(encoder|decoder)_blocks\.(\d+)\.layer_scale_mlp\.gamma$", r"\1_blocks.\2.mlp_scale.gamma"),
)

#: Frozen sin-cos tables the original stores as parameters; checked against ours, then dropped.
#: ``encoder_pe``/``decoder_pe``: 1×(1+N)×D with a zero CLS row; ``*_pe_tac``: 1×20×D (VT) or
#: 1×21×D with a zero CLS row (T).
ORIGINAL_FIXED_BUFFERS: frozenset[str] = frozenset({"encoder_pe", "decoder_pe", "encoder_pe_tac", "decoder_pe_tac"})

_COMPILED_KEY_MAP = tuple((re.compile(p), r) for p, r in ORIGINAL_KEY_MAP)


def map_original_state_dict(
    state: Mapping[str, torch.Tensor],
) -> tuple[dict[str, torch.Tensor], dict[str, str], dict[str, torch.Tensor], list[str]]:
    """Translate an original state dict.

    Returns ``(mapped, origin, fixed, unknown)``: ``mapped`` uses our names, ``origin`` maps each of our
    names back to the original one (for error messages), ``fixed`` holds the stored position
    embeddings, ``unknown`` lists original keys no rule matched.
    """
    mapped: dict[str, torch.Tensor] = {}
    origin: dict[str, str] = {}
    fixed: dict[str, torch.Tensor] = {}
    unknown: list[str] = []
    for raw_key, value in state.items():
        key = _strip_wrappers(raw_key)
        if key in ORIGINAL_FIXED_BUFFERS:
            fixed[key] = value
            continue
        for pattern, repl in _COMPILED_KEY_MAP:
            if pattern.match(key):
                new = pattern.sub(repl, key)
                mapped[new] = value
                origin[new] = key
                break
        else:
            unknown.append(key)
    return mapped, origin, fixed, unknown


def _req(section: Mapping[str, Any], key: str, where: str) -> Any:
    if key not in section:
        raise ValueError(f"{where}: missing key {key!r} (found {sorted(section)})")
    return section[key]


def config_from_original_json(cfg: Mapping[str, Any], source: str | os.PathLike = "<config>") -> _BackboneConfig:
    """Build our config from an original ``model_config.json``-style dict.

    Kind: ``input_cfg`` with ``patch_size`` and ``tactile_dim`` -> VT; ``patch_size`` only -> V;
    ``tactile_dim`` only -> T.
    """
    src = str(source)
    if not isinstance(cfg, Mapping):
        raise ValueError(f"{src}: expected a JSON object, got {type(cfg).__name__}")
    sections = {}
    for name in ("encoder_decoder_cfg", "train_cfg", "input_cfg", "dataset_cfg"):
        if not isinstance(cfg.get(name), Mapping):
            raise ValueError(
                f"{src}: not an original VTDexManip model config: section {name!r} missing "
                f"(expected encoder_decoder_cfg, train_cfg, input_cfg, dataset_cfg; found {sorted(cfg)})"
            )
        sections[name] = cfg[name]
    ed, tr, inp, ds = (sections[k] for k in ("encoder_decoder_cfg", "train_cfg", "input_cfg", "dataset_cfg"))
    has_img, has_tac = "patch_size" in inp, "tactile_dim" in inp
    if not (has_img or has_tac):
        raise ValueError(f"{src}: input_cfg has neither 'patch_size' nor 'tactile_dim'; cannot tell the model kind")
    kind = "vt" if has_img and has_tac else ("v" if has_img else "t")
    if not tr.get("use_cls_token", True):
        raise ValueError(f"{src}: use_cls_token=false is not supported (our models always have a CLS token)")
    if has_tac and inp.get("tactile_emb_type", "separate") != "separate":
        raise ValueError(
            f"{src}: tactile_emb_type {inp.get('tactile_emb_type')!r} is not supported (only 'separate')"
        )

    values: dict[str, Any] = {
        "encoder_depth": int(_req(ed, "encoder_depth", f"{src} encoder_decoder_cfg")),
        "encoder_dim": int(_req(ed, "encoder_embed_dim", f"{src} encoder_decoder_cfg")),
        "encoder_heads": int(_req(ed, "encoder_n_heads", f"{src} encoder_decoder_cfg")),
        "decoder_depth": int(_req(ed, "decoder_depth", f"{src} encoder_decoder_cfg")),
        "decoder_dim": int(_req(ed, "decoder_embed_dim", f"{src} encoder_decoder_cfg")),
        "decoder_heads": int(_req(ed, "decoder_n_heads", f"{src} encoder_decoder_cfg")),
        "mlp_ratio": float(tr.get("mlp_ratio", 4.0)),
    }
    if has_img:
        values.update(
            img_size=int(_req(ds, "resolution", f"{src} dataset_cfg")),
            in_chans=int(ds.get("in_channels", 3)),
            patch_size=int(_req(inp, "patch_size", f"{src} input_cfg")),
            mask_ratio=float(_req(inp, "mask_ratio", f"{src} input_cfg")),
        )
    if has_tac:
        values.update(
            n_tactile=int(_req(inp, "tactile_dim", f"{src} input_cfg")),
            tactile_embed_dim=int(_req(inp, "tactile_en_dim", f"{src} input_cfg")),
            tactile_mask_ratio=float(_req(inp, "tactile_mask_ratio", f"{src} input_cfg")),
        )
    if kind == "vt":
        values.update(img_weight=float(inp.get("img_weight", 1.0)), tac_weight=float(inp.get("tac_weight", 10.0)))
    try:
        return _make_config(kind, values)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{src}: invalid model config: {err}") from err


# =====================================================================================
# Saving / loading
# =====================================================================================

_CKPT_SUFFIXES = (".pt", ".pth", ".ckpt")


def save_checkpoint(model: _MAEBase, path: str | os.PathLike, extra: Mapping[str, Any] | None = None) -> Path:
    """Atomically write ``{"format", "model_state_dict", "config", **extra}`` to ``path``.

    The file is written next to its destination and moved into place with ``os.replace``, so a crash
    never leaves a half-written checkpoint. ``extra`` (e.g. optimizer state, epoch) must not reuse
    the reserved keys; keep it to tensors and plain Python types so it loads with ``weights_only``.
    """
    path = Path(path).expanduser()
    payload: dict[str, Any] = {
        "format": CHECKPOINT_FORMAT,
        "model_state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "config": config_to_dict(model),
    }
    for key, value in (extra or {}).items():
        if key in payload:
            raise ValueError(f"extra key {key!r} is reserved by the checkpoint format")
        payload[key] = value
    atomic_torch_save(payload, path)
    return path


def _missing_weights_error(path: Path, weights_dir: Path) -> FileNotFoundError:
    name = path.stem if path.suffix in _CKPT_SUFFIXES + (".json",) else path.name
    return FileNotFoundError(
        f"No MAE weights found at '{path}'. Put the checkpoint (our .pt, or an original VTDexManip .pt "
        f"together with its .json config) in {DEFAULT_WEIGHTS_DIR}/<name>/ "
        f"(here: {weights_dir}/{name}/) or pass --weights PATH."
    )


def _ckpt_files(directory: Path) -> list[Path]:
    return sorted(p for p in directory.iterdir() if p.is_file() and p.suffix in _CKPT_SUFFIXES)


def _sibling(path: Path, suffixes: Sequence[str]) -> Path | None:
    for suffix in suffixes:
        candidate = path.with_suffix(suffix)
        if candidate.is_file():
            return candidate
    return None


def _find_original_json(ckpt: Path) -> Path | None:
    """Config for an original .pt: same-stem .json, ``model_config.json`` beside it or one level up
    (the pretraining run layout ``run/model_config.json`` + ``run/checkpoints/*.pt``), or the only
    .json in its folder."""
    same = _sibling(ckpt, (".json",))
    if same is not None:
        return same
    for folder in (ckpt.parent, ckpt.parent.parent):
        candidate = folder / "model_config.json"
        if candidate.is_file():
            return candidate
    jsons = sorted(ckpt.parent.glob("*.json"))
    return jsons[0] if len(jsons) == 1 else None


def _resolve_weight_files(
    source: str | os.PathLike | Sequence[str | os.PathLike],
    config_path: str | os.PathLike | None,
    weights_dir: Path,
) -> tuple[Path, Path | None]:
    """Turn ``source`` (file, directory, (json, pt) pair or bare name) into (checkpoint, json-or-None)."""
    json_path = Path(config_path).expanduser() if config_path is not None else None
    if json_path is not None and not json_path.is_file():
        raise _missing_weights_error(json_path, weights_dir)

    if isinstance(source, (list, tuple)):
        if len(source) != 2:
            raise ValueError(f"expected a (config.json, weights.pt) pair, got {len(source)} paths")
        pair = [Path(s).expanduser() for s in source]
        jsons = [p for p in pair if p.suffix == ".json"]
        others = [p for p in pair if p.suffix != ".json"]
        if len(jsons) != 1 or len(others) != 1:
            raise ValueError(f"expected one .json and one checkpoint file, got {[str(p) for p in pair]}")
        for p in pair:
            if not p.is_file():
                raise _missing_weights_error(p, weights_dir)
        return others[0], json_path or jsons[0]

    path = Path(source).expanduser()
    if not path.exists():
        text = str(source)
        if not path.is_absolute() and os.sep not in text and "/" not in text:
            candidate = weights_dir / text
            if candidate.exists():
                path = candidate
        if not path.exists():
            raise _missing_weights_error(path, weights_dir)

    if path.is_dir():
        ckpts = _ckpt_files(path)
        if not ckpts:
            raise _missing_weights_error(path / "<weights>.pt", weights_dir)
        if len(ckpts) > 1:
            paired = [p for p in ckpts if _sibling(p, (".json",)) is not None]
            if len(paired) != 1:
                raise ValueError(
                    f"{path} holds several checkpoints ({', '.join(p.name for p in ckpts)}); pass one file"
                )
            ckpts = paired
        return ckpts[0], json_path

    if path.suffix == ".json":
        ckpt = _sibling(path, _CKPT_SUFFIXES)
        if ckpt is None:
            others = _ckpt_files(path.parent)
            if len(others) != 1:
                raise _missing_weights_error(path.with_suffix(".pt"), weights_dir)
            ckpt = others[0]
        return ckpt, json_path or path
    return path, json_path


def _extract_state_dict(payload: Any, path: Path) -> dict[str, torch.Tensor]:
    return extract_state_dict(payload, path, ("model_state_dict",))


def _guess_kind(keys: Sequence[str]) -> str:
    img = any(k.startswith(("patch_embed.", "patch2embed.")) for k in keys)
    tac = any(k.startswith(("tac_embed.", "encoder_tactile.")) for k in keys)
    return {(True, True): "vt (VTMAE)", (True, False): "v (VMAE)", (False, True): "t (TMAE)"}.get(
        (img, tac), "unknown"
    )


def _strict_load(
    model: _MAEBase,
    state: Mapping[str, torch.Tensor],
    path: Path,
    origin: Mapping[str, str] | None = None,
    unknown: Sequence[str] = (),
    limit: int = 5,
) -> None:
    """``load_state_dict(strict=True)`` with an error that names the file, keys and shapes."""
    expected = model.state_dict()
    show = origin_namer(origin or {})
    unexpected = [show(k) for k in state if k not in expected] + [repr(k) for k in unknown]
    problems = mismatch_lines(expected, state, unexpected, show, limit)
    if not problems:
        model.load_state_dict(state, strict=True)
        return

    cfg = model.config
    lines = [
        f"Checkpoint {path} does not match {type(model).__name__} "
        f"(encoder {cfg.encoder_depth}×{cfg.encoder_dim}/{cfg.encoder_heads} heads, "
        f"decoder {cfg.decoder_depth}×{cfg.decoder_dim}/{cfg.decoder_heads} heads):",
        *problems,
    ]
    lines.append(
        f"  The file looks like a {_guess_kind(list(state) + list(unknown))} model; "
        f"expected {model.kind} ({type(model).__name__})."
    )
    raise ValueError("\n".join(lines))


def _check_fixed_buffers(model: _MAEBase, stored: Mapping[str, torch.Tensor], path: Path) -> None:
    """The original's frozen sin-cos tables must have our shapes and (up to float error) our values."""
    wanted = model._original_fixed_buffers()
    extra = sorted(set(stored) - set(wanted))
    if extra:
        raise ValueError(
            f"Checkpoint {path} does not match {type(model).__name__}: it stores position embeddings "
            f"{extra} that this model does not have (the file looks like a "
            f"{_guess_kind(list(stored))} model)."
        )
    for name, ours in wanted.items():
        if name not in stored:
            continue  # tolerated: they are recomputed anyway
        got = stored[name]
        if tuple(got.shape) != tuple(ours.shape):
            raise ValueError(
                f"Checkpoint {path} does not match {type(model).__name__}: {name!r} is "
                f"{fmt_shape(got.shape)} in the file, expected {fmt_shape(ours.shape)} "
                f"(image size / patch size / width / tactile count differ)"
            )
        if not torch.allclose(got.float().cpu(), ours.float().cpu(), atol=1e-4, rtol=0):
            err = (got.float().cpu() - ours.float().cpu()).abs().max().item()
            raise ValueError(
                f"Checkpoint {path}: stored {name!r} differs from the sin-cos table we compute "
                f"(max abs diff {err:.3g}); the position-embedding convention does not match."
            )


def load_mae(
    source: str | os.PathLike | Sequence[str | os.PathLike],
    *,
    config_path: str | os.PathLike | None = None,
    map_location: Any = "cpu",
    freeze: bool = False,
    weights_dir: str | os.PathLike | None = None,
    return_payload: bool = False,
) -> _MAEBase | tuple[_MAEBase, dict[str, Any]]:
    """Load an MAE from our checkpoint or from the original VTDexManip files.

    ``source`` may be: our ``.pt`` (from :func:`save_checkpoint`); an original ``.pt`` (its JSON is found
    next to it: same stem, ``model_config.json`` here or one folder up, or the only ``.json``); an
    original ``.json`` (its ``.pt`` is the same-stem file or the only checkpoint in the folder); a
    directory holding either; a ``(json, pt)`` pair; or a bare name looked up in ``weights_dir``
    (default ``$VTDEX_WEIGHTS_DIR/<name>/``, else ``~/.cache/vtdexmanip/weights/<name>/``). ``config_path`` forces the JSON.

    The model is returned in eval mode (``freeze=True`` also turns off gradients). With
    ``return_payload=True`` the loaded checkpoint dict (minus the state dict) is returned as well.

    Raises ``FileNotFoundError`` when no weights are found and ``ValueError`` when the file does not
    fit the architecture (missing / unexpected keys, wrong shapes, unreadable config).
    """
    wdir = Path(weights_dir).expanduser() if weights_dir is not None else weights_root()
    ckpt_path, json_path = _resolve_weight_files(source, config_path, wdir)
    payload = read_weights_file(ckpt_path, map_location)

    ours = isinstance(payload, Mapping) and isinstance(payload.get("config"), Mapping) and "kind" in payload["config"]
    if ours:
        try:
            model = MODEL_CLASSES[_kind_key(payload["config"]["kind"])](config_from_dict(payload["config"]))
        except (TypeError, ValueError) as err:
            raise ValueError(f"{ckpt_path}: invalid model config: {err}") from err
        _strict_load(model, _extract_state_dict(payload, ckpt_path), ckpt_path)
    else:
        if json_path is None:
            json_path = _find_original_json(ckpt_path)
        if json_path is None:
            raise FileNotFoundError(
                f"{ckpt_path} is not a vtdexmanip checkpoint, and no original JSON config was found next to it "
                f"(looked for {ckpt_path.with_suffix('.json').name} and model_config.json). Put the .json beside "
                f"the .pt in {DEFAULT_WEIGHTS_DIR}/<name>/ or pass config_path / --weights PATH."
            )
        try:
            raw_cfg = json.loads(json_path.read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise ValueError(f"could not read model config {json_path}: {err}") from err
        cfg = config_from_original_json(raw_cfg, json_path)
        model = MODEL_CLASSES[cfg.kind](cfg)
        mapped, origin, fixed, unknown = map_original_state_dict(_extract_state_dict(payload, ckpt_path))
        _strict_load(model, mapped, ckpt_path, origin, unknown)
        _check_fixed_buffers(model, fixed, ckpt_path)

    model.eval()
    if freeze:
        model.requires_grad_(False)
    model.checkpoint_path = str(ckpt_path)
    if return_payload:
        info = {k: v for k, v in payload.items() if k != "model_state_dict"} if isinstance(payload, Mapping) else {}
        if json_path is not None:
            info.setdefault("config_path", str(json_path))
        return model, info
    return model
