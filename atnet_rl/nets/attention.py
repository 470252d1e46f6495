"""The spatial attention block of AT-Net (after Jetley et al., "Learn To Pay Attention", 2018).

For a tap ``L = {l_i}`` (one vector per spatial position ``i = 1..n``) and the global vector ``g``:

- ``l̂_i = W l_i + b``: a 1x1 convolution maps each local vector to g's width;
- ``c_i = <u, l̂_i + g>``: the compatibility score, ``u`` a learned 1x1 convolution to one channel
  (no bias, as in the paper's equation 2), ``g`` broadcast over the positions;
- ``a_i = sigmoid(c_i)`` (the paper's default) or ``a = softmax_i(c_i)`` over the positions (the
  "AT-Net (softmax)" ablation);
- ``g_a = (1/n) Σ_i a_i l̂_i`` for sigmoid, the paper's "element-wise averaging" (sigmoid weights
  do not sum to one, so the sum is divided by ``n`` to keep ``g_a`` on the scale of ``l̂`` whatever
  the map size), and ``g_a = Σ_i a_i l̂_i`` for softmax, whose weights already sum to one. This is
  what Jetley et al.'s reference code does for its two normalisations.

Examples:
    >>> import torch
    >>> block = SpatialAttention(local_channels=64, global_channels=32)
    >>> vector, attention = block(torch.rand(2, 64, 9, 9), torch.rand(2, 32))
    >>> tuple(vector.shape), tuple(attention.shape)
    ((2, 32), (2, 1, 9, 9))
"""

from __future__ import annotations

import torch
from torch import nn

NORMALIZATIONS = ("sigmoid", "softmax")


class SpatialAttention(nn.Module):
    """Attend over one feature map with respect to a global vector.

    Args:
        local_channels: channels of the tapped feature map ``L``.
        global_channels: width of ``g``; ``l̂`` and the returned vector have this width.
        normalization: ``"sigmoid"`` (independent weights in [0, 1]) or ``"softmax"`` (weights over
            the positions summing to one).

    Returns from forward:
        ``(g_a [B, global_channels], a [B, 1, H, W])``: the attended vector and the attention map
        (the normalised compatibility scores).
    """

    def __init__(self, local_channels: int, global_channels: int, normalization: str = "sigmoid"):
        super().__init__()
        if normalization not in NORMALIZATIONS:
            raise ValueError(
                f"normalization must be one of {list(NORMALIZATIONS)}, got {normalization!r}"
            )
        self.normalization = normalization
        self.project = nn.Conv2d(local_channels, global_channels, kernel_size=1)
        self.score = nn.Conv2d(global_channels, 1, kernel_size=1, bias=False)

    def forward(
        self, local: torch.Tensor, global_vector: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        projected = self.project(local)
        scores = self.score(projected + global_vector[:, :, None, None])
        if self.normalization == "sigmoid":
            attention = torch.sigmoid(scores)
            vector = (attention * projected).mean(dim=(2, 3))
        else:
            attention = torch.softmax(scores.flatten(2), dim=-1).view_as(scores)
            vector = (attention * projected).sum(dim=(2, 3))
        return vector, attention
