"""The representation methods and what each one feeds the policy."""

from __future__ import annotations

from dataclasses import dataclass

from ..rl.policy import ProprioTactileModel


@dataclass(frozen=True)
class Method:
    name: str
    modalities: tuple[str, ...]
    obs_groups: tuple[str, ...]
    model_class: type | None  # None: rsl_rl's plain MLPModel on the concatenated groups
    pretrained: bool = False
    description: str = ""


METHODS: dict[str, Method] = {
    "base": Method("base", ("proprio",), ("proprio",), None, description="proprioception only (48-d per hand)"),
    "t": Method("t", ("proprio", "tactile"), ("proprio", "tactile"), ProprioTactileModel,
                description="tactile MLP 20-128-256-128 from scratch + proprioception projected to 128"),
}

PLANNED = ("vt_joint_pretrain", "v_pretrain_t_pretrain", "v_pretrain", "t_pretrain", "v_mvp", "v_voltron", "v_r3m",
           "v_clip", "v_resnet", "vt_mvp", "vt_voltron", "vt_r3m", "vt_clip", "vt_resnet", "v_t", "v")


def get_method(name: str) -> Method:
    key = name.lower().replace("-", "_").replace("+", "_")
    if key in METHODS:
        return METHODS[key]
    if key in PLANNED:
        raise NotImplementedError(f"method {name!r} needs image observations, which this version does not have yet; "
                                  f"available methods: {', '.join(METHODS)}")
    raise ValueError(f"unknown method {name!r}; available methods: {', '.join(METHODS)}")
