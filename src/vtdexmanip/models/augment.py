"""Batched image augmentation for sim-to-real (paper appendix C.2), on torch uint8 (N, H, W, 3) tensors.

Per image, independently:

1. **random perspective**: each of the four corners of the source image moves inwards by a uniform
   offset in [0, ``perspective``] pixels per axis (30 at 224 px, scaled with the image size), and the
   quadrilateral is warped back onto the full frame (a homography per image, one `grid_sample` for the
   batch, bilinear), so no empty borders appear;
2. **contrast and lightness**: contrast ``c`` uniform in [-20, 20] and lightness ``l`` in [-30, 30],
   ``x' = F(c) * (x - 128) + 128 + l`` with the usual contrast-correction factor
   ``F(c) = 259 (c + 255) / (255 (259 - c))`` (the paper gives the ranges, not the formula);
3. **pixel noise**: uniform noise in [-5, 5] per pixel and channel, then clipped to [0, 255].

Per-episode object colours, the fourth item of the paper's list, are drawn in the simulator
(`tasks.randomization.DRConfig.object_colors`). Draws come from a `torch.Generator` seeded by the
caller, whose state is saved with a distillation checkpoint.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch
import torch.nn as nn


@dataclass
class AugmentConfig:
    pixel_noise: float = 5.0
    """Uniform noise amplitude per pixel and channel (0-255 units)."""
    perspective: float = 30.0
    """Largest inward corner offset in pixels at ``reference_size`` (scaled to the image size)."""
    contrast: float = 20.0
    lightness: float = 30.0
    reference_size: int = 224

    def validate(self) -> "AugmentConfig":
        for name in ("pixel_noise", "perspective", "contrast", "lightness"):
            v = float(getattr(self, name))
            if not (v >= 0):
                raise ValueError(f"image augmentation: {name} must be >= 0, got {v}")
        if self.contrast >= 255:
            raise ValueError(f"image augmentation: contrast must be < 255, got {self.contrast}")
        if self.reference_size < 1:
            raise ValueError(f"image augmentation: reference_size must be >= 1, got {self.reference_size}")
        return self

    @classmethod
    def from_dict(cls, data: dict | None) -> "AugmentConfig":
        data = dict(data or {})
        unknown = sorted(set(data) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise ValueError(f"unknown image augmentation option(s) {unknown}")
        return cls(**data).validate()


def contrast_factor(c: torch.Tensor) -> torch.Tensor:
    return 259.0 * (c + 255.0) / (255.0 * (259.0 - c))


def homographies(src: torch.Tensor, dst: torch.Tensor) -> torch.Tensor:
    """(N, 3, 3) homographies H with H @ [dst, 1] ~ [src, 1], from (N, 4, 2) corner correspondences."""
    n = src.shape[0]
    x, y = dst[..., 0], dst[..., 1]
    u, v = src[..., 0], src[..., 1]
    zeros, ones = torch.zeros_like(x), torch.ones_like(x)
    rows_u = torch.stack([x, y, ones, zeros, zeros, zeros, -u * x, -u * y], dim=-1)
    rows_v = torch.stack([zeros, zeros, zeros, x, y, ones, -v * x, -v * y], dim=-1)
    a = torch.cat([rows_u, rows_v], dim=1)  # (N, 8, 8)
    b = torch.cat([u, v], dim=1).unsqueeze(-1)  # (N, 8, 1)
    h = torch.linalg.solve(a, b).squeeze(-1)
    return torch.cat([h, torch.ones(n, 1, dtype=h.dtype, device=h.device)], dim=1).view(n, 3, 3)


class ImageAugment(nn.Module):
    """Augments a batch of uint8 (N, H, W, 3) images; returns uint8 of the same shape."""

    def __init__(self, config: AugmentConfig | None = None, seed: int = 0):
        super().__init__()
        self.config = (config or AugmentConfig()).validate()
        self.generator = torch.Generator().manual_seed(int(seed))

    def _uniform(self, shape, low, high) -> torch.Tensor:
        return torch.rand(shape, generator=self.generator, dtype=torch.float32) * (high - low) + low

    @torch.no_grad()
    def forward(self, images: torch.Tensor) -> torch.Tensor:
        if images.dtype != torch.uint8 or images.ndim != 4 or images.shape[-1] != 3:
            raise ValueError(f"ImageAugment expects uint8 images (N, H, W, 3), got {images.dtype} "
                             f"{tuple(images.shape)}")
        n, h, w, _ = images.shape
        if n == 0:
            return images
        cfg = self.config
        x = images.permute(0, 3, 1, 2).float()
        d = cfg.perspective * min(h, w) / cfg.reference_size
        if d > 0:
            x = self._perspective(x, d)
        if cfg.contrast > 0 or cfg.lightness > 0:
            c = self._uniform((n, 1, 1, 1), -cfg.contrast, cfg.contrast)
            lum = self._uniform((n, 1, 1, 1), -cfg.lightness, cfg.lightness)
            x = contrast_factor(c) * (x - 128.0) + 128.0 + lum
        if cfg.pixel_noise > 0:
            x = x + self._uniform(x.shape, -cfg.pixel_noise, cfg.pixel_noise)
        out = x.clamp_(0.0, 255.0).round_().to(torch.uint8).permute(0, 2, 3, 1).contiguous()
        return out.to(images.device)

    def _perspective(self, x: torch.Tensor, d: float) -> torch.Tensor:
        n, _, h, w = x.shape
        corners = torch.tensor([[0.0, 0.0], [w - 1.0, 0.0], [w - 1.0, h - 1.0], [0.0, h - 1.0]])
        inward = torch.tensor([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])
        offsets = self._uniform((n, 4, 2), 0.0, d)
        src = corners.unsqueeze(0) + inward.unsqueeze(0) * offsets  # where the output's corners sample from
        dst = corners.unsqueeze(0).expand(n, 4, 2)
        hom = homographies(src.double(), dst.double()).float()  # output pixel -> source pixel
        ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32),
                                indexing="ij")
        pts = torch.stack([xs, ys, torch.ones_like(xs)], dim=-1).view(1, -1, 3)  # (1, HW, 3)
        mapped = pts @ hom.transpose(1, 2)  # (N, HW, 3)
        uv = mapped[..., :2] / mapped[..., 2:3]
        gx = 2.0 * uv[..., 0] / max(w - 1, 1) - 1.0
        gy = 2.0 * uv[..., 1] / max(h - 1, 1) - 1.0
        grid = torch.stack([gx, gy], dim=-1).view(n, h, w, 2)
        return nn.functional.grid_sample(x, grid, mode="bilinear", padding_mode="border", align_corners=True)

    def get_state(self) -> torch.Tensor:
        return self.generator.get_state()

    def set_state(self, state: torch.Tensor) -> None:
        self.generator.set_state(state)


class AugmentedPipeline(nn.Module):
    """Augments the ``image`` group, then runs the method's feature pipeline (frozen encoders) on it."""

    def __init__(self, augment: ImageAugment, inner: nn.Module | None = None):
        super().__init__()
        self.augment = augment
        self.inner = inner

    @property
    def active(self) -> bool:
        return True

    def forward(self, td):
        if "image" in td.keys():
            td = td.clone(recurse=False)
            td["image"] = self.augment(td["image"])
        if self.inner is not None and getattr(self.inner, "active", False):
            td = self.inner(td)
        return td
