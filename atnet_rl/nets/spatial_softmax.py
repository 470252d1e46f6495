"""Spatial softmax: each channel's soft-argmax position, the keypoint layer of the TCN baseline.

Each channel's map is turned into a distribution over positions by a softmax of ``x / T`` (one
learnable temperature ``T`` for all channels, starting at 1), and the layer returns the expected
position under it, with coordinates spaced evenly in [-1, 1] along rows and columns. The output of
``C`` channels is ``[B, 2C]``, ordered ``(row_0, col_0, row_1, col_1, ...)``: row coordinate first,
per channel, as ``tf.contrib.layers.spatial_softmax`` that the TCN reference uses.

Examples:
    >>> import torch
    >>> x = torch.full((1, 1, 3, 5), -1e4)
    >>> x[0, 0, 2, 0] = 0.0  # all the mass on the last row, first column
    >>> SpatialSoftmax()(x)
    tensor([[ 1., -1.]], grad_fn=<ViewBackward0>)
"""

from __future__ import annotations

import torch
from torch import nn


class SpatialSoftmax(nn.Module):
    """Soft-argmax keypoints ``[B, C, H, W] -> [B, 2C]``.

    Args:
        temperature: the softmax temperature's initial value.
        learnable: whether the temperature is a trained parameter (the TCN reference: yes).
    """

    def __init__(self, temperature: float = 1.0, learnable: bool = True) -> None:
        super().__init__()
        value = torch.tensor(float(temperature))
        if learnable:
            self.temperature = nn.Parameter(value)
        else:
            self.register_buffer("temperature", value)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        batch, channels, height, width = features.shape
        weights = torch.softmax(features.flatten(2) / self.temperature, dim=-1)
        rows = torch.linspace(-1.0, 1.0, height, device=features.device, dtype=weights.dtype)
        cols = torch.linspace(-1.0, 1.0, width, device=features.device, dtype=weights.dtype)
        grid = torch.stack(torch.meshgrid(rows, cols, indexing="ij"), dim=-1).view(-1, 2)
        return (weights @ grid).view(batch, 2 * channels)
