"""Transformer building blocks of the MAEs (and of Voltron's encoder, `vision.py`): pre-RMSNorm blocks
with multi-head self-attention, SwishGLU feed-forward and LayerScale; fixed sin-cos position embeddings;
patches, normalised pixel targets and random masking."""

from __future__ import annotations

import math
from typing import Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F


# =====================================================================================
# Building blocks
# =====================================================================================


def init_linear_layers(module: nn.Module) -> None:
    """Xavier-uniform weights and zero biases for every Linear layer of `module` (in module order)."""
    for m in module.modules():
        if isinstance(m, nn.Linear):
            nn.init.xavier_uniform_(m.weight)
            if m.bias is not None:
                nn.init.zeros_(m.bias)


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
