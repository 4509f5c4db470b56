"""`rsl_rl` model classes for the representation methods.

Every method projects each modality's feature to 128 and proprioception to 128
(`state_enc`, a linear map as in the benchmark), concatenates them and feeds the result to
the actor or critic MLP. `base` feeds the raw proprioception straight to the MLP.
"""

from __future__ import annotations

import torch
import torch.nn as nn
from rsl_rl.models import MLPModel
from tensordict import TensorDict

EMB_DIM = 128


class TactileMLP(nn.Module):
    """The benchmark's from-scratch tactile encoder: 20 -> 128 -> 256 -> 128 with ReLU."""

    def __init__(self, num_pads: int = 20, out_dim: int = EMB_DIM):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(num_pads, 128), nn.ReLU(), nn.Linear(128, 256), nn.ReLU(),
                                 nn.Linear(256, out_dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class ProprioTactileModel(MLPModel):
    """Proprioception projected to 128 and tactile bits through `TactileMLP`, then the MLP.

    Reads the observation groups ``proprio`` and ``tactile`` (both must be in the model's
    observation set).
    """

    def __init__(self, obs: TensorDict, obs_groups: dict[str, list[str]], obs_set: str, output_dim: int,
                 emb_dim: int = EMB_DIM, **kwargs):
        groups = obs_groups[obs_set]
        for needed in ("proprio", "tactile"):
            if needed not in groups:
                raise ValueError(f"ProprioTactileModel needs observation group {needed!r} in {obs_set!r}, got {groups}")
        self._emb_dim = emb_dim
        super().__init__(obs, obs_groups, obs_set, output_dim, **kwargs)
        self.state_enc = nn.Linear(obs["proprio"].shape[-1], emb_dim)
        self.tactile_enc = TactileMLP(obs["tactile"].shape[-1], emb_dim)

    def _get_latent_dim(self) -> int:
        return 2 * self._emb_dim

    def get_latent(self, obs: TensorDict, masks=None, hidden_state=None) -> torch.Tensor:
        return torch.cat([self.state_enc(obs["proprio"]), self.tactile_enc(obs["tactile"])], dim=-1)

    def as_jit(self) -> nn.Module:
        return _ExportProprioTactile(self)

    def as_onnx(self, verbose: bool) -> nn.Module:
        return _ExportProprioTactile(self)


class _ExportProprioTactile(nn.Module):
    """Deterministic actor on (proprio, tactile) tensors, for TorchScript / ONNX export."""

    def __init__(self, model: ProprioTactileModel):
        super().__init__()
        import copy

        self.state_enc = copy.deepcopy(model.state_enc)
        self.tactile_enc = copy.deepcopy(model.tactile_enc)
        self.mlp = copy.deepcopy(model.mlp)
        self.proprio_dim = model.state_enc.in_features
        self.tactile_dim = model.tactile_enc.net[0].in_features

    def forward(self, proprio: torch.Tensor, tactile: torch.Tensor) -> torch.Tensor:
        return self.mlp(torch.cat([self.state_enc(proprio), self.tactile_enc(tactile)], dim=-1))

    def get_dummy_inputs(self):
        return (torch.zeros(1, self.proprio_dim), torch.zeros(1, self.tactile_dim))

    @property
    def input_names(self):
        return ["proprio", "tactile"]

    @property
    def output_names(self):
        return ["actions"]
