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
from atnet_rl.nets.load import load_embedding_net
from atnet_rl.nets.spatial_softmax import SpatialSoftmax
from atnet_rl.nets.tcn import TCN

__all__ = [
    "ATNet", "BACKBONES", "Backbone", "EmbeddingNet", "SpatialAttention", "SpatialSoftmax", "TCN",
    "build_backbone", "load_embedding_net", "read_checkpoint", "write_atomic",
]  # fmt: skip
