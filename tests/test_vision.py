"""Tests for vtdexmanip.models.vision (frozen public vision backbones).

Every full-size model is built once (module-scoped cache) and reused: its features are recorded, a
checkpoint in the project's ORIGINAL format is written from its weights, the weights are
overwritten, and loading the file must bring the same features back.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest
import torch
import torch.nn as nn
import torch.nn.functional as F

try:
    import vtdexmanip  # noqa: F401
except ImportError:  # running from a checkout without an installed package
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from vtdexmanip.models import vision as V

torch.set_num_threads(1)

NEEDS = {"resnet18": "torchvision", "r3m": "torchvision", "clip": "open_clip", "mvp": "timm", "voltron": None}
VIT_SIZE = 112  # ViTs run on a 7×7 grid: exercises the resampled / recomputed position embeddings


def _size(name: str) -> int:
    return VIT_SIZE if V.BACKBONES[name].patch_size else 224


def _images(size: int, n: int = 2, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, 256, (n, size, size, 3), dtype=torch.uint8, generator=g)


_BUILT: dict[str, V.VisionBackbone] = {}


def backbone(name: str) -> V.VisionBackbone:
    """The one full-size instance of ``name`` (random weights), built on first use."""
    if NEEDS[name]:
        pytest.importorskip(NEEDS[name])
    if name not in _BUILT:
        torch.manual_seed(1)
        _BUILT[name] = V.build_backbone(name, input_size=_size(name))
    return _BUILT[name]


def _overwrite(module: nn.Module) -> None:
    """Replace every floating-point tensor of the state dict in place (params and BN stats)."""
    with torch.no_grad():
        for t in module.state_dict().values():
            if t.is_floating_point():
                t.fill_(0.01)


def _restore(bb: V.VisionBackbone, state: dict[str, torch.Tensor]) -> None:
    bb.encoder.load_state_dict(state, strict=True)


def _snapshot(bb: V.VisionBackbone) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in bb.encoder.state_dict().items()}


# =====================================================================================
# Original-format writers (built here, independently of the loaders' mappings)
# =====================================================================================


def _tiny_distilbert(dim: int = 128, layers: int = 1, vocab: int = 128, positions: int = 32) -> dict:
    g = torch.Generator().manual_seed(7)

    def r(*shape, scale=0.05):
        return torch.randn(*shape, generator=g) * scale

    sd = {
        "embeddings.word_embeddings.weight": r(vocab, dim, scale=0.5),
        "embeddings.position_embeddings.weight": r(positions, dim, scale=0.5),
        "embeddings.LayerNorm.weight": 1 + r(dim),
        "embeddings.LayerNorm.bias": r(dim),
        "embeddings.position_ids": torch.arange(positions)[None],
    }
    for i in range(layers):
        p = f"transformer.layer.{i}."
        for n in ("q_lin", "k_lin", "v_lin", "out_lin"):
            sd[f"{p}attention.{n}.weight"] = r(dim, dim, scale=0.2)
            sd[f"{p}attention.{n}.bias"] = r(dim)
        sd[f"{p}ffn.lin1.weight"], sd[f"{p}ffn.lin1.bias"] = r(4 * dim, dim, scale=0.2), r(4 * dim)
        sd[f"{p}ffn.lin2.weight"], sd[f"{p}ffn.lin2.bias"] = r(dim, 4 * dim, scale=0.2), r(dim)
        for n in ("sa_layer_norm", "output_layer_norm"):
            sd[f"{p}{n}.weight"], sd[f"{p}{n}.bias"] = 1 + r(dim), r(dim)
    return sd


def _mae_sincos(dim: int, grid: int) -> torch.Tensor:
    """MAE 2-D sin-cos table, written out directly: first half from the column index."""
    omega = 1.0 / 10000 ** (torch.arange(dim // 4, dtype=torch.float64) / (dim / 4))
    rows, cols = torch.meshgrid(torch.arange(grid), torch.arange(grid), indexing="ij")

    def emb(pos):
        a = pos.reshape(-1, 1).double() * omega
        return torch.cat([a.sin(), a.cos()], dim=1)

    return torch.cat([emb(cols), emb(rows)], dim=1).float()


_VOLTRON_TO_ORIGINAL = [
    ("patch_embed.", "patch2embed.proj."),
    (".attn_norm.weight", ".pre_norm_attn.g"),
    (".attn_scale.gamma", ".layer_scale_attn.gamma"),
    (".mlp_norm.weight", ".pre_norm_mlp.g"),
    (".mlp.fc_in.", ".mlp.0.project."),
    (".mlp.fc_out.", ".mlp.2."),
    (".mlp_scale.gamma", ".layer_scale_mlp.gamma"),
    ("encoder_norm.weight", "encoder_norm.g"),
]


def _voltron_original(encoder: nn.Module) -> dict[str, torch.Tensor]:
    """A V-Cond state dict with Voltron's names: encoder, fixed PEs, decoder, language parts."""
    g = torch.Generator().manual_seed(3)
    out = {}
    for k, v in encoder.state_dict().items():
        if k == "lang_context":
            continue
        for ours, theirs in _VOLTRON_TO_ORIGINAL:
            k = k.replace(ours, theirs)
        out[k] = v.clone()
    out["encoder_pe"] = _mae_sincos(384, 14)[None]
    out["decoder_pe"] = _mae_sincos(192, 14)[None]
    out["mask_token"] = torch.zeros(1, 1, 192)
    out["encoder2decoder.weight"], out["encoder2decoder.bias"] = torch.zeros(192, 384), torch.zeros(192)
    out["decoder_blocks.0.pre_norm_attn.g"] = torch.ones(192)
    out["decoder_blocks.0.attn.qkv.weight"] = torch.zeros(576, 192)
    out["decoder_norm.g"] = torch.ones(192)
    out["decoder_prediction.weight"], out["decoder_prediction.bias"] = torch.zeros(768, 192), torch.zeros(768)
    lm = _tiny_distilbert()
    out.update({f"lm.{k}": v for k, v in lm.items()})
    out["lang2encoder.weight"] = torch.randn(384, 128, generator=g) * 0.1
    out["lang2encoder.bias"] = torch.randn(384, generator=g) * 0.1
    out["lang_token"] = torch.randn(1, 1, 384, generator=g) * 0.02
    return out


def _write_original(name: str, bb: V.VisionBackbone, path: Path) -> dict[str, torch.Tensor]:
    """Write ``bb``'s weights to ``path`` in the original project's format; returns the raw dict."""
    enc = bb.encoder
    if name == "resnet18":
        sd = {k: v for k, v in enc.state_dict().items() if not k.endswith("num_batches_tracked")}  # 2017 file
        sd["fc.weight"], sd["fc.bias"] = torch.randn(1000, 512), torch.randn(1000)
        torch.save(sd, path)
    elif name == "r3m":
        sd = {f"module.{k}": v for k, v in enc.state_dict().items()}
        sd["module.lang_rew.0.weight"] = torch.randn(1024, 1280)
        sd["module.lang_enc.model.embeddings.word_embeddings.weight"] = torch.randn(16, 8)
        torch.save({"r3m": sd, "optimizer": {"state": {}, "param_groups": []}}, path)
    elif name == "mvp":
        sd = dict(enc.state_dict())
        sd["mask_token"] = torch.zeros(1, 1, 512)
        sd["decoder_embed.weight"], sd["decoder_pos_embed"] = torch.zeros(512, 768), torch.zeros(1, 197, 512)
        sd["decoder_blocks.0.norm1.weight"], sd["decoder_pred.weight"] = torch.ones(512), torch.zeros(768, 512)
        torch.save({"model": sd}, path)
    elif name == "clip":
        # OpenAI's file is a TorchScript archive whose state dict has visual.* and text-tower entries
        class OpenAIArchive(nn.Module):
            def __init__(self, visual: nn.Module) -> None:
                super().__init__()
                self.visual = visual
                self.positional_embedding = nn.Parameter(torch.randn(77, 512))
                self.logit_scale = nn.Parameter(torch.ones([]))
                self.register_buffer("input_resolution", torch.tensor(224))

            def forward(self, x: torch.Tensor) -> torch.Tensor:
                return x * self.logit_scale

        torch.jit.trace(OpenAIArchive(enc.visual), torch.zeros(1), check_trace=False).save(str(path))
        sd = {k: v for k, v in torch.jit.load(str(path)).state_dict().items()}
    elif name == "voltron":
        sd = _voltron_original(enc)
        torch.save((sd, {"state": {}, "param_groups": []}), path)  # Voltron's (model, optimizer) pair
    else:
        raise AssertionError(name)
    return sd


# =====================================================================================
# An independent reference for Voltron's visual mode
# =====================================================================================


def _reference_distilbert(sd: dict, n: int = 20) -> torch.Tensor:
    """DistilBERT via torch's own post-norm TransformerEncoderLayer (weights copied)."""
    dim = sd["embeddings.word_embeddings.weight"].shape[1]
    heads = dim // 64
    ids = torch.tensor([[101] + [0] * (n - 1)])
    pad = torch.tensor([[False] + [True] * (n - 1)])
    x = sd["embeddings.word_embeddings.weight"][ids] + sd["embeddings.position_embeddings.weight"][:n][None]
    x = F.layer_norm(x, (dim,), sd["embeddings.LayerNorm.weight"], sd["embeddings.LayerNorm.bias"], eps=1e-12)
    i = 0
    while f"transformer.layer.{i}.ffn.lin1.weight" in sd:
        p = f"transformer.layer.{i}."
        layer = nn.TransformerEncoderLayer(dim, heads, 4 * dim, dropout=0.0, activation="gelu",
                                           layer_norm_eps=1e-12, batch_first=True)
        with torch.no_grad():
            a = layer.self_attn
            a.in_proj_weight.copy_(torch.cat([sd[f"{p}attention.{c}_lin.weight"] for c in "qkv"]))
            a.in_proj_bias.copy_(torch.cat([sd[f"{p}attention.{c}_lin.bias"] for c in "qkv"]))
            a.out_proj.weight.copy_(sd[f"{p}attention.out_lin.weight"])
            a.out_proj.bias.copy_(sd[f"{p}attention.out_lin.bias"])
            for mine, theirs in (("linear1", "ffn.lin1"), ("linear2", "ffn.lin2"),
                                 ("norm1", "sa_layer_norm"), ("norm2", "output_layer_norm")):
                getattr(layer, mine).weight.copy_(sd[f"{p}{theirs}.weight"])
                getattr(layer, mine).bias.copy_(sd[f"{p}{theirs}.bias"])
        with torch.enable_grad():  # keeps the slow (reference) path
            x = layer(x, src_key_padding_mask=pad).detach()
        i += 1
    return x[0]


def _reference_vcond(sd: dict, x: torch.Tensor) -> torch.Tensor:
    """Voltron V-Cond ``get_representations(img, mode="visual")`` written out from the original
    names: mask on the query rows, uniform rows for padding, image positions returned."""
    d, heads = 384, 6

    def rms(t, g):
        return t / (t.norm(dim=-1, keepdim=True) * d**-0.5).clamp(min=1e-8) * g

    patches = F.conv2d(x, sd["patch2embed.proj.weight"], sd["patch2embed.proj.bias"], stride=16)
    grid = patches.shape[-1]
    img = patches.flatten(2).transpose(1, 2) + _mae_sincos(d, grid)[None] + sd["img_token"]
    lang = _reference_distilbert({k[3:]: v for k, v in sd.items() if k.startswith("lm.")})
    lang = (lang @ sd["lang2encoder.weight"].T + sd["lang2encoder.bias"])[None] + sd["lang_token"]
    h = torch.cat([img, lang.expand(x.shape[0], -1, -1)], dim=1)
    b, n, _ = h.shape
    mask = torch.tensor([1] * (img.shape[1] + 1) + [0] * 19).view(1, 1, n, 1)
    i = 0
    while f"encoder_blocks.{i}.attn.qkv.weight" in sd:
        p = f"encoder_blocks.{i}."
        y = rms(h, sd[p + "pre_norm_attn.g"])
        qkv = (y @ sd[p + "attn.qkv.weight"].T + sd[p + "attn.qkv.bias"]).reshape(b, n, 3, heads, d // heads)
        q, k, v = qkv.permute(2, 0, 3, 1, 4).unbind(0)
        scores = q @ (k.transpose(-2, -1) * (d // heads) ** -0.5)
        scores = scores.masked_fill(mask == 0, torch.finfo(scores.dtype).min)
        o = (scores.softmax(-1) @ v).transpose(1, 2).reshape(b, n, d)
        h = h + sd[p + "layer_scale_attn.gamma"] * (o @ sd[p + "attn.proj.weight"].T + sd[p + "attn.proj.bias"])
        y = rms(h, sd[p + "pre_norm_mlp.g"])
        val, gate = (y @ sd[p + "mlp.0.project.weight"].T + sd[p + "mlp.0.project.bias"]).tensor_split(2, dim=-1)
        ff = (val * F.silu(gate)) @ sd[p + "mlp.2.weight"].T + sd[p + "mlp.2.bias"]
        h = h + sd[p + "layer_scale_mlp.gamma"] * ff
        i += 1
    return rms(h, sd["encoder_norm.g"])[:, : img.shape[1]]


# =====================================================================================
# Preprocessing
# =====================================================================================


def test_preprocess_imagenet_no_resize(monkeypatch):
    pre = V.ImagePreprocess(input_size=224)
    img = _images(224)

    def no_resize(*a, **k):
        raise AssertionError("resized although the size matches")

    monkeypatch.setattr(V.F, "interpolate", no_resize)
    out = pre(img)
    mean = torch.tensor(V.IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(V.IMAGENET_STD).view(1, 3, 1, 1)
    want = (img.permute(0, 3, 1, 2).float() / 255 - mean) / std
    assert out.shape == (2, 3, 224, 224) and out.dtype == torch.float32
    torch.testing.assert_close(out, want, atol=1e-5, rtol=0)
    torch.testing.assert_close(pre(img.permute(0, 3, 1, 2)), out, atol=0, rtol=0)  # NCHW input
    torch.testing.assert_close(pre(img[0]), out[:1], atol=0, rtol=0)  # single image
    # a black image is not zero after ImageNet normalisation
    assert pre(torch.zeros(1, 224, 224, 3, dtype=torch.uint8)).mean().item() < -1.5


def test_preprocess_resizes_only_when_needed():
    pre = V.ImagePreprocess(input_size=112)
    img = _images(64)
    out = pre(img)
    ref = F.interpolate(img.permute(0, 3, 1, 2).float(), size=(112, 112), mode="bilinear",
                        align_corners=False, antialias=True)
    mean = torch.tensor(V.IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(V.IMAGENET_STD).view(1, 3, 1, 1)
    assert out.shape == (2, 3, 112, 112)
    torch.testing.assert_close(out, (ref / 255 - mean) / std, atol=1e-5, rtol=0)
    with pytest.raises(ValueError):
        pre(torch.zeros(2, 5, 8, 8, dtype=torch.uint8))


def test_preprocess_per_backbone():
    for name in ("resnet18", "clip", "mvp", "voltron"):
        pre = V.make_preprocess(name)
        assert pre.mean == V.IMAGENET_MEAN and pre.std == V.IMAGENET_STD and not pre.scale_255  # facts §3
    clip = V.make_preprocess("clip", clip_norm=True)
    assert clip.mean == V.CLIP_MEAN and clip.std == V.CLIP_STD
    with pytest.raises(ValueError):
        V.make_preprocess("mvp", clip_norm=True)
    r3m = V.make_preprocess("r3m")
    img = _images(224)
    torch.testing.assert_close(r3m(img), img.permute(0, 3, 1, 2).float(), atol=0, rtol=0)  # 0-255 floats


def test_r3m_normalises_inside():
    bb = backbone("r3m")
    x = bb.preprocess(_images(224))
    mean = torch.tensor(V.IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(V.IMAGENET_STD).view(1, 3, 1, 1)
    with torch.no_grad():
        want = bb.encoder.convnet((x / 255 - mean) / std)
    torch.testing.assert_close(bb.encode(x), want, atol=1e-5, rtol=1e-5)


# =====================================================================================
# Every backbone: shape, freezing, original format, our format, errors
# =====================================================================================


@pytest.mark.parametrize("name", list(V.BACKBONES))
def test_backbone_shape_and_frozen(name):
    bb = backbone(name)
    size = _size(name)
    feats = bb(_images(size))
    spec = V.BACKBONES[name]
    expected = (2, (size // 16) ** 2, 384) if name == "voltron" else (2, spec.feature_dim)
    assert tuple(feats.shape) == expected and tuple(feats.shape[1:]) == bb.feature_shape
    assert bb.feature_dim == spec.feature_dim
    assert torch.isfinite(feats).all()
    assert all(not p.requires_grad for p in bb.parameters()) and bb.frozen
    assert feats.grad_fn is None
    bb.train()
    assert not bb.encoder.training  # frozen: BatchNorm / dropout stay in eval mode
    bb.eval()


@pytest.mark.filterwarnings("ignore::FutureWarning")  # torch.jit.trace / load deprecation notices
@pytest.mark.parametrize("name", list(V.BACKBONES))
def test_original_format_roundtrip(name, tmp_path):
    bb = backbone(name)
    img = _images(_size(name), seed=5)
    keep = _snapshot(bb)
    try:
        path = tmp_path / V.BACKBONES[name].weights_file
        raw = _write_original(name, bb, path)
        if name == "voltron":
            # the features of the original model: an independent re-implementation of visual mode
            want = _reference_vcond(raw, bb.preprocess(img))
        else:
            want = bb(img)
        _overwrite(bb.encoder)
        assert not torch.allclose(bb(img), want, atol=1e-3)
        bb.load_weights(path)
        assert bb.weights_path == str(path)
        torch.testing.assert_close(bb(img), want, atol=2e-4, rtol=1e-4)
        if name == "voltron":
            assert bb.encoder.lang_context.abs().sum() > 0
    finally:
        _restore(bb, keep)


@pytest.mark.parametrize("name", list(V.BACKBONES))
def test_own_format_roundtrip(name, tmp_path):
    bb = backbone(name)
    img = _images(_size(name), seed=6)
    keep = _snapshot(bb)
    try:
        want = bb(img)
        ours = V.save_backbone_weights(bb, tmp_path / "ours.pt")
        _overwrite(bb.encoder)
        bb.load_weights(ours)
        torch.testing.assert_close(bb(img), want, atol=0, rtol=0)
        if name in ("resnet18", "r3m", "voltron"):  # small: also a plain state dict
            plain = tmp_path / "plain.pt"
            torch.save(keep, plain)
            _overwrite(bb.encoder)
            bb.load_weights(plain)
            torch.testing.assert_close(bb(img), want, atol=0, rtol=0)
    finally:
        _restore(bb, keep)


def test_clip_accepts_open_clip_state_dicts(tmp_path):
    bb = backbone("clip")
    spec = V.BACKBONES["clip"]
    tower = bb.encoder.visual.state_dict()
    training_ckpt = {"epoch": 3, "state_dict": {f"module.visual.{k}": v for k, v in tower.items()}}
    training_ckpt["state_dict"]["module.logit_scale"] = torch.ones([])
    for payload in (training_ckpt, dict(tower)):
        state = V._extract_state_dict(payload, tmp_path / "x.pt")
        mapped = V._strict_check(spec, bb.encoder, spec.mapper(state, tmp_path, bb.encoder), tmp_path)
        assert set(mapped) == set(bb.encoder.state_dict())


@pytest.mark.parametrize("name", ["resnet18", "r3m", "mvp", "voltron", "clip"])
def test_wrong_shape_is_a_clear_value_error(name, tmp_path):
    bb = backbone(name)
    sd = {k: v.clone() for k, v in bb.encoder.state_dict().items()}
    key, ours = {
        "resnet18": ("conv1.weight", "conv1.weight"),
        "r3m": ("convnet.conv1.weight", "convnet.conv1.weight"),
        "mvp": ("blocks.0.attn.qkv.weight", "blocks.0.attn.qkv.weight"),
        "voltron": ("encoder_blocks.0.attn.qkv.weight", "encoder_blocks.0.attn.qkv.weight"),
        "clip": ("visual.conv1.weight", "visual.conv1.weight"),
    }[name]
    want = tuple(sd[key].shape)
    sd[key] = torch.zeros(want[0], *[max(1, s - 1) for s in want[1:]])
    path = tmp_path / "wrong.pt"
    if name in ("clip", "mvp"):  # big: write the offending entry and a few others only
        sd = {k: v for i, (k, v) in enumerate(sd.items()) if k == key or i < 4}
    torch.save({"state_dict": sd}, path)
    with pytest.raises(ValueError) as err:
        V.BACKBONES[name].read_state_dict(path, bb.encoder)
    msg = str(err.value)
    assert str(path) in msg and repr(ours) in msg and "shape mismatch" in msg
    assert V._fmt_shape(sd[key].shape) in msg and V._fmt_shape(want) in msg


def test_other_architecture_is_rejected(tmp_path):
    resnet, mvp = backbone("resnet18"), backbone("mvp")
    path = tmp_path / "resnet18-5c106cde.pth"
    _write_original("resnet18", resnet, path)
    with pytest.raises(ValueError) as err:
        V.BACKBONES["mvp"].read_state_dict(path, mvp.encoder)
    msg = str(err.value)
    assert str(path) in msg and "missing" in msg and "unexpected" in msg
    assert "'cls_token' (1, 1, 768)" in msg and "basic-block ResNet" in msg
    r3m_file = tmp_path / "model.pt"
    _write_original("r3m", backbone("r3m"), r3m_file)
    with pytest.raises(ValueError, match="R3M ResNet"):
        V.BACKBONES["resnet18"].read_state_dict(r3m_file, resnet.encoder)


def test_voltron_original_needs_language_parts(tmp_path):
    bb = backbone("voltron")
    sd = _voltron_original(bb.encoder)
    no_lm = {k: v for k, v in sd.items() if not k.startswith("lm.")}
    path = tmp_path / "v-cond.pt"
    torch.save({"model": no_lm}, path)
    with pytest.raises(ValueError, match=r"lm\.\*") as err:
        V.BACKBONES["voltron"].read_state_dict(path, bb.encoder)
    assert str(path) in str(err.value)
    with_cls = dict(sd, cls_token=torch.zeros(1, 1, 384))
    torch.save({"model": with_cls}, path)
    with pytest.raises(ValueError, match="cls_token"):
        V.BACKBONES["voltron"].read_state_dict(path, bb.encoder)


def test_distilbert_matches_torch_transformer_layer():
    lm = _tiny_distilbert(dim=128, layers=2)
    torch.testing.assert_close(V.distilbert_null_language(lm), _reference_distilbert(lm), atol=1e-5, rtol=1e-5)


def test_missing_file_message(tmp_path, monkeypatch):
    monkeypatch.setenv(V.WEIGHTS_ENV, str(tmp_path))
    for name, spec in V.BACKBONES.items():
        expected = tmp_path / name / spec.weights_file
        with pytest.raises(FileNotFoundError) as err:  # raised before any model is built
            V.build_backbone(name, weights="default")
        msg = str(err.value)
        assert str(expected) in msg and "--weights PATH" in msg and spec.url in msg
        assert f"~/.cache/vtdexmanip/weights/{name}/{spec.weights_file}" in msg
        with pytest.raises(FileNotFoundError, match="nowhere.pt"):
            V.build_backbone(name, weights=tmp_path / "nowhere.pt")


def test_list_backbones_honours_env(tmp_path, monkeypatch):
    monkeypatch.setenv(V.WEIGHTS_ENV, str(tmp_path))
    (tmp_path / "resnet18").mkdir()
    (tmp_path / "resnet18" / "resnet18-f37072fd.pth").write_bytes(b"x")  # the alternative name counts
    rows = {r["name"]: r for r in V.list_backbones()}
    assert set(rows) == {"resnet18", "clip", "r3m", "mvp", "voltron"}
    assert rows["resnet18"]["present"] and rows["resnet18"]["weights_path"].endswith("resnet18-f37072fd.pth")
    assert not any(rows[n]["present"] for n in ("clip", "r3m", "mvp", "voltron"))
    assert rows["voltron"]["feature_shape"] == (196, 384) and rows["mvp"]["feature_dim"] == 768
    assert rows["clip"]["weights_path"] == str(tmp_path / "clip" / "ViT-B-16.pt")


def test_vit_input_size_checks():
    with pytest.raises(ValueError, match="multiple"):
        V.build_backbone("voltron", input_size=100)
    pe = torch.randn(1, 197, 32)
    assert V.resample_pos_embed(pe, (14, 14), (14, 14)) is pe
    small = V.resample_pos_embed(pe, (7, 7), (14, 14))
    assert small.shape == (1, 50, 32) and torch.equal(small[:, 0], pe[:, 0])


def test_voltron_fixed_pe_is_recomputed_for_small_grid():
    bb = backbone("voltron")
    assert bb.encoder.pos_embed.shape == (1, 49, 384)
    torch.testing.assert_close(bb.encoder.pos_embed[0], _mae_sincos(384, 7), atol=1e-6, rtol=0)
    assert "pos_embed" not in bb.encoder.state_dict()  # the weights stay resolution-independent


def test_map_block():
    pool = V.MAPBlock(dim=384, n_heads=6)
    assert pool.n_heads == 12 and pool.attn.n_heads == 12
    tokens = torch.randn(2, 49, 384, requires_grad=True)
    out = pool(tokens)
    assert out.shape == (2, 384)
    out.sum().backward()
    assert all(p.grad is not None for p in pool.parameters()) and tokens.grad is not None
    # one latent attends over all tokens: a permutation of the tokens does not change the result
    torch.testing.assert_close(pool(tokens[:, torch.randperm(49)]), out, atol=1e-5, rtol=1e-5)
    assert pool(torch.randn(1, 196, 384)).shape == (1, 384)
    assert math.isclose(float(pool.latents.detach().std()), 0.02, rel_tol=0.5)
