"""The 18 representation methods of the benchmark and what each one feeds the policy.

A method names a visual encoder (ours or a public one, frozen or trained end to end) and a
tactile encoder (pretrained transformer, a from-scratch MLP or a linear map). Frozen
encoders run in the observation pipeline (`models/encoders.py`) so the rollout buffer holds
their features; trainable ones (the ResNet18 of ``V`` and ``V+T``, the tactile MLPs, the
projections and Voltron's attention pooling) live in the policy (`rl/policy.py`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class Method:
    name: str
    """Command-line id, e.g. ``vt_joint_pretrain``."""
    display: str
    """The paper's name, e.g. ``VT-JointPretrain``."""
    vision: str | None = None
    """Visual encoder: vt_mae (joint), v_mae, mvp, voltron, r3m, clip, resnet18 (frozen, pretrained) or
    resnet18_scratch (trained end to end)."""
    tactile: str | None = None
    """Tactile encoder: vt_mae (inside the joint model), t_mae (pretrained), mlp or linear (from scratch)."""
    description: str = ""

    @property
    def modalities(self) -> tuple[str, ...]:
        mods = ["proprio"]
        if self.vision:
            mods.append("vision")
        if self.tactile:
            mods.append("tactile")
        return tuple(mods)

    @property
    def needs_images(self) -> bool:
        return self.vision is not None

    @property
    def pretrained(self) -> bool:
        return self.vision not in (None, "resnet18_scratch") or self.tactile in ("t_mae", "vt_mae")

    @property
    def joint_pretraining(self) -> bool:
        return self.vision == "vt_mae"

    @property
    def frozen(self) -> bool:
        """Whether the perception backbone is frozen (projection heads always train)."""
        return self.vision != "resnet18_scratch" and (self.vision is not None or self.tactile == "t_mae")

    @property
    def obs_groups(self) -> tuple[str, ...]:
        """Observation groups the policy reads (after the feature pipeline)."""
        groups = ["proprio"]
        if self.vision == "vt_mae":
            groups.append("vt_feat")
        elif self.vision == "resnet18_scratch":
            groups.append("image")
        elif self.vision is not None:
            groups.append("vis_feat")
        if self.tactile == "t_mae":
            groups.append("tac_feat")
        elif self.tactile in ("mlp", "linear"):
            groups.append("tactile")
        return tuple(groups)

    @property
    def feature_dim(self) -> int:
        """Size of the latent fed to the actor/critic MLP: 128 per encoder branch (the joint VT model is one)."""
        return 128 * len(self.obs_groups) if self.name != "base" else 0

    def weight_names(self) -> list[str]:
        names = []
        if self.vision and self.vision != "resnet18_scratch":
            names.append(self.vision)
        if self.tactile == "t_mae":
            names.append("t_mae")
        return names


_PUBLIC = {"mvp": "MVP", "voltron": "Voltron", "r3m": "R3M", "clip": "CLIP", "resnet18": "ResNet"}

METHODS: dict[str, Method] = {}


def _add(m: Method) -> None:
    METHODS[m.name] = m


_add(Method("vt_joint_pretrain", "VT-JointPretrain", "vt_mae", "vt_mae",
            "our joint visual-tactile MAE (ViT-S), CLS feature, frozen"))
_add(Method("v_pretrain_t_pretrain", "V-Pretrain+T-Pretrain", "v_mae", "t_mae",
            "separately pretrained visual and tactile MAEs, CLS features, frozen"))
_add(Method("v_pretrain", "V-Pretrain", "v_mae", None, "our visual MAE (ViT-S), frozen"))
_add(Method("t_pretrain", "T-Pretrain", None, "t_mae", "our tactile MAE (20 tokens), frozen"))
for key, disp in _PUBLIC.items():
    _add(Method(f"v_{key}", f"V-{disp}", key, None, f"frozen {disp} visual encoder"))
for key, disp in _PUBLIC.items():
    _add(Method(f"vt_{key}", f"V-{disp}+T", key, "mlp", f"frozen {disp} visual encoder + tactile MLP from scratch"))
_add(Method("v_t", "V+T", "resnet18_scratch", "linear", "ResNet18 trained end to end + tactile linear map"))
_add(Method("v", "V", "resnet18_scratch", None, "ResNet18 trained end to end"))
_add(Method("t", "T", None, "mlp", "tactile MLP 20-128-256-128 from scratch"))
_add(Method("base", "Base", None, None, "proprioception only"))

_ALIASES = {m.display.lower().replace("-", "_").replace("+", "_"): m.name for m in METHODS.values()}


def get_method(name: str) -> Method:
    key = name.strip().lower().replace("-", "_").replace("+", "_")
    key = _ALIASES.get(key, key)
    if key in METHODS:
        return METHODS[key]
    import difflib

    close = difflib.get_close_matches(key, list(METHODS), n=1)
    hint = f" Did you mean {close[0]!r}?" if close else ""
    raise ValueError(f"unknown method {name!r}; available methods: {', '.join(METHODS)}.{hint}")


__all__ = ["Method", "METHODS", "get_method", "asdict"]
