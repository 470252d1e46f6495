"""TCN's training augmentation, batched in torch: random zoom, brightness, saturation.

Each image of a batch draws its own parameters from a ``torch.Generator``, so the same generator
state gives the same output. The steps, in order (the TCN reference's):

* **zoom**: with probability 1/2 zoom in by ``z ~ U(1, zoom[1])``, else zoom out by
  ``z ~ U(zoom[0], 1)``. The output shows a square window of side ``1/z`` of the image (in units of
  the image side) resampled bilinearly to the full output size (the "resize back"). Zooming in,
  the window lies inside the image at a uniformly random offset; zooming out, the window contains
  the whole image at a uniformly random offset and the border outside the image is black.
* **brightness**: add ``delta ~ U(-brightness, brightness)`` to every channel, clamp to [0, 1]
  (``tf.image.random_brightness`` with max_delta 32/255).
* **saturation**: multiply the HSV saturation by ``s ~ U(*saturation)``, capped at 1, hue and value
  kept (``tf.image.random_saturation``). With ``v`` the per-pixel channel max this is exactly
  ``c' = v - s' * (v - c)`` with ``s' = min(s, v / (v - min_c))``, so no HSV round trip is needed.

Examples:
    >>> aug = TCNAugmentation()
    >>> images = torch.rand(8, 3, 32, 32)
    >>> aug(images, torch.Generator().manual_seed(0)).shape
    torch.Size([8, 3, 32, 32])
"""

from __future__ import annotations

import functools

import torch
import torch.nn.functional as F


def _uniform(n: int, low: float, high: float, generator: torch.Generator) -> torch.Tensor:
    return low + (high - low) * torch.rand(n, generator=generator)


@functools.lru_cache(maxsize=8)
def _identity_grid(height: int, width: int) -> torch.Tensor:
    """``affine_grid`` of the identity, ``[1, H, W, 2]`` (x, y) pixel centres in [-1, 1]."""
    theta = torch.eye(2, 3)[None]
    return F.affine_grid(theta, [1, 1, height, width], align_corners=False)


def random_zoom(
    images: torch.Tensor, low: float, high: float, generator: torch.Generator
) -> torch.Tensor:
    """Zoom each image of ``[N, 3, H, W]`` in (``z in [1, high]``) or out (``z in [low, 1]``)."""
    n = images.shape[0]
    zoom_in = torch.rand(n, generator=generator) < 0.5
    z = torch.where(zoom_in, _uniform(n, 1.0, high, generator), _uniform(n, low, 1.0, generator))
    scale = 1.0 / z  # window side relative to the image side
    # Offsets keep the window inside the image (zoom in) or the image inside the window (out),
    # measured between outermost pixel centres so that zooming in never samples the black border.
    centres = torch.tensor([1.0 - 1.0 / images.shape[-1], 1.0 - 1.0 / images.shape[-2]])
    reach = (1.0 - scale).abs()[:, None] * centres
    shift = (2.0 * torch.rand(n, 2, generator=generator) - 1.0) * reach
    grid = _identity_grid(images.shape[-2], images.shape[-1]) * scale[:, None, None, None]
    grid += shift[:, None, None, :]
    return F.grid_sample(images, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


def random_brightness(
    images: torch.Tensor, delta: float, generator: torch.Generator
) -> torch.Tensor:
    """Add one uniform shift in ``[-delta, delta]`` per image to all its pixels, clamp to [0, 1]."""
    shift = _uniform(images.shape[0], -delta, delta, generator)
    return (images + shift[:, None, None, None]).clamp_(0.0, 1.0)


def random_saturation(
    images: torch.Tensor, low: float, high: float, generator: torch.Generator
) -> torch.Tensor:
    """Scale the HSV saturation of each image by one factor in ``[low, high]`` (capped at 1)."""
    factor = _uniform(images.shape[0], low, high, generator)[:, None, None, None]
    value, low_c = images.amax(dim=1, keepdim=True), images.amin(dim=1, keepdim=True)
    # Largest factor that keeps saturation <= 1, i.e. the smallest channel >= 0. Grey pixels
    # (no chroma) get a huge cap, harmless since they do not change.
    cap = value / (value - low_c).clamp_min_(1e-12)
    return torch.lerp(value, images, torch.minimum(factor, cap)).clamp_(0.0, 1.0)


class TCNAugmentation:
    """Random zoom, brightness and saturation applied to each image on its own.

    Args:
        zoom: ``(low, high)`` zoom factors, ``low <= 1 <= high``; None turns zoom off.
        brightness: largest brightness shift (in [0, 1] units); None or 0 turns it off.
        saturation: ``(low, high)`` saturation factors; None turns it off.

    Examples:
        >>> images = torch.full((4, 3, 8, 8), 0.5)
        >>> out = TCNAugmentation(zoom=None, saturation=None)(images, torch.Generator())
        >>> bool(((out - 0.5).abs() <= 32 / 255 + 1e-6).all())
        True
    """

    def __init__(
        self,
        zoom: tuple[float, float] | None = (0.8, 3.0),
        brightness: float | None = 32 / 255,
        saturation: tuple[float, float] | None = (0.5, 1.5),
    ):
        if zoom is not None and not 0 < zoom[0] <= 1 <= zoom[1]:
            raise ValueError(f"zoom must be (low, high) with 0 < low <= 1 <= high, got {zoom}")
        if brightness is not None and not 0 <= brightness <= 1:
            raise ValueError(f"brightness must be in [0, 1], got {brightness}")
        if saturation is not None and not 0 <= saturation[0] <= saturation[1]:
            raise ValueError(
                f"saturation must be (low, high) with 0 <= low <= high, got {saturation}"
            )
        self.zoom = zoom
        self.brightness = brightness
        self.saturation = saturation

    def __call__(self, images: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """Augment float ``[N, 3, H, W]`` images in [0, 1]; returns a new tensor of that shape."""
        if images.ndim != 4 or images.shape[1] != 3 or not images.is_floating_point():
            raise ValueError(
                f"expected float images [N, 3, H, W], got {images.dtype} {tuple(images.shape)}"
            )
        if self.zoom is not None:
            images = random_zoom(images, self.zoom[0], self.zoom[1], generator)
        if self.brightness:
            images = random_brightness(images, self.brightness, generator)
        if self.saturation is not None:
            images = random_saturation(images, self.saturation[0], self.saturation[1], generator)
        return images

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(zoom={self.zoom}, brightness={self.brightness}, "
            f"saturation={self.saturation})"
        )
