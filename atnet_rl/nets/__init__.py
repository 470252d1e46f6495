"""Embedding networks: AT-Net, the multi-view TCN baseline, and their parts.

Examples:
    >>> import torch
    >>> from atnet_rl.nets import ATNet
    >>> net = ATNet(backbone="small", image_size=64).eval()
    >>> net(torch.rand(2, 3, 64, 64)).shape
    torch.Size([2, 32])
"""

from atnet_rl.nets.atnet import ATNet
from atnet_rl.nets.attention import SpatialAttention
from atnet_rl.nets.backbones import BACKBONES, Backbone, build_backbone
from atnet_rl.nets.base import EmbeddingNet
from atnet_rl.nets.checkpoint import read_checkpoint, write_atomic
from atnet_rl.nets.factory import (
    ARCHITECTURES,
    ImageSizeError,
    architecture_class,
    build_net,
    check_image_size,
    load_embedding_net,
)
from atnet_rl.nets.spatial_softmax import SpatialSoftmax
from atnet_rl.nets.tcn import TCN

__all__ = [
    "ARCHITECTURES", "ATNet", "BACKBONES", "Backbone", "EmbeddingNet", "ImageSizeError",
    "SpatialAttention", "SpatialSoftmax", "TCN", "architecture_class", "build_backbone",
    "build_net", "check_image_size", "load_embedding_net", "read_checkpoint", "write_atomic",
]  # fmt: skip
