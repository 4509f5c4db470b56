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
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any, ClassVar, Mapping

import torch
import torch.nn as nn

from .mae_blocks import (Block, RMSNorm, SensorwiseLinear, _unshuffle, init_linear_layers, normalized_pixel_targets,
                         patchify, random_masking, sincos_2d, tactile_sincos)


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
        init_linear_layers(self)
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
