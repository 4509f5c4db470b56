"""Tests for vtdexmanip.models.vt_mae (ViTac masked autoencoders: VT / V / T)."""

from __future__ import annotations

import json
import math
import re
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

try:
    import vtdexmanip  # noqa: F401
except ImportError:  # running from a checkout without an installed package
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from vtdexmanip.models.vt_mae import (
    TMAE,
    VMAE,
    VTMAE,
    LayerScale,
    RMSNorm,
    SwishGLU,
    TMAEConfig,
    VMAEConfig,
    VTMAEConfig,
    adamw_param_groups,
    build_mae,
    denormalize_pixel_predictions,
    load_mae,
    normalized_pixel_targets,
    patchify,
    random_masking,
    save_checkpoint,
    sincos_1d,
    sincos_2d,
    unpatchify,
)

torch.set_num_threads(1)

# A tiny backbone for everything that does not need the real size.
SMALL = dict(
    encoder_depth=2, encoder_dim=64, encoder_heads=4, decoder_depth=1, decoder_dim=32, decoder_heads=2
)
SMALL_IMG = dict(img_size=32, patch_size=16)


def small(kind: str, **extra):
    overrides = dict(SMALL)
    if kind in ("vt", "v"):
        overrides.update(SMALL_IMG)
    if kind == "vt":
        overrides["tactile_embed_dim"] = 48
    overrides.update(extra)
    torch.manual_seed(0)
    return build_mae(kind, **overrides)


def batch(model, b: int = 2, seed: int = 1):
    g = torch.Generator().manual_seed(seed)
    img = tac = None
    if model.has_image:
        s = model.config.img_size
        img = torch.randn(b, 3, s, s, generator=g)
    if model.has_tactile:
        tac = (torch.rand(b, model.config.n_tactile, generator=g) > 0.6).float()
    return img, tac


# ----------------------------------------------------------------------------- blocks


def test_rmsnorm_layerscale_swishglu():
    x = torch.randn(3, 5, 8)
    norm = RMSNorm(8)
    with torch.no_grad():
        norm.weight.copy_(torch.linspace(0.5, 2.0, 8))
    expected = x / (x.pow(2).sum(-1, keepdim=True).sqrt() / math.sqrt(8)) * norm.weight
    assert torch.allclose(norm(x), expected, atol=1e-6)
    assert torch.all(norm(torch.zeros(2, 8)) == 0)  # eps clamp, no NaN

    assert torch.all(LayerScale(8).gamma == 0.1)

    mlp = SwishGLU(8, 32)
    assert mlp.fc_in.weight.shape == (64, 8) and mlp.fc_out.weight.shape == (8, 32)
    h = mlp.fc_in(x)
    manual = mlp.fc_out(h[..., :32] * torch.nn.functional.silu(h[..., 32:]))
    assert torch.allclose(mlp(x), manual, atol=1e-6)


def test_initialisation():
    m = small("vt")
    lin = m.encoder_blocks[0].attn.qkv
    bound = math.sqrt(6.0 / (lin.in_features + lin.out_features))
    assert lin.weight.abs().max() <= bound + 1e-6
    for mod in m.modules():
        if isinstance(mod, torch.nn.Linear):
            assert torch.all(mod.bias == 0)
    w = m.patch_embed.weight
    fan_in, fan_out = w[0].numel(), w.shape[0]
    assert w.abs().max() <= math.sqrt(6.0 / (fan_in + fan_out)) + 1e-6
    assert torch.all(m.patch_embed.bias == 0)
    assert torch.all(m.encoder_blocks[1].mlp_scale.gamma == 0.1)
    assert torch.all(m.encoder_norm.weight == 1)
    big = build_mae("vt")  # std check needs enough samples
    for tok in (big.cls_token, big.img_token, big.tactile_token, big.mask_token):
        assert 0.015 < tok.std().item() < 0.025


# ------------------------------------------------------------------ position embeddings


def _mae_reference_2d(dim: int, grid: int) -> np.ndarray:
    """Independent numpy version of the MAE 2-D sin-cos table (w channels first, then h)."""

    def one_d(d, pos):
        omega = 1.0 / 10000 ** (np.arange(d // 2, dtype=np.float64) / (d / 2.0))
        out = np.outer(pos.reshape(-1), omega)
        return np.concatenate([np.sin(out), np.cos(out)], axis=1)

    ww, hh = np.meshgrid(np.arange(grid, dtype=np.float64), np.arange(grid, dtype=np.float64))
    return np.concatenate([one_d(dim // 2, ww), one_d(dim // 2, hh)], axis=1)


def _reference_1d(dim: int, positions) -> np.ndarray:
    omega = 1.0 / 10000 ** (np.arange(dim // 2, dtype=np.float64) / (dim / 2.0))
    out = np.outer(np.asarray(positions, dtype=np.float64), omega)
    return np.concatenate([np.sin(out), np.cos(out)], axis=1)


@pytest.mark.parametrize("grid,dim", [(7, 64), (14, 384)])
def test_sincos_2d_shapes_and_values(grid, dim):
    pe = sincos_2d(dim, grid)
    assert pe.shape == (grid * grid, dim)
    assert np.allclose(pe.numpy(), _mae_reference_2d(dim, grid), atol=1e-6)
    # token (row 0, col 1): first half encodes the column, second half the row
    assert torch.allclose(pe[1, : dim // 2], sincos_1d(dim // 2, [1])[0])
    assert torch.allclose(pe[1, dim // 2 :], sincos_1d(dim // 2, [0])[0])


@pytest.mark.parametrize("img_size,grid", [(112, 7), (224, 14)])
def test_model_position_embeddings_fixed(img_size, grid):
    m = build_mae("v", img_size=img_size, **SMALL)
    assert m.enc_pe_img.shape == (1, grid * grid, 64)
    assert m.dec_pe_img.shape == (1, grid * grid, 32)
    names = {n for n, _ in m.named_parameters()}
    assert not any("pe" in n.split(".")[-1] for n in names)
    assert not m.enc_pe_img.requires_grad and "enc_pe_img" not in m.state_dict()
    assert torch.allclose(m.enc_pe_img[0], sincos_2d(64, grid))
    t = small("t")
    assert t.enc_pe_tac.shape == (1, 20, 64) and not t.enc_pe_tac.requires_grad
    # tactile positions are 1..20 (row 0 of a 21-row table is the CLS slot)
    assert np.allclose(t.enc_pe_tac[0].numpy(), _reference_1d(64, range(1, 21)), atol=1e-6)


# ------------------------------------------------------------------ patches and targets


def test_patchify_order_and_roundtrip():
    img = torch.arange(2 * 3 * 4 * 6, dtype=torch.float32).reshape(2, 3, 4, 6)
    p = patchify(img, 2)
    assert p.shape == (2, 6, 12)
    # patch (row 1, col 2) -> index 1*3+2; element (i, j, c) -> (i*2 + j)*3 + c
    for i in range(2):
        for j in range(2):
            for c in range(3):
                assert p[1, 5, (i * 2 + j) * 3 + c] == img[1, c, 2 + i, 4 + j]
    assert torch.equal(unpatchify(p, 2, (2, 3), 3), img)
    sq = torch.randn(1, 3, 32, 32)
    assert torch.equal(unpatchify(patchify(sq, 16), 16), sq)


def test_normalized_pixel_target_hand_made_patch():
    # one 2×2 RGB patch whose patch vector is 0, 1, ..., 11
    vec = torch.arange(12, dtype=torch.float32)
    img = vec.reshape(1, 2, 2, 3).permute(0, 3, 1, 2)  # (ph, pw, c) order
    patches = patchify(img, 2)
    assert torch.equal(patches[0, 0], vec)
    # mean 5.5, unbiased variance sum((k-5.5)^2)/11 = 143/11 = 13
    expected = (vec - 5.5) / math.sqrt(13.0 + 1e-6)
    assert torch.allclose(normalized_pixel_targets(patches)[0, 0], expected, atol=1e-6)
    # a perfect prediction of the normalised target maps back to the image
    back = denormalize_pixel_predictions(normalized_pixel_targets(patches), img, 2)
    assert torch.allclose(back, img, atol=1e-4)


def test_random_masking_counts_and_restore():
    x = torch.randn(3, 196, 8)
    vis, mask, restore = random_masking(x, 0.75, torch.Generator().manual_seed(0))
    assert vis.shape == (3, 49, 8)
    assert torch.all(mask.sum(1) == 147)
    # the visible tokens are exactly the unmasked positions
    for b in range(3):
        kept = x[b, mask[b] == 0]
        assert torch.equal(torch.sort(kept, dim=0).values, torch.sort(vis[b], dim=0).values)
    assert restore.shape == (3, 196)


# --------------------------------------------------------------- full-size shapes


def test_full_size_vtmae_masking_and_shapes():
    torch.manual_seed(0)
    m = VTMAE()
    assert m.feature_dim == 384 and m.num_tokens == 1 + 196 + 20
    assert len(m.encoder_blocks) == 12 and len(m.decoder_blocks) == 6
    assert len(m.tac_embed.sensors) == 20 and m.tac_embed.sensors[0].weight.shape == (768, 1)
    assert m.tac_proj.weight.shape == (384, 768)
    assert m.img_head.weight.shape == (768, 192)
    img, tac = batch(m, 2)
    seen = {}

    def record(_module, args):
        seen["in"] = tuple(args[0].shape)

    hook = m.encoder_blocks[0].register_forward_pre_hook(record)
    with torch.no_grad():
        out = m(img, tac)
    hook.remove()
    assert seen["in"] == (2, 1 + 49 + 10, 384)
    assert torch.all(out.img_mask.sum(1) == 196 - 49) and torch.all(out.tac_mask.sum(1) == 20 - 10)
    assert out.img_pred.shape == (2, 196, 768) and out.tac_pred.shape == (2, 20)
    assert torch.isfinite(out.loss)
    assert torch.allclose(out.loss, 1.0 * out.img_loss + 10.0 * out["tac_loss"])
    with torch.no_grad():
        assert m.representation(img, tac).shape == (2, 384)
        assert m.representation(img, tac, mode="patch").shape == (2, 1 + 196 + 20, 384)


def test_full_size_v_and_t_token_counts():
    torch.manual_seed(0)
    v, t = VMAE(), TMAE()
    assert v.feature_dim == t.feature_dim == 384
    assert t.tac_embed.sensors[0].weight.shape == (384, 1) and t.tac_proj.weight.shape == (384, 384)
    img, _ = batch(v, 1)
    _, tac = batch(t, 1)
    with torch.no_grad():
        assert v.representation(img).shape == (1, 384)
        assert v.representation(img, mode="patch").shape == (1, 1 + 196, 384)
        assert t.representation(tactile=tac).shape == (1, 384)
        assert t.representation(tactile=tac, mode="patch").shape == (1, 1 + 20, 384)
        out = t(None, tac)
    assert torch.all(out.tac_mask.sum(1) == 10) and out.img_pred is None


def test_other_image_size_112():
    m = small("vt", img_size=112)
    assert m.config.grid_size == 7 and m.enc_pe_img.shape == (1, 49, 64)
    img, tac = batch(m, 2)
    out = m(img, tac)
    assert torch.all(out.img_mask.sum(1) == 49 - int(49 * 0.25))
    assert m.representation(img, tac, mode="patch").shape == (2, 1 + 49 + 20, 64)
    with pytest.raises(ValueError, match="112"):
        m(torch.randn(2, 3, 224, 224), tac)


# ------------------------------------------------------------------ training signal


@pytest.mark.parametrize("kind", ["vt", "v", "t"])
def test_loss_finite_and_decreasing(kind):
    m = small(kind)
    img, tac = batch(m, 4)
    opt = torch.optim.AdamW(adamw_param_groups(m, 0.05), lr=2e-3, betas=(0.9, 0.95))
    losses = []
    for _ in range(20):
        out = m(img, tac, generator=torch.Generator().manual_seed(123))  # same mask every step
        assert torch.isfinite(out.loss)
        opt.zero_grad()
        out.loss.backward()
        opt.step()
        losses.append(out.loss.item())
    assert losses[-1] < 0.8 * losses[0] and losses[-1] < min(losses[:10]), losses


def test_adamw_param_groups_split():
    m = small("vt")
    decay, no_decay = adamw_param_groups(m)
    assert all(p.ndim >= 2 for p in decay["params"])
    assert all(p.ndim <= 1 for p in no_decay["params"])
    n = sum(1 for p in m.parameters() if p.requires_grad)
    assert len(decay["params"]) + len(no_decay["params"]) == n


# ----------------------------------------------------------------- representation


def test_mask_modality_changes_representation():
    m = small("vt").eval()
    img, tac = batch(m, 2)
    with torch.no_grad():
        full = m.representation(img, tac)
        assert torch.equal(full, m.representation(img, tac))  # unmasked path is deterministic
        mask_v = m.representation(img, tac, mask_modality="vis")
        mask_t = m.representation(img, tac, mask_modality="tac")
        assert not torch.allclose(full, mask_v) and not torch.allclose(full, mask_t)
        assert torch.allclose(mask_v, m.representation(torch.zeros_like(img), tac))
        assert torch.allclose(mask_t, m.representation(img, torch.zeros_like(tac)))
        assert torch.allclose(mask_v, m.representation(None, tac, mask_modality="MaskV"))
        v = small("v").eval()
        assert not torch.allclose(v.representation(img), v.representation(img, mask_modality="vis"))
    with pytest.raises(ValueError):
        m.representation(img, tac, mask_modality="audio")
    with pytest.raises(ValueError):
        m.representation(img, None)  # tactile missing and not masked


def test_build_mae_validation():
    with pytest.raises(ValueError, match="unknown MAE kind"):
        build_mae("x")
    with pytest.raises(ValueError, match="unknown VTMAEConfig field"):
        build_mae("vt", not_a_field=1)
    with pytest.raises(ValueError):
        VMAEConfig(img_size=100, patch_size=16)
    assert isinstance(build_mae("t", **SMALL).config, TMAEConfig)
    assert VTMAEConfig().tac_weight == 10.0 and VTMAEConfig().tactile_mask_ratio == 0.5


# ------------------------------------------------------------------- checkpoints


def _outputs(model):
    img, tac = batch(model, 2, seed=5)
    with torch.no_grad():
        rep = model.representation(img, tac, mode="patch")
        out = model(img, tac, generator=torch.Generator().manual_seed(9))
    return rep, out.loss


@pytest.mark.parametrize("kind", ["vt", "t"])
def test_own_checkpoint_roundtrip(tmp_path, kind):
    m = small(kind).eval()
    path = save_checkpoint(m, tmp_path / "sub" / "ckpt.pt", extra={"epoch": 3})
    assert [p.name for p in path.parent.iterdir()] == ["ckpt.pt"]  # no temp file left behind
    payload = torch.load(path, weights_only=True)
    assert {"model_state_dict", "config", "epoch"} <= set(payload)
    assert payload["config"]["kind"] == kind
    loaded, info = load_mae(path, return_payload=True)
    assert type(loaded) is type(m) and loaded.config == m.config and info["epoch"] == 3
    assert not loaded.training
    for a, b in zip(_outputs(m), _outputs(loaded)):
        assert torch.equal(a, b)
    assert isinstance(load_mae(tmp_path / "sub", freeze=True), type(m))  # directory form
    with pytest.raises(ValueError, match="reserved"):
        save_checkpoint(m, tmp_path / "x.pt", extra={"config": {}})


# Hand-written reverse of the assumed original naming (ours -> original), independent of the module.
_TO_ORIGINAL = [
    (r"^patch_embed\.", "patch2embed.proj."),
    (r"^dec_proj_img\.", "encoder2decoder."),
    (r"^img_head\.", "decoder_prediction."),
    (r"^tac_embed\.sensors\.", "encoder_tactile.fingers."),
    (r"^tac_proj\.", "tactile2encoder."),
    (r"^dec_proj_tac\.", "encoder2decoder_tac."),
    (r"^tac_head\.sensors\.", "decoder_prediction_tactile.fingers."),
    (r"_norm\.weight$", "_norm.g"),
    (r"\.attn_norm\.g$", ".pre_norm_attn.g"),
    (r"\.mlp_norm\.g$", ".pre_norm_mlp.g"),
    (r"\.attn_scale\.gamma$", ".layer_scale_attn.gamma"),
    (r"\.mlp_scale\.gamma$", ".layer_scale_mlp.gamma"),
    (r"\.mlp\.fc_in\.", ".mlp.0.project."),
    (r"\.mlp\.fc_out\.", ".mlp.2."),
]


def _original_files(model, folder: Path, stem: str = "model", prefix: str = "module."):
    """Write a fake original-format pair (stem.json, stem.pt) for a small model."""
    c = model.config
    sd = {}
    for key, value in model.state_dict().items():
        new = key
        for pat, rep in _TO_ORIGINAL:
            new = re.sub(pat, rep, new)
        if model.kind == "t" and new == "mask_token":
            new = "tac_mask_token"
        sd[prefix + new] = value.clone()
    zero = lambda d: np.zeros((1, d))  # noqa: E731
    if model.has_image:
        for name, d in (("encoder_pe", c.encoder_dim), ("decoder_pe", c.decoder_dim)):
            table = np.concatenate([zero(d), _mae_reference_2d(d, c.grid_size)])
            sd[prefix + name] = torch.from_numpy(table).float()[None]
    if model.has_tactile:
        for name, d in (("encoder_pe_tac", c.encoder_dim), ("decoder_pe_tac", c.decoder_dim)):
            table = _reference_1d(d, range(1, c.n_tactile + 1))
            if model.kind == "t":
                table = np.concatenate([zero(d), table])
            sd[prefix + name] = torch.from_numpy(table).float()[None]

    ed = dict(
        encoder_depth=c.encoder_depth, encoder_embed_dim=c.encoder_dim, encoder_n_heads=c.encoder_heads,
        decoder_depth=c.decoder_depth, decoder_embed_dim=c.decoder_dim, decoder_n_heads=c.decoder_heads,
    )
    train = dict(
        optimizer="adamw", schedule="linear-warmup+cosine-decay", base_lr=1.5e-4, min_lr=0.0,
        effective_bsz=64, betas=[0.9, 0.95], weight_decay=0.05, mlp_ratio=4.0, norm_pixel_loss=True,
        use_cls_token=True,
    )
    if model.kind == "vt":
        inp = dict(
            patch_size=c.patch_size, mask_ratio=c.mask_ratio, tactile_dim=20, tactile_en_dim=c.tactile_embed_dim,
            tactile_type="binary", tactile_emb_type="separate", tactile_mask_ratio=0.5,
            tactile_set_to_ZERO=False, img_weight=1.0, tac_weight=10.0,
        )
    elif model.kind == "v":
        inp = dict(patch_size=c.patch_size, mask_ratio=c.mask_ratio)
    else:
        inp = dict(tactile_dim=20, tactile_en_dim=c.tactile_embed_dim, tactile_type="binary",
                   tactile_emb_type="separate", tactile_mask_ratio=0.5)
    resolution = getattr(c, "img_size", 224)
    cfg = dict(encoder_decoder_cfg=ed, train_cfg=train, input_cfg=inp,
               dataset_cfg=dict(resolution=resolution, in_channels=3, warmup_epochs=20, max_epochs=400))
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{stem}.json").write_text(json.dumps(cfg))
    torch.save({"model_state_dict": sd, "optimizer_state_dict": {}}, folder / f"{stem}.pt")
    return folder / f"{stem}.json", folder / f"{stem}.pt"


@pytest.mark.parametrize("kind", ["vt", "v", "t"])
def test_original_format_roundtrip(tmp_path, kind):
    m = small(kind, tactile_embed_dim=48) if kind != "v" else small(kind)
    m.eval()
    js, pt = _original_files(m, tmp_path / "orig")
    expected = _outputs(m)
    for source in (tmp_path / "orig", pt, js, (js, pt)):
        loaded = load_mae(source)
        assert type(loaded) is type(m) and loaded.config == m.config
        for a, b in zip(expected, _outputs(loaded)):
            assert torch.equal(a, b)


def test_original_run_layout_finds_model_config(tmp_path):
    m = small("t").eval()
    js, pt = _original_files(m, tmp_path / "run")
    ckpt_dir = tmp_path / "run" / "checkpoints"
    ckpt_dir.mkdir()
    js.rename(tmp_path / "run" / "model_config.json")
    target = ckpt_dir / "epoch=310-train=0.1-val=0.1-t=1.pt"
    pt.rename(target)
    assert torch.equal(_outputs(m)[0], _outputs(load_mae(target))[0])


def test_wrong_shape_checkpoint_raises_clear_error(tmp_path):
    m = small("vt")
    js, pt = _original_files(m, tmp_path / "orig")
    payload = torch.load(pt, weights_only=True)
    payload["model_state_dict"]["module.tactile2encoder.weight"] = torch.zeros(64, 40)
    torch.save(payload, pt)
    with pytest.raises(ValueError) as err:
        load_mae(pt)
    msg = str(err.value)
    assert str(pt) in msg and "tactile2encoder.weight" in msg
    assert "(64, 40)" in msg and "(64, 48)" in msg

    # another architecture behind a VT config: a T state dict
    t_json, t_pt = _original_files(small("t", tactile_embed_dim=48), tmp_path / "t")
    (tmp_path / "t" / "model.json").write_text(js.read_text())
    with pytest.raises(ValueError) as err:
        load_mae(t_pt)
    msg = str(err.value)
    assert str(t_pt) in msg and "missing" in msg and "patch_embed.weight" in msg and "t (TMAE)" in msg

    # our own format with a corrupted tensor
    own = save_checkpoint(m, tmp_path / "own.pt")
    payload = torch.load(own, weights_only=True)
    payload["model_state_dict"]["img_head.weight"] = torch.zeros(3, 3)
    torch.save(payload, own)
    with pytest.raises(ValueError, match=r"img_head\.weight.*\(3, 3\).*expected \(768, 32\)"):
        load_mae(own)


def test_bad_original_config_and_pe(tmp_path):
    m = small("v")
    js, pt = _original_files(m, tmp_path / "o")
    cfg = json.loads(js.read_text())
    del cfg["encoder_decoder_cfg"]
    js.write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="encoder_decoder_cfg"):
        load_mae(pt)
    js2, pt2 = _original_files(m, tmp_path / "p")
    payload = torch.load(pt2, weights_only=True)
    payload["model_state_dict"]["module.encoder_pe"] += 0.5
    torch.save(payload, pt2)
    with pytest.raises(ValueError, match="sin-cos"):
        load_mae(pt2)


def test_missing_weights_messages(tmp_path):
    with pytest.raises(FileNotFoundError) as err:
        load_mae(tmp_path / "nothing_here.pt")
    msg = str(err.value)
    assert "nothing_here.pt" in msg and "~/.cache/vtdexmanip/weights/<name>/" in msg and "--weights PATH" in msg
    with pytest.raises(FileNotFoundError, match="vt-missing"):
        load_mae("vt-missing", weights_dir=tmp_path)
    # a bare name resolves inside the weights folder
    m = small("t")
    save_checkpoint(m, tmp_path / "my-t" / "weights.pt")
    assert isinstance(load_mae("my-t", weights_dir=tmp_path), TMAE)
    # an original .pt without any JSON next to it
    lone = tmp_path / "lone"
    _, pt = _original_files(m, lone)
    (lone / "model.json").unlink()
    with pytest.raises(FileNotFoundError, match="JSON"):
        load_mae(pt)


def test_default_weights_folder_follows_the_env_var(tmp_path, monkeypatch):
    """A bare name is looked up under $VTDEX_WEIGHTS_DIR, the one root every loader shares."""
    from vtdexmanip.models import checkpoints, vision

    save_checkpoint(small("t"), tmp_path / "my-t" / "weights.pt")
    monkeypatch.setenv("VTDEX_WEIGHTS_DIR", str(tmp_path))
    assert checkpoints.weights_root() == tmp_path == vision.weights_root()
    assert isinstance(load_mae("my-t"), TMAE)
    monkeypatch.setenv("VTDEX_WEIGHTS_DIR", str(tmp_path / "elsewhere"))
    with pytest.raises(FileNotFoundError, match="elsewhere"):
        load_mae("my-t")
