"""Saving and loading the MAEs: our checkpoint format and the files released with VTDexManip.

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

import json
import os
import re
from pathlib import Path
from typing import Any, Mapping, Sequence

import torch
import torch.nn as nn

from ..atomic import atomic_torch_save
from .checkpoints import DEFAULT_WEIGHTS_ROOT as DEFAULT_WEIGHTS_DIR
from .checkpoints import MAE_FORMAT as CHECKPOINT_FORMAT
from .checkpoints import extract_state_dict, fmt_shape, mismatch_lines, origin_namer, read_weights_file
from .checkpoints import strip_wrappers as _strip_wrappers
from .checkpoints import weights_root
from .mae import MODEL_CLASSES, _BackboneConfig, _kind_key, _MAEBase, _make_config, config_from_dict, config_to_dict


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
