"""Batched image augmentation (paper appendix C.2)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from vtdexmanip.models.augment import AugmentConfig, AugmentedPipeline, ImageAugment, contrast_factor, homographies


def _images(n=4, s=32):
    g = torch.Generator().manual_seed(0)
    return torch.randint(0, 256, (n, s, s, 3), generator=g, dtype=torch.uint8)


def test_shape_dtype_and_seeded_reproducibility():
    x = _images()
    a = ImageAugment(seed=3)(x)
    assert a.shape == x.shape and a.dtype == torch.uint8
    assert torch.equal(a, ImageAugment(seed=3)(x)) and not torch.equal(a, ImageAugment(seed=4)(x))
    aug = ImageAugment(seed=3)
    state = aug.get_state()
    first = aug(x)
    aug.set_state(state)
    assert torch.equal(aug(x), first)


def test_pixel_noise_is_bounded_and_independent_per_pixel():
    x = torch.full((2, 16, 16, 3), 100, dtype=torch.uint8)
    out = ImageAugment(AugmentConfig(perspective=0, contrast=0, lightness=0, pixel_noise=5))(x).int() - 100
    assert out.abs().max() <= 5 and out.float().std() > 2.0 and len(out.unique()) >= 9


def test_contrast_and_lightness_follow_the_formula():
    x = torch.full((64, 4, 4, 3), 200, dtype=torch.uint8)
    out = ImageAugment(AugmentConfig(perspective=0, pixel_noise=0, contrast=20, lightness=30), seed=1)(x).float()
    per_image = out[:, 0, 0, 0]
    assert torch.all(out == per_image.view(-1, 1, 1, 1))  # one draw per image
    low = contrast_factor(torch.tensor(-20.0)) * 72 + 128 - 30
    high = contrast_factor(torch.tensor(20.0)) * 72 + 128 + 30
    assert per_image.min() >= low.floor() and per_image.max() <= min(255.0, float(high.ceil()))
    assert per_image.std() > 5


def test_homography_maps_corners_and_perspective_crops_inwards():
    src = torch.tensor([[[3.0, 2.0], [28.0, 1.0], [30.0, 29.0], [0.5, 27.0]]], dtype=torch.float64)
    dst = torch.tensor([[[0.0, 0.0], [31.0, 0.0], [31.0, 31.0], [0.0, 31.0]]], dtype=torch.float64)
    h = homographies(src, dst)[0]
    for d, s in zip(dst[0], src[0]):
        p = h @ torch.tensor([d[0], d[1], 1.0], dtype=torch.float64)
        assert torch.allclose(p[:2] / p[2], s, atol=1e-9)
    # a red frame 8 px wide around a green square: with corner offsets <= 7 px no output pixel is empty and
    # the centre stays green, while the border moves (the frame shows less red than before)
    x = torch.zeros((8, 64, 64, 3), dtype=torch.uint8)
    x[..., 0] = 255
    x[:, 8:56, 8:56] = torch.tensor([0, 255, 0], dtype=torch.uint8)
    cfg = AugmentConfig(pixel_noise=0, contrast=0, lightness=0, perspective=7, reference_size=64)
    out = ImageAugment(cfg, seed=0)(x)
    assert torch.all(out[:, 28:36, 28:36, 1] == 255)
    red = lambda im: (im[..., 0] > 128).float().mean()  # noqa: E731
    assert red(out) < red(x)
    assert not torch.equal(out[0], out[1])


def test_pipeline_augments_only_the_image_and_refuses_other_dtypes():
    td = TensorDict({"image": _images(2), "tactile": torch.ones(2, 20)}, batch_size=[2])
    out = AugmentedPipeline(ImageAugment(seed=0))(td)
    assert torch.equal(out["tactile"], td["tactile"]) and not torch.equal(out["image"], td["image"])
    with pytest.raises(ValueError, match="uint8 images"):
        ImageAugment()(torch.zeros(2, 8, 8, 3))
    with pytest.raises(ValueError, match="contrast"):
        AugmentConfig(contrast=300).validate()
