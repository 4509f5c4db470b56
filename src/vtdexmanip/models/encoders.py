"""The observation-side feature pipeline of the representation methods.

Frozen encoders (our MAEs, the public vision backbones) run here, batched over envs under
`torch.inference_mode`, once per frame: the TensorDict handed to rsl_rl then holds their
features (``vt_feat``, ``vis_feat``, ``tac_feat``) instead of images, so the rollout buffer
stays small. Trainable encoders live in the policy (`rl/policy.py`).

Weights come only from local files: ``--weights NAME=PATH`` or
``~/.cache/vtdexmanip/weights/<name>/`` (root overridable with ``VTDEX_WEIGHTS_DIR``). A
missing file raises an error that says where to put it. ``random_weights=True`` builds the
architectures untrained, for smoke tests only (the run's config records it).
"""

from __future__ import annotations

import os
import warnings

import torch
import torch.nn as nn
from tensordict import TensorDict

from ..constants import IMAGENET_MEAN, IMAGENET_STD
from .checkpoints import weights_root
from .methods import METHODS, Method

MAE_KINDS = {"vt_mae": "vt", "v_mae": "v", "t_mae": "t"}
MAE_PUBLISHED = ("produce it with `vtdex pretrain --model {kind}` (encoder.pt in the output folder) or use the "
                 "released VTDexManip encoder (JSON config + .pt)")


def uint8_to_normalized(images: torch.Tensor, size: int | None = None, mean=IMAGENET_MEAN, std=IMAGENET_STD):
    """(N, H, W, 3) uint8 -> (N, 3, S, S) float, ImageNet-normalised; resized only when H != S."""
    x = images.permute(0, 3, 1, 2).float().div_(255.0)
    if size is not None and (x.shape[-1] != size or x.shape[-2] != size):
        x = nn.functional.interpolate(x, size=(size, size), mode="bilinear", antialias=True, align_corners=False)
    m = torch.tensor(mean, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
    s = torch.tensor(std, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
    return (x - m) / s


def _weight_path(name: str, weights: dict[str, str] | None) -> str | None:
    if weights and name in weights:
        return weights[name]
    folder = os.path.join(weights_root(), name)
    return folder if os.path.isdir(folder) and os.listdir(folder) else None


def _present(name: str) -> bool:
    if name in MAE_KINDS:
        return _weight_path(name, None) is not None
    from .vision import list_backbones

    return any(row["name"] == name and row["present"] for row in list_backbones())


def weights_status(method: Method) -> str:
    names = method.weight_names()
    if not names:
        return "not needed"
    present = [n for n in names if _present(n)]
    return "present" if len(present) == len(names) else f"missing: {', '.join(n for n in names if n not in present)}"


def method_table() -> list[dict]:
    """`vtdex methods`: one row per method, with whether its weights are present."""
    rows = []
    for m in METHODS.values():
        rows.append({
            "method": m.name, "display": m.display, "modalities": list(m.modalities),
            "vision_encoder": m.vision, "tactile_encoder": m.tactile, "pretrained": m.pretrained,
            "joint_pretraining": m.joint_pretraining, "frozen": m.frozen, "feature_dim": m.feature_dim,
            "needs_images": m.needs_images, "weights": weights_status(m),
        })
    return rows


def load_mae_encoder(name: str, image_size: int, weights: dict[str, str] | None, random_weights: bool):
    from . import vt_mae

    kind = MAE_KINDS[name]
    path = _weight_path(name, weights)
    if path is None:
        if not random_weights:
            where = os.path.join(weights_root(), name)
            raise FileNotFoundError(f"no weights for {name}: put them in {where}/ or pass --weights {name}=PATH; "
                                    + MAE_PUBLISHED.format(kind=kind))
        warnings.warn(f"{name}: using RANDOM weights (smoke test only)", RuntimeWarning, stacklevel=2)
        model = vt_mae.build_mae(kind, img_size=image_size) if kind != "t" else vt_mae.build_mae(kind)
    else:
        model = vt_mae.load_mae(path)
        if kind != "t" and model.config.img_size != image_size:
            # same weights on another grid: the fixed sin-cos positions are recomputed for it
            cfg = vt_mae.config_to_dict(model)
            cfg["img_size"] = image_size
            small = type(model)(vt_mae.config_from_dict(cfg))
            small.load_state_dict(model.state_dict(), strict=True)
            model = small
    model.eval()
    for p in model.parameters():
        p.requires_grad_(False)
    return model


def frozen_features(enc, image, tactile) -> dict:
    """The frozen encoders' features of one batch: `enc` has `vt`, `v`, `backbone`, `t` (each None or a
    module) and `image_size`; uint8 images, tactile bits. Used by FeaturePipeline and the exported policy."""
    out = {}
    if enc.vt is not None:
        out["vt_feat"] = enc.vt.representation(uint8_to_normalized(image, enc.image_size), tactile, mode="cls").float()
    if enc.v is not None:
        out["vis_feat"] = enc.v.representation(uint8_to_normalized(image, enc.image_size), mode="cls").float()
    if enc.backbone is not None:
        out["vis_feat"] = enc.backbone(image).float()
    if enc.t is not None:
        out["tac_feat"] = enc.t.representation(tactile=tactile, mode="cls").float()
    return out


class FeaturePipeline(nn.Module):
    """Maps the env's TensorDict (proprio, tactile, image, ...) to the policy's groups."""

    def __init__(self, method: Method, image_size: int = 224, weights: dict[str, str] | None = None,
                 random_weights: bool = False, bf16: bool = False):
        super().__init__()
        self.method = method
        self.image_size = image_size
        self.bf16 = bf16
        self.vt = self.v = self.t = self.backbone = None
        vision = method.vision
        if vision == "vt_mae":
            self.vt = load_mae_encoder("vt_mae", image_size, weights, random_weights)
        elif vision == "v_mae":
            self.v = load_mae_encoder("v_mae", image_size, weights, random_weights)
        elif vision not in (None, "resnet18_scratch"):
            from .vision import build_backbone

            path = (weights or {}).get(vision)
            if path is None and random_weights:
                warnings.warn(f"{vision}: using RANDOM weights (smoke test only)", RuntimeWarning, stacklevel=2)
            # weights="default" reads ~/.cache/vtdexmanip/weights/<name>/<file> and says where to put it if missing
            self.backbone = build_backbone(vision, weights=path if path else (None if random_weights else "default"),
                                           frozen=True, input_size=image_size)
        if method.tactile == "t_mae":
            self.t = load_mae_encoder("t_mae", image_size, weights, random_weights)

    @property
    def active(self) -> bool:
        return any(m is not None for m in (self.vt, self.v, self.t, self.backbone))

    def _autocast(self):
        return torch.autocast("cpu" if not torch.cuda.is_available() else "cuda", dtype=torch.bfloat16,
                              enabled=self.bf16)

    @torch.inference_mode()
    def forward(self, td: TensorDict) -> TensorDict:
        if not self.active:
            return td
        # masking happens in the env (zero pixels / zero bits, as the benchmark does), not here
        out = {k: v for k, v in td.items() if k != "image" or self.method.vision == "resnet18_scratch"}
        with self._autocast():
            out.update(frozen_features(self, td["image"] if "image" in td.keys() else None,
                                       td["tactile"] if "tactile" in td.keys() else None))
        return TensorDict(out, batch_size=td.batch_size, device=td.device)
