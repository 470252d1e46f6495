"""The multi-view TCN baseline (Sermanet et al., "Time-Contrastive Networks"), as in its reference.

Head on the backbone's output tap: dropout 0.2; two 3x3 convolutions with 512 channels (no bias),
each followed by batch norm and ReLU; a spatial softmax with a learnable temperature (initial 1)
giving 2 x 512 = 1024 keypoint coordinates in [-1, 1], row first; a linear layer to 2048 with
batch norm, ReLU and dropout 0.2; a linear layer to the embedding with batch norm and no
activation. The reference's batch norm has a shift but no scale term (TF-slim ``scale=False``),
epsilon 1e-3 and decay 0.999, i.e. PyTorch momentum 0.001: :class:`ShiftBatchNorm2d` and
:class:`ShiftBatchNorm1d`. Layers followed by batch norm have no bias. Weight decay 1e-6 on the
head's conv and linear weights (``TCN.weight_decay``, used by ``param_groups``). No L2
normalisation of the embedding.
"""

from __future__ import annotations

import os

import torch
from torch import nn

from atnet_rl.nets.base import EmbeddingNet
from atnet_rl.nets.spatial_softmax import SpatialSoftmax

REFERENCE_BN_EPS = 1e-3
REFERENCE_BN_MOMENTUM = 0.001


class _ShiftOnly:
    """Batch norm with a learned shift (bias) and no learned scale."""

    def __init__(self, num_features: int, eps: float, momentum: float) -> None:
        super().__init__(num_features, eps=eps, momentum=momentum, affine=False)
        # With affine=False the parent registers weight and bias as None and passes them on to
        # F.batch_norm, which accepts a bias without a weight.
        self.bias = nn.Parameter(torch.zeros(num_features))


class ShiftBatchNorm1d(_ShiftOnly, nn.BatchNorm1d):
    """``BatchNorm1d`` with a bias and no scale (TF-slim ``batch_norm(scale=False)``)."""


class ShiftBatchNorm2d(_ShiftOnly, nn.BatchNorm2d):
    """``BatchNorm2d`` with a bias and no scale (TF-slim ``batch_norm(scale=False)``)."""


class TCN(EmbeddingNet):
    """Multi-view TCN embedding net, the paper's baseline.

    Args:
        backbone: ``"small"``, ``"inception_v3"`` (the reference) or ``"resnet18"``.
        embedding_dim: width of the embedding (reference: 32).
        image_size: side of the square input images the net takes.
        pretrained: local weights file for the backbone (see :mod:`atnet_rl.nets.backbones`).
        freeze_backbone: freeze the backbone; None (default) freezes it iff ``pretrained`` is
            given.
        bn_momentum: the batch norms' running-statistics momentum. The reference's 0.001 needs
            thousands of steps before the eval-mode statistics settle; a short CPU run may want
            a larger value (e.g. 0.01).

    Examples:
        >>> import torch
        >>> net = TCN(backbone="small", image_size=64)
        >>> embeddings, maps = net(torch.rand(4, 3, 64, 64), return_attention=True)
        >>> tuple(embeddings.shape), maps
        ((4, 32), {})
    """

    architecture = "TCN"
    weight_decay = 1e-6
    conv_channels = 512
    fc_channels = 2048
    dropout = 0.2

    def __init__(
        self,
        backbone: str = "small",
        embedding_dim: int = 32,
        image_size: int = 64,
        pretrained: str | os.PathLike | None = None,
        freeze_backbone: bool | None = None,
        bn_momentum: float = REFERENCE_BN_MOMENTUM,
    ) -> None:
        config = {
            "backbone": backbone, "embedding_dim": embedding_dim, "image_size": image_size,
            "pretrained": pretrained, "bn_momentum": float(bn_momentum),
        }  # fmt: skip
        super().__init__(config, freeze_backbone)
        conv, fc = self.conv_channels, self.fc_channels

        def norm2d(channels: int) -> nn.Module:
            return ShiftBatchNorm2d(channels, REFERENCE_BN_EPS, bn_momentum)

        def norm1d(channels: int) -> nn.Module:
            return ShiftBatchNorm1d(channels, REFERENCE_BN_EPS, bn_momentum)

        self.convs = nn.Sequential(
            nn.Dropout(self.dropout),
            nn.Conv2d(self.backbone.out_channels, conv, 3, padding=1, bias=False),
            norm2d(conv),
            nn.ReLU(inplace=True),
            nn.Conv2d(conv, conv, 3, padding=1, bias=False),
            norm2d(conv),
            nn.ReLU(inplace=True),
        )
        self.spatial_softmax = SpatialSoftmax(temperature=1.0, learnable=True)
        self.fc = nn.Sequential(
            nn.Linear(2 * conv, fc, bias=False),
            norm1d(fc),
            nn.ReLU(inplace=True),
            nn.Dropout(self.dropout),
            nn.Linear(fc, embedding_dim, bias=False),
            norm1d(embedding_dim),
        )

    def head(self, taps: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[int, torch.Tensor]]:
        keypoints = self.spatial_softmax(self.convs(taps[self.backbone.output_tap]))
        return self.fc(keypoints), {}
