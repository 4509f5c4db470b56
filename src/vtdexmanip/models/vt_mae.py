"""Masked autoencoders of the VTDexManip pretraining stage (ViTac MAE), in plain PyTorch: `VTMAE`
(VT-JointPretrain: image patches and 20 tactile tokens through one joint encoder and decoder), `VMAE`
(V-Pretrain, image only) and `TMAE` (T-Pretrain, tactile only).

This module is the public face of three files: `mae_blocks.py` (transformer blocks, position embeddings,
patches and masking), `mae.py` (configs and models) and `mae_io.py` (our checkpoints and the released
VTDexManip files).
"""

from __future__ import annotations

from .mae_blocks import (RMSNorm, LayerScale, SwishGLU, Attention, Block, SensorwiseLinear, sincos_1d, sincos_2d,
                         tactile_sincos, patchify, unpatchify, normalized_pixel_targets,
                         denormalize_pixel_predictions, random_masking)
from .mae import (VTMAEConfig, VMAEConfig, TMAEConfig, MAEOutput, VTMAE, VMAE, TMAE, MODEL_CLASSES, build_mae,
                  config_to_dict, config_from_dict, adamw_param_groups)
from .mae_io import (config_from_original_json, map_original_state_dict, ORIGINAL_KEY_MAP, ORIGINAL_FIXED_BUFFERS,
                     save_checkpoint, load_mae, CHECKPOINT_FORMAT, DEFAULT_WEIGHTS_DIR)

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
