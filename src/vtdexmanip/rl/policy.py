"""`rsl_rl` model classes for the representation methods.

`FusionModel` projects each modality to 128 and proprioception to 128 (`state_enc`, a linear
map as in the benchmark; for hand-over the privileged state joins the proprioception),
concatenates them and feeds the actor or critic MLP. Which branch a group gets:

    proprio (+ privileged)      Linear(d, 128)
    tactile                     TactileMLP 20-128-256-128 (method T, V-*+T) or Linear(20, 128) (V+T)
    vt_feat / vis_feat / tac_feat (frozen features, B x d)   Linear(d, 128)
    vis_feat as tokens (Voltron, B x 196 x 384)               MAPBlock pooling + Linear(384, 128)
    image (uint8 B x H x W x 3)  ResNet18 trained end to end + Linear(512, 128) (methods V, V+T)

`base` uses rsl_rl's plain `MLPModel` on the raw proprioception, as the benchmark does.
"""

from __future__ import annotations

import copy

import torch
import torch.nn as nn
from rsl_rl.models import MLPModel
from tensordict import TensorDict

from ..constants import IMAGENET_MEAN, IMAGENET_STD

EMB_DIM = 128
FEATURE_GROUPS = ("vt_feat", "vis_feat", "tac_feat")


class TactileMLP(nn.Module):
    """The benchmark's from-scratch tactile encoder: 20 -> 128 -> 256 -> 128 with ReLU."""

    def __init__(self, num_pads: int = 20, out_dim: int = EMB_DIM):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(num_pads, 128), nn.ReLU(), nn.Linear(128, 256), nn.ReLU(),
                                 nn.Linear(256, out_dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class ScratchResNet(nn.Module):
    """A randomly initialised torchvision ResNet18 (fc removed) on uint8 images, trained end to end.

    BatchNorm uses running statistics while acting (inference mode) and batch statistics in
    the PPO update, as in the benchmark.
    """

    def __init__(self, out_dim: int = EMB_DIM):
        super().__init__()
        import torchvision

        net = torchvision.models.resnet18(weights=None)
        net.fc = nn.Identity()
        self.net = net
        self.proj = nn.Linear(512, out_dim)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        x = (images.permute(0, 3, 1, 2).float() / 255.0 - self.mean) / self.std
        if torch.is_inference_mode_enabled() and self.training:
            self.net.eval()
            try:
                return self.proj(self.net(x))
            finally:
                self.net.train()
        return self.proj(self.net(x))


class TokenPooling(nn.Module):
    """Voltron's learned multi-head attention pooling over patch tokens, then a projection."""

    def __init__(self, dim: int, out_dim: int = EMB_DIM, n_heads: int = 6):
        super().__init__()
        from ..models.vision import MAPBlock

        self.pool = MAPBlock(dim, n_heads)
        self.proj = nn.Linear(dim, out_dim)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        return self.proj(self.pool(tokens))


class FusionModel(MLPModel):
    """Per-modality encoders + projections, concatenated, then the actor/critic MLP."""

    def __init__(self, obs: TensorDict, obs_groups: dict[str, list[str]], obs_set: str, output_dim: int,
                 tactile_encoder: str = "mlp", emb_dim: int = EMB_DIM, **kwargs):
        groups = list(obs_groups[obs_set])
        if "proprio" not in groups:
            raise ValueError(f"FusionModel needs the 'proprio' group in {obs_set!r}, got {groups}")
        if tactile_encoder not in ("mlp", "linear"):
            raise ValueError(f"tactile_encoder must be 'mlp' or 'linear', got {tactile_encoder!r}")
        self._emb_dim = emb_dim
        self._state_groups = [g for g in ("proprio", "privileged") if g in groups]
        self._branch_groups = [g for g in groups if g not in self._state_groups]
        super().__init__(obs, obs_groups, obs_set, output_dim, **kwargs)
        state_dim = sum(obs[g].shape[-1] for g in self._state_groups)
        self.state_enc = nn.Linear(state_dim, emb_dim)
        branches = {}
        for g in self._branch_groups:
            shape = obs[g].shape[1:]
            if g == "tactile":
                branches[g] = TactileMLP(shape[-1], emb_dim) if tactile_encoder == "mlp" else nn.Linear(shape[-1],
                                                                                                       emb_dim)
            elif g == "image":
                branches[g] = ScratchResNet(emb_dim)
            elif g in FEATURE_GROUPS and len(shape) == 1:
                branches[g] = nn.Linear(shape[0], emb_dim)
            elif g in FEATURE_GROUPS and len(shape) == 2:
                branches[g] = TokenPooling(shape[-1], emb_dim)
            else:
                raise ValueError(f"FusionModel has no encoder for observation group {g!r} of shape {tuple(shape)}")
        self.branches = nn.ModuleDict(branches)

    def _get_obs_dim(self, obs, obs_groups, obs_set):
        return list(obs_groups[obs_set]), 0  # images and tokens are not flat: dims are handled per branch

    def _get_latent_dim(self) -> int:
        return self._emb_dim * (1 + len(self._branch_groups))

    def get_latent(self, obs: TensorDict, masks=None, hidden_state=None) -> torch.Tensor:
        state = torch.cat([obs[g] for g in self._state_groups], dim=-1)
        parts = [self.state_enc(state)] + [self.branches[g](obs[g]) for g in self._branch_groups]
        return torch.cat(parts, dim=-1)

    def update_normalization(self, obs: TensorDict) -> None:
        pass

    def as_jit(self) -> nn.Module:
        return _ExportFusion(self)

    def as_onnx(self, verbose: bool) -> nn.Module:
        return _ExportFusion(self)


class _ExportFusion(nn.Module):
    """Deterministic actor on the model's observation groups (in order), for TorchScript / ONNX export."""

    def __init__(self, model: FusionModel):
        super().__init__()
        self.groups = list(model._state_groups) + list(model._branch_groups)
        self.n_state = len(model._state_groups)
        self.state_enc = copy.deepcopy(model.state_enc)
        self.branches = nn.ModuleList([copy.deepcopy(model.branches[g]) for g in model._branch_groups])
        self.mlp = copy.deepcopy(model.mlp)
        self.dims = [model.state_enc.in_features]

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        state = torch.cat(list(inputs[: self.n_state]), dim=-1)
        parts = [self.state_enc(state)] + [b(x) for b, x in zip(self.branches, inputs[self.n_state:])]
        return self.mlp(torch.cat(parts, dim=-1))

    @property
    def input_names(self):
        return self.groups

    @property
    def output_names(self):
        return ["actions"]


def _original_gaussian():
    from rsl_rl.modules.distribution import GaussianDistribution
    from torch.distributions import Normal

    class OriginalGaussian(GaussianDistribution):
        """The original benchmark's action distribution (facts section 4): a learnable sigma = exp(log_std) per
        action, used as the Cholesky factor of a diagonal covariance ``diag(sigma**2)``, so that the actions' std
        is sigma**2 (0.64 at init_std 0.8); the KL that sets the adaptive learning rate is computed as if the std
        were sigma. `params` and `std` report the actions' std (sigma**2)."""

        def update(self, mlp_output: torch.Tensor) -> None:
            log_sigma = self.log_std_param.clamp(self.log_std_range[0], self.log_std_range[1])
            self._distribution = Normal(mlp_output, torch.exp(2.0 * log_sigma))

        def kl_divergence(self, old_params, new_params) -> torch.Tensor:
            (old_mean, old_std), (new_mean, new_std) = old_params, new_params
            return torch.distributions.kl_divergence(Normal(old_mean, old_std.sqrt()),
                                                     Normal(new_mean, new_std.sqrt())).sum(dim=-1)

    return OriginalGaussian


def distribution_class(exploration: str):
    """The rsl_rl distribution class of a PPO preset's `exploration` ("original" or "rsl")."""
    if exploration == "original":
        return OriginalGaussian
    if exploration == "rsl":
        from rsl_rl.modules.distribution import GaussianDistribution

        return GaussianDistribution
    raise ValueError(f"exploration must be 'original' or 'rsl', got {exploration!r} (--ppo-set exploration=...)")


OriginalGaussian = _original_gaussian()
