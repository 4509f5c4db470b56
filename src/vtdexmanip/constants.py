"""Constants shared across layers (core: imports nothing of the package)."""

IMAGENET_MEAN = (0.485, 0.456, 0.406)
"""ImageNet channel mean (RGB, pixels in 0-1): the normalisation of every visual encoder, CLIP included."""
IMAGENET_STD = (0.229, 0.224, 0.225)
"""ImageNet channel standard deviation (RGB, pixels in 0-1)."""
